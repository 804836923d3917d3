//! The audit log of the API's mutating calls: who (the token's name), what
//! (`session.start`, …), on what (`session/3`) and details. A failed write is logged
//! and does not fail the call it records (the action already happened).

use super::AppState;
use super::auth::Caller;
use serde_json::Value;

/// Records `action` on `target` by `caller`.
pub(super) async fn audit(
    state: &AppState,
    caller: &Caller,
    action: &str,
    target: String,
    detail: Value,
) {
    if let Err(e) = state
        .service
        .store()
        .audit(&caller.name, action, Some(&target), detail)
        .await
    {
        tracing::error!(error = %e, action, target = %target, "writing the audit log failed");
    }
}
