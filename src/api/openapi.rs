//! The OpenAPI 3.1 document of `/api/v1`, hand-written from [`ROUTES`] (utoipa was left
//! out of this first slice: the store's types would each need a schema derive). A
//! test checks that every route in the table answers, so the two cannot drift far.

use serde_json::{Map, Value, json};

/// One route: method, path (OpenAPI syntax), least role (`none` = public), summary.
pub struct RouteDoc {
    /// HTTP method, lowercase.
    pub method: &'static str,
    /// Path under the server root.
    pub path: &'static str,
    /// Least role, or `none`.
    pub role: &'static str,
    /// One line.
    pub summary: &'static str,
}

macro_rules! routes {
    ($(($m:literal, $p:literal, $r:literal, $s:literal)),+ $(,)?) => {
        /// Every route of the API.
        pub const ROUTES: &[RouteDoc] = &[$(RouteDoc { method: $m, path: $p, role: $r, summary: $s }),+];
    };
}

routes!(
    ("get", "/api/v1/health", "none", "Liveness and version"),
    (
        "get",
        "/metrics",
        "viewer",
        "Prometheus text format: sessions, captures, solves, HTTP latency, robot"
    ),
    ("get", "/api/v1/openapi.json", "none", "This document"),
    (
        "get",
        "/api/v1/cell",
        "viewer",
        "Robot status, camera info, active calibration"
    ),
    (
        "get",
        "/api/v1/sessions",
        "viewer",
        "List sessions, newest first"
    ),
    (
        "post",
        "/api/v1/sessions",
        "operator",
        "Create a capture session: {placements, poses_per_placement, test_poses, seed, name}"
    ),
    (
        "get",
        "/api/v1/sessions/{id}",
        "viewer",
        "A session with its live progress"
    ),
    (
        "post",
        "/api/v1/sessions/{id}/start",
        "operator",
        "Start a created session (takes the arm)"
    ),
    (
        "post",
        "/api/v1/sessions/{id}/pause",
        "operator",
        "Pause after the current capture"
    ),
    (
        "post",
        "/api/v1/sessions/{id}/resume",
        "operator",
        "Resume a paused session"
    ),
    (
        "post",
        "/api/v1/sessions/{id}/abort",
        "operator",
        "Abort; stored captures are kept"
    ),
    (
        "get",
        "/api/v1/sessions/{id}/captures",
        "viewer",
        "Captures of a session in order"
    ),
    (
        "post",
        "/api/v1/sessions/{id}/placements/{placement}/confirm",
        "operator",
        "The board is at position {placement} (0-based): the session locates it and goes on"
    ),
    (
        "get",
        "/api/v1/captures/{id}/image",
        "viewer",
        "The capture's image (PNG)"
    ),
    (
        "get",
        "/api/v1/captures/{id}/thumbnail",
        "viewer",
        "The capture scaled to ?width= (default 320 px) with the detected corners drawn (PNG)"
    ),
    (
        "post",
        "/api/v1/solves",
        "operator",
        "Queue a solve: {session_id, method}"
    ),
    (
        "get",
        "/api/v1/solves/{id}",
        "viewer",
        "A solve with progress and the calibration it stored"
    ),
    (
        "post",
        "/api/v1/solves/{id}/cancel",
        "operator",
        "Cancel a queued or running solve (its result is dropped)"
    ),
    (
        "get",
        "/api/v1/calibrations",
        "viewer",
        "List calibrations (summaries)"
    ),
    (
        "get",
        "/api/v1/calibrations/{id}",
        "viewer",
        "A calibration with its parameter table"
    ),
    (
        "post",
        "/api/v1/calibrations/{id}/activate",
        "operator",
        "Make it the robot's active calibration"
    ),
    (
        "get",
        "/api/v1/calibrations/{id}/export",
        "viewer",
        "Download in a tool's format: ?format=json|ros|opencv|urdf|ur [&width=&height= for ros/opencv]"
    ),
    (
        "get",
        "/api/v1/calibrations/diff",
        "viewer",
        "Parameter differences b - a and prediction drift (mm): ?a=ID&b=ID [&samples=&seed=]"
    ),
    (
        "post",
        "/api/v1/calibrations/rollback",
        "operator",
        "Activate the version before the active one: {robot?}"
    ),
    (
        "get",
        "/api/v1/events",
        "viewer",
        "Server-sent events: session, solve, validation, robot, schedule"
    ),
    (
        "post",
        "/api/v1/robot/stop",
        "operator",
        "Stop the arm now; pauses the running session"
    ),
    (
        "post",
        "/api/v1/validations",
        "operator",
        "Run the approach validation move with the active calibration: {standoff_m?, placement? (simulated cell)}"
    ),
    (
        "get",
        "/api/v1/validations",
        "viewer",
        "Validations of a calibration (?calibration=ID; default the active one)"
    ),
    (
        "get",
        "/api/v1/validations/{id}",
        "viewer",
        "A validation: status and measured offsets"
    ),
    (
        "post",
        "/api/v1/kinematics/fk",
        "viewer",
        "Flange and camera poses for joints under the active calibration: {joints}"
    ),
    (
        "post",
        "/api/v1/kinematics/ik",
        "viewer",
        "Joints reaching a flange pose under the active calibration: {t_base_ee, seed?}"
    ),
    (
        "get",
        "/api/v1/schedules",
        "viewer",
        "Scheduled re-calibrations with their last run (time, verdict, drift mm)"
    ),
    (
        "post",
        "/api/v1/schedules",
        "admin",
        "Add a schedule: {name, cron (UTC; 5 fields or 6 with seconds), method?, placements?, poses_per_placement?, test_poses?, enabled?, auto_activate?}"
    ),
    (
        "get",
        "/api/v1/schedules/{id}",
        "viewer",
        "A schedule with its plan, next due time and last run"
    ),
    (
        "put",
        "/api/v1/schedules/{id}",
        "admin",
        "Change a schedule: any of the fields of POST /schedules"
    ),
    (
        "delete",
        "/api/v1/schedules/{id}",
        "admin",
        "Delete a schedule and its runs"
    ),
    (
        "post",
        "/api/v1/schedules/{id}/run",
        "admin",
        "Run a schedule now (capture, solve, compare with the active calibration); 202"
    ),
    (
        "get",
        "/api/v1/schedules/{id}/runs",
        "viewer",
        "Runs of a schedule, newest first (?limit=N): verdict, drift and error (mm), webhook delivery"
    ),
    (
        "get",
        "/api/v1/whoami",
        "viewer",
        "The caller's token name and role: {name, role}"
    ),
);

