//! `/api/v1/tokens`: an admin creates a token of each role, the new secret works with
//! its role at once, a revoked one stops working, the last admin token cannot go, and
//! the audit log records each change without the secret.

use crate::common::*;
use armcal::store::Role;
use serde_json::json;

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn admins_create_list_and_revoke_tokens() {
    let dir = tempfile::tempdir().unwrap();
    let mut srv = Server::start(&dir.path().join("data"), true).await;
    let (admin, admin_secret) = srv
        .service
        .store()
        .add_token("admin", Role::Admin)
        .await
        .unwrap();
    srv.token = Some(admin_secret.clone());

    let (s, v) = srv
        .post("/tokens", json!({"name": "mes-line-3", "role": "operator"}))
        .await;
    assert_eq!(s, 201, "{v}");
    assert_eq!(v["token"]["name"], "mes-line-3");
    assert_eq!(v["token"]["role"], "operator");
    let operator_id = v["token"]["id"].as_i64().unwrap();
    let operator = v["secret"].as_str().unwrap().to_string();

    // The new secret works at once, with its role and no more.
    srv.token = Some(operator.clone());
    let (s, v) = srv.get("/whoami").await;
    assert_eq!((s, v["role"].as_str()), (200, Some("operator")), "{v}");
    let (s, v) = srv.get("/tokens").await;
    assert_error(s, &v, 403, "forbidden");
    srv.token = Some(admin_secret.clone());

    // Names are checked; a name in use is a conflict.
    for (bad, code) in [
        (json!({"name": "", "role": "viewer"}), "invalid_request"),
        (json!({"name": "a\nb", "role": "viewer"}), "invalid_request"),
        (
            json!({"name": "x".repeat(65), "role": "viewer"}),
            "invalid_request",
        ),
        (json!({"name": "v", "role": "root"}), "invalid_body"),
    ] {
        let (s, v) = srv.post("/tokens", bad.clone()).await;
        assert_error(s, &v, 422, code);
    }
    let (s, v) = srv
        .post("/tokens", json!({"name": "mes-line-3", "role": "viewer"}))
        .await;
    assert_error(s, &v, 409, "conflict");

    let (s, v) = srv.get("/tokens").await;
    assert_eq!(s, 200, "{v}");
    let names: Vec<&str> = v
        .as_array()
        .unwrap()
        .iter()
        .map(|t| t["name"].as_str().unwrap())
        .collect();
    assert_eq!(names, ["admin", "mes-line-3"]);
    assert!(
        !v.to_string().contains(&operator),
        "a secret in the list: {v}"
    );

    // Revoked: listed with its time, and its requests fail.
    let (s, v) = srv.delete(&format!("/tokens/{operator_id}")).await;
    assert_eq!(s, 200, "{v}");
    assert!(v["revoked_at_ms"].is_i64(), "{v}");
    srv.token = Some(operator);
    let (s, v) = srv.get("/whoami").await;
    assert_eq!(s, 401, "{v}");
    srv.token = Some(admin_secret);
    let (s, v) = srv.delete("/tokens/999").await;
    assert_error(s, &v, 404, "not_found");

    // The last admin token stays (nobody could create tokens without it).
    let (s, v) = srv.delete(&format!("/tokens/{}", admin.id)).await;
    assert_error(s, &v, 409, "conflict");
    let (s, v) = srv.get("/whoami").await;
    assert_eq!((s, v["role"].as_str()), (200, Some("admin")), "{v}");

    let audit = srv.service.store().list_audit(50, None).await.unwrap();
    let actions: Vec<&str> = audit.iter().map(|a| a.action.as_str()).collect();
    assert!(
        actions.contains(&"token.create") && actions.contains(&"token.revoke"),
        "{actions:?}"
    );
    assert!(
        audit
            .iter()
            .all(|a| !a.detail.to_string().contains("armcal_")),
        "a secret in the audit log"
    );
    srv.stop().await;
}
