//! Free space on the data directory's file system, and a reserve file that keeps room
//! for the database when something else fills the disk.
//!
//! SQLite needs a little space to record anything, even a session's pause. When the
//! disk fills up completely (another process's logs, say), the daemon deletes the
//! reserve file ([`RESERVE_FILE`]) so that the pause and its reason can still be
//! committed, and re-creates it once there is room again. Captures stop earlier than
//! that: the runner pauses a session when free space drops below `data.min_free_mb`.

use super::Store;
use super::error::{StoreError, io_at};
use std::io::Write;

/// The reserve file, in the data directory.
pub const RESERVE_FILE: &str = "reserve.bin";

impl Store {
    /// Bytes available to this process on the data directory's file system.
    pub fn available_bytes(&self) -> Result<u64, StoreError> {
        let dir = self.data_dir();
        let st = rustix::fs::statvfs(dir).map_err(|e| StoreError::Io {
            path: dir.display().to_string(),
            source: e.into(),
        })?;
        Ok(st.f_bavail.saturating_mul(st.f_frsize))
    }

    /// Creates the reserve file with `bytes` of real (not sparse) blocks, unless it
    /// exists with that size already or fewer than `bytes + keep_free` bytes are
    /// available. Returns whether the reserve is in place afterwards.
    pub fn ensure_reserve(&self, bytes: u64, keep_free: u64) -> Result<bool, StoreError> {
        let path = self.data_dir().join(RESERVE_FILE);
        if std::fs::metadata(&path).is_ok_and(|m| m.len() == bytes) {
            return Ok(true);
        }
        if self.available_bytes()? < bytes.saturating_add(keep_free) {
            return Ok(false);
        }
        let written = (|| {
            let mut f = std::fs::File::create(&path)?;
            let chunk = vec![0u8; 1 << 16];
            let mut left = bytes;
            while left > 0 {
                let n = left.min(chunk.len() as u64) as usize;
                f.write_all(&chunk[..n])?;
                left -= n as u64;
            }
            f.sync_all()
        })();
        match written {
            Ok(()) => Ok(true),
            Err(e) => {
                // A partial reserve would only take space; the next call tries again.
                let _ = std::fs::remove_file(&path);
                Err(io_at(&path)(e))
            }
        }
    }

    /// Deletes the reserve file, giving its space to the database. Returns whether
    /// there was one.
    pub fn release_reserve(&self) -> Result<bool, StoreError> {
        let path = self.data_dir().join(RESERVE_FILE);
        match std::fs::remove_file(&path) {
            Ok(()) => Ok(true),
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(false),
            Err(e) => Err(io_at(&path)(e)),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[tokio::test]
    async fn the_reserve_is_created_once_and_released() {
        let dir = tempfile::tempdir().unwrap();
        let store = Store::open(dir.path()).await.unwrap();
        assert!(store.available_bytes().unwrap() > 0);
        let path = dir.path().join(RESERVE_FILE);
        assert!(store.ensure_reserve(1 << 20, 0).unwrap());
        assert_eq!(std::fs::metadata(&path).unwrap().len(), 1 << 20);
        assert!(store.ensure_reserve(1 << 20, 0).unwrap());
        assert!(store.release_reserve().unwrap());
        assert!(!path.exists());
        assert!(!store.release_reserve().unwrap());
        // Not when it would leave less than asked free.
        assert!(!store.ensure_reserve(1 << 20, u64::MAX / 2).unwrap());
        assert!(!path.exists());
        // Recovery leaves it alone.
        assert!(store.ensure_reserve(4096, 0).unwrap());
        store.recover().await.unwrap();
        assert!(path.exists());
    }
}