fn error_schema() -> Value {
    json!({
        "type": "object",
        "required": ["error", "message", "detail"],
        "properties": {
            "error": {"type": "string", "description": "stable code: not_found, conflict, invalid_transition, invalid_request, invalid_body, unauthorized, forbidden, internal, ..."},
            "message": {"type": "string"},
            "detail": {"type": "object"}
        }
    })
}

/// The `{name}` segments of a path (every path parameter of the API is an integer).
fn path_parameters(path: &str) -> impl Iterator<Item = &str> {
    path.split('/')
        .filter_map(|seg| seg.strip_prefix('{').and_then(|s| s.strip_suffix('}')))
}

/// The document.
pub fn document() -> Value {
    let mut paths = Map::new();
    for r in ROUTES {
        let mut op = json!({
            "summary": r.summary,
            "x-armcal-role": r.role,
            "responses": {
                // 200, 201 (created), 202 (queued) or 204 (deleted, no body): every
                // success is "2XX", so only errors are held to the error schema.
                "2XX": {"description": "Success"},
                "default": {"description": "Error", "content": {"application/json": {"schema": {"$ref": "#/components/schemas/Error"}}}}
            }
        });
        if r.role != "none" {
            op["security"] = json!([{"bearer": []}]);
        }
        let path_params: Vec<Value> = path_parameters(r.path)
            .map(|name| json!({"name": name, "in": "path", "required": true, "schema": {"type": "integer"}}))
            .collect();
        if !path_params.is_empty() {
            op["parameters"] = Value::Array(path_params);
        }
        let query = |name: &str, required: bool, schema: Value| json!({"name": name, "in": "query", "required": required, "schema": schema});
        if r.path.ends_with("/export") {
            let formats = crate::export::ExportFormat::ALL.map(|f| f.name());
            op["parameters"] = json!([
                op["parameters"][0],
                query("format", true, json!({"type": "string", "enum": formats})),
                query("width", false, json!({"type": "integer"})),
                query("height", false, json!({"type": "integer"})),
            ]);
        } else if r.path.ends_with("/calibrations/diff") {
            op["parameters"] = json!([
                query("a", true, json!({"type": "integer"})),
                query("b", true, json!({"type": "integer"})),
                query("samples", false, json!({"type": "integer"})),
                query("seed", false, json!({"type": "integer"})),
            ]);
        }
        if (r.method == "post"
            && (r.path.ends_with("/sessions")
                || r.path.ends_with("/solves")
                || r.path.ends_with("/rollback")
                || r.path.ends_with("/schedules")))
            || r.method == "put"
        {
            op["requestBody"] = json!({"required": true, "content": {"application/json": {"schema": {"type": "object"}}}});
        }
        let entry = paths
            .entry(r.path.to_string())
            .or_insert_with(|| Value::Object(Map::new()));
        if let Some(o) = entry.as_object_mut() {
            o.insert(r.method.to_string(), op);
        }
    }
    json!({
        "openapi": "3.1.0",
        "info": {"title": "armcal", "version": env!("CARGO_PKG_VERSION"), "description": "Robot arm and wrist camera joint calibration daemon"},
        "paths": paths,
        "components": {
            "schemas": {"Error": error_schema()},
            "securitySchemes": {"bearer": {"type": "http", "scheme": "bearer"}}
        }
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Every `{name}` in a path is declared as a path parameter (schemathesis refused
    /// the placement-confirm operation when `{placement}` was not), and every
    /// operation documents its successes as `2XX`.
    #[test]
    fn every_path_parameter_is_declared_and_successes_are_2xx() {
        let doc = document();
        let paths = doc["paths"].as_object().expect("paths");
        let mut checked = 0;
        for (path, ops) in paths {
            for (method, op) in ops.as_object().expect("operations") {
                // A 201/202/204 is a success, not an error to check against the
                // error schema (schemathesis flagged 202 and 204 answers).
                assert!(op["responses"]["2XX"].is_object(), "{method} {path}");
                for name in path_parameters(path) {
                    let declared = op["parameters"].as_array().is_some_and(|ps| {
                        ps.iter().any(|p| p["in"] == "path" && p["name"] == name)
                    });
                    assert!(
                        declared,
                        "{method} {path}: path parameter {name} undeclared"
                    );
                    checked += 1;
                }
            }
        }
        assert!(checked > 20, "{checked} path parameters checked");
    }
}
