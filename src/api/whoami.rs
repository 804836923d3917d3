//! `GET /api/v1/whoami`: the caller's token name and role (`dev`/`admin` without auth),
//! so a client such as the dashboard can disable the controls its role may not use.

use super::auth::Viewer;
use axum::Json;
use serde_json::{Value, json};

pub(super) async fn whoami(Viewer(caller): Viewer) -> Json<Value> {
    Json(json!({"name": caller.name, "role": caller.role}))
}
