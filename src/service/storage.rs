//! The data disk and the database as background work meets them (`[data]` of the
//! configuration): the free-space floor a session checks before each capture, the
//! reserve file that gives its space to record a pause or a solve's result on a full
//! disk, and how often to retry while another program holds the database locked.

use super::tasks::blocking;
use crate::config::DataSection;
use crate::store::{Store, StoreError};
use std::time::Duration;

/// Longest wait between two tries of a write the database refused as locked (and the
/// period a runner retries a full disk it could not even pause on).
pub(super) const MAX_RETRY: Duration = Duration::from_secs(10);

/// How long to wait before writing again to a database locked by another program: as
/// long as a write is willing to wait (`busy_timeout_ms`), within 1 s to [`MAX_RETRY`].
pub(super) fn lock_retry(data: &DataSection) -> Duration {
    Duration::from_millis(data.busy_timeout_ms).clamp(Duration::from_secs(1), MAX_RETRY)
}

/// Refuses the next capture while the data disk has less than `data.min_free_mb` free.
/// A disk whose free space cannot be read is not a reason to stop (the write itself
/// still fails cleanly when it is full).
pub(super) fn check_space(store: &Store, data: &DataSection) -> Result<(), StoreError> {
    let required_mb = data.min_free_mb;
    match store.available_bytes() {
        Ok(free) if free < required_mb << 20 => Err(StoreError::StorageLow {
            dir: store.data_dir().display().to_string(),
            available_mb: free >> 20,
            required_mb,
        }),
        Ok(_) => Ok(()),
        Err(e) => {
            tracing::warn!(error = %e, "cannot read the data disk's free space");
            Ok(())
        }
    }
}

/// Creates the data disk's reserve file (`data.reserve_mb`) if it is missing and the
/// disk has room for it above `data.min_free_mb`; see [`crate::store::RESERVE_FILE`].
/// Writing it (up to `reserve_mb` of zeros, then fsync) runs off the async workers.
pub(super) async fn restore_reserve(store: &Store, data: &DataSection) {
    if data.reserve_mb == 0 {
        return;
    }
    let (store, bytes, keep) = (store.clone(), data.reserve_mb << 20, data.min_free_mb << 20);
    match blocking(move || store.ensure_reserve(bytes, keep)).await {
        Ok(Ok(_)) => {}
        Ok(Err(e)) => {
            tracing::warn!(error = %e, "could not create the data disk's reserve file")
        }
        Err(e) => tracing::error!(error = %e, "creating the data disk's reserve file"),
    }
}
