//! The stored image of a capture, as the API serves it.

use super::{Service, ServiceError};
use crate::store::CaptureId;

/// A capture's image file as it was stored.
#[derive(Debug, Clone, PartialEq)]
pub struct CaptureImage {
    /// The encoded image (PNG or JPEG).
    pub bytes: Vec<u8>,
    /// `image/png` or `image/jpeg`, from the stored file's extension.
    pub content_type: &'static str,
    /// SHA-256 of the bytes, hex (the store's content address).
    pub sha256: String,
}

impl Service {
    /// The image of capture `id`.
    pub async fn capture_image(&self, id: CaptureId) -> Result<CaptureImage, ServiceError> {
        let store = self.store();
        let c = store.get_capture(id).await?;
        let path = store.file_path(&c.image_path);
        let bytes = tokio::fs::read(&path)
            .await
            .map_err(|e| ServiceError::Internal(format!("{}: {e}", path.display())))?;
        let content_type = if c.image_path.ends_with(".jpg") || c.image_path.ends_with(".jpeg") {
            "image/jpeg"
        } else {
            "image/png"
        };
        Ok(CaptureImage {
            bytes,
            content_type,
            sha256: c.image_sha256,
        })
    }
}
