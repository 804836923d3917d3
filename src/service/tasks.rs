//! Background work: every task the service spawns (session runners, solves, schedule
//! runs, the scheduler loop) is kept in [`Tasks`] so that [`super::Service::shutdown`]
//! can abort them all; [`blocking`] runs a call that blocks (hardware, image codecs,
//! the solver, file writes) off the async workers.

use super::ServiceError;
use std::future::Future;
use std::sync::{Arc, Mutex};
use tokio::task::JoinHandle;

/// The service's background tasks; clones share one list.
#[derive(Clone, Default)]
pub(super) struct Tasks(Arc<Mutex<Vec<JoinHandle<()>>>>);

impl Tasks {
    /// Spawns `work` and keeps its handle (finished tasks are dropped on the way).
    pub(super) fn spawn(&self, work: impl Future<Output = ()> + Send + 'static) {
        let handle = tokio::spawn(work);
        let mut tasks = lock(&self.0);
        tasks.retain(|t| !t.is_finished());
        tasks.push(handle);
    }

    /// Aborts every task; returns their handles to wait on.
    pub(super) fn abort_all(&self) -> Vec<JoinHandle<()>> {
        let tasks: Vec<_> = lock(&self.0).drain(..).collect();
        for t in &tasks {
            t.abort();
        }
        tasks
    }
}

/// Runs `f` on tokio's blocking pool.
pub(super) async fn blocking<T: Send + 'static>(
    f: impl FnOnce() -> T + Send + 'static,
) -> Result<T, ServiceError> {
    tokio::task::spawn_blocking(f)
        .await
        .map_err(|e| ServiceError::Internal(format!("a blocking task failed: {e}")))
}

/// Locks a std mutex, ignoring poisoning (the service's mutexes guard plain maps and
/// sets, left consistent by every critical section).
pub(super) fn lock<T>(m: &Mutex<T>) -> std::sync::MutexGuard<'_, T> {
    m.lock().unwrap_or_else(|p| p.into_inner())
}
