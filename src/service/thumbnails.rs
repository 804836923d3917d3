//! Capture thumbnails: a stored capture scaled down with its detected corners drawn,
//! as PNG. Captures never change once stored, so a rendered thumbnail stays valid for
//! the life of the process; they are kept in a memory cache bounded by bytes
//! ([`CACHE_BYTES`]), and the runner renders the default width of every new capture
//! in the background, so a dashboard listing a session's captures does not decode a
//! full-size PNG per request.

use super::ServiceError;
use super::tasks::blocking;
use crate::store::{CaptureId, Store};
use std::ops::RangeInclusive;
use std::sync::Arc;

/// Widths a thumbnail may have, px.
pub const THUMBNAIL_WIDTHS: RangeInclusive<u32> = 32..=1920;
/// Width of a thumbnail when none is asked for, px.
pub const DEFAULT_THUMBNAIL_WIDTH: u32 = 320;
/// Memory the cache may hold, bytes of PNG (a 320 px thumbnail of a 1080p capture is
/// about 100 KB, so this keeps a few hundred).
pub const CACHE_BYTES: u64 = 48 << 20;

/// A rendered thumbnail (PNG bytes), shared between the cache and responses.
pub type Png = bytes::Bytes;

#[derive(Clone)]
struct PngBytes;

impl quick_cache::Weighter<(CaptureId, u32), Png> for PngBytes {
    fn weight(&self, _key: &(CaptureId, u32), png: &Png) -> u64 {
        // Never zero: zero-weight entries are never evicted.
        png.len().max(1) as u64
    }
}

/// The thumbnails owner: renders from the store and keeps what it rendered, by
/// (capture, width).
pub(super) struct Thumbnails {
    store: Store,
    cache: quick_cache::sync::Cache<(CaptureId, u32), Png, PngBytes>,
}

/// `img` scaled to `width` px (aspect kept) with `corners` (in `img`'s pixels) drawn,
/// encoded as PNG.
pub fn render_thumbnail(
    img: &image::DynamicImage,
    corners: &[[f64; 2]],
    cols: usize,
    width: u32,
) -> Result<Vec<u8>, String> {
    let scale = f64::from(width) / f64::from(img.width().max(1));
    let height = ((f64::from(img.height()) * scale).round() as u32).max(1);
    let small = img.resize_exact(width, height, image::imageops::FilterType::Triangle);
    // Pixel centres map onto pixel centres.
    let scaled: Vec<[f64; 2]> = corners
        .iter()
        .map(|p| [(p[0] + 0.5) * scale - 0.5, (p[1] + 0.5) * scale - 0.5])
        .collect();
    let drawn = crate::vision::draw_corners(&small, &scaled, cols);
    let mut out = std::io::Cursor::new(Vec::new());
    drawn
        .write_to(&mut out, image::ImageFormat::Png)
        .map_err(|e| format!("encoding the thumbnail: {e}"))?;
    Ok(out.into_inner())
}

impl Thumbnails {
    pub(super) fn new(store: Store) -> Self {
        Thumbnails {
            store,
            cache: quick_cache::sync::Cache::with_weighter(512, CACHE_BYTES, PngBytes),
        }
    }

    /// The thumbnail of capture `id` at `width` px (see [`THUMBNAIL_WIDTHS`]), from the
    /// cache or rendered from the stored image.
    pub(super) async fn get(&self, id: CaptureId, width: u32) -> Result<Png, ServiceError> {
        if !THUMBNAIL_WIDTHS.contains(&width) {
            return Err(ServiceError::Invalid {
                what: "thumbnail width".into(),
                reason: format!(
                    "width {width} is outside {}..={} px",
                    THUMBNAIL_WIDTHS.start(),
                    THUMBNAIL_WIDTHS.end()
                ),
            });
        }
        // One render per key: a request arriving while the runner's warm-up (or another
        // request) renders the same thumbnail waits for it instead of rendering again.
        self.cache
            .get_or_insert_async(&(id, width), self.render(id, width))
            .await
    }

    async fn render(&self, id: CaptureId, width: u32) -> Result<Png, ServiceError> {
        let store = &self.store;
        let c = store.get_capture(id).await?;
        let cols = store.get_session(c.session).await?.board.cols;
        let path = store.file_path(&c.image_path);
        let corners = c.detection.and_then(|d| d.corners).unwrap_or_default();
        let png = blocking(move || -> Result<Vec<u8>, String> {
            let bytes = std::fs::read(&path).map_err(|e| format!("{}: {e}", path.display()))?;
            let img = image::load_from_memory(&bytes)
                .map_err(|e| format!("decoding {}: {e}", path.display()))?;
            render_thumbnail(&img, &corners, cols, width)
        })
        .await?
        .map_err(ServiceError::Internal)?;
        Ok(Png::from(png))
    }

    /// Renders the default-width thumbnail of a new capture in the background. A failure
    /// only means the first request renders it.
    pub(super) fn warm(self: &Arc<Self>, id: CaptureId) {
        let thumbnails = self.clone();
        let task = tokio::spawn(async move {
            let _ = thumbnails.get(id, DEFAULT_THUMBNAIL_WIDTH).await;
        });
        drop(task);
    }
}
