//! The approach validation move (paper Fig. 7) and the kinematics routes over real
//! HTTP on the simulated cell: a good calibration puts the tool centre within 0.5 mm of
//! the board's normal line, nominal kinematics (hand-eye only) clearly farther; FK and
//! IK under the active calibration; bad inputs are 4xx with a message. At the end pose
//! the camera sees only part of the board; with `ba` its reading (corners found near the
//! calibration's prediction) agrees with the truth and the move passes. The validation
//! event streamed for a move matches the served document's event schema.

use crate::common::*;
use serde_json::{Value, json};

fn truth_from_normal(v: &Value) -> f64 {
    v["result"]["truth"]["from_normal_mm"]
        .as_f64()
        .unwrap_or_else(|| panic!("no true offset in {v}"))
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn validation_move_and_kinematics_under_the_active_calibration() {
    let dir = tempfile::tempdir().unwrap();
    // An exact arm: the bounds (ba within 0.5 mm of the normal line, the camera's
    // reading within 0.5 mm of the truth) are the paper's on an ideal cell; the real
    // arm's compliance alone moves the flange about 1 mm, which no kinematic calibration
    // removes.
    let srv = Server::start_with(ideal_options(&dir.path().join("data")), false).await;

    // Nothing active yet: the routes say what to do.
    let (s, v) = srv.post("/validations", json!({})).await;
    assert_error(s, &v, 422, "invalid_request");
    assert!(
        v["message"]
            .as_str()
            .unwrap()
            .contains("no active calibration"),
        "{v}"
    );
    let (s, v) = srv
        .post("/kinematics/fk", json!({"joints": vec![0.0; 7]}))
        .await;
    assert_error(s, &v, 409, "no_active_calibration");

    let session = srv.run_session(3, 6, 1).await;
    let ba = srv.solve(session, "ba").await;
    let hand_eye = srv.solve(session, "hand-eye").await;

    let (_, doc) = srv.get("/openapi.json").await;
    let mut events = open_events(srv.addr).await;
    let mut checked_event = false;
    let mut results = Vec::new();
    for cal in [ba, hand_eye] {
        let (s, v) = srv
            .post(&format!("/calibrations/{cal}/activate"), json!({}))
            .await;
        assert_eq!(s, 200, "{v}");
        let mut worst = 0.0f64;
        for placement in 0..3 {
            let (s, v) = srv
                .post(
                    "/validations",
                    json!({"placement": placement, "standoff_m": 0.05}),
                )
                .await;
            assert_eq!(s, 201, "{v}");
            if !checked_event {
                // The validation event streamed for it is what the document says one is.
                let data = read_event(&mut events, "validation").await;
                check_event(&doc, "validation", &data).unwrap_or_else(|e| panic!("{e}: {data}"));
                let streamed: Value = serde_json::from_str(&data).unwrap();
                assert_eq!(streamed["id"], v["id"], "{data}");
                // The check has teeth: the same data is not a session event.
                assert!(check_event(&doc, "session", &data).is_err());
                checked_event = true;
            }
            if v["status"] == "error" && v["result"]["truth"].is_null() {
                // Reported, not hidden: e.g. no straight-down approach in reach.
                assert!(v["result"]["error"].is_string(), "{v}");
                continue;
            }
            let height = v["result"]["truth"]["height_mm"].as_f64().unwrap();
            // The camera's reading at the end pose, from the part of the board in view.
            let camera = &v["result"]["camera"];
            eprintln!(
                "{} placement {placement}: {} truth {} camera {camera}",
                if cal == ba { "ba" } else { "hand-eye" },
                v["status"],
                v["result"]["truth"]
            );
            if cal == ba {
                let cam = camera["from_normal_mm"]
                    .as_f64()
                    .unwrap_or_else(|| panic!("no camera reading in {v}"));
                assert!((cam - truth_from_normal(&v)).abs() < 0.5, "{v}");
                assert!(camera["corners_used"].as_u64().unwrap() >= 6, "{v}");
                assert_eq!(v["status"], "passed", "{v}");
            }
            assert!((height - 50.0).abs() < 5.0, "{v}");
            worst = worst.max(truth_from_normal(&v));
            let (s, again) = srv.get(&format!("/validations/{}", v["id"])).await;
            assert_eq!((s, &again["status"]), (200, &v["status"]));
        }
        results.push(worst);
    }
    let (ba_mm, he_mm) = (results[0], results[1]);
    assert!(
        ba_mm > 0.0 && ba_mm < 0.5,
        "ba: {ba_mm} mm from the normal line"
    );
    assert!(he_mm > 2.0 * ba_mm, "hand-eye {he_mm} mm vs ba {ba_mm} mm");
    let (s, list) = srv.get(&format!("/validations?calibration={ba}")).await;
    assert_eq!(s, 200);
    assert!(!list.as_array().unwrap().is_empty());
    // Without a query: the active calibration's (hand-eye's), oldest first, as the
    // dashboard's list of earlier moves reads them.
    let (s, active) = srv.get("/validations").await;
    assert_eq!(s, 200, "{active}");
    let ids: Vec<i64> = active
        .as_array()
        .unwrap()
        .iter()
        .map(|v| {
            assert_eq!(v["calibration_id"], hand_eye, "{v}");
            v["id"].as_i64().unwrap()
        })
        .collect();
    assert!(
        !ids.is_empty() && ids.windows(2).all(|w| w[0] < w[1]),
        "{ids:?}"
    );

    // FK and IK under the active calibration round-trip.
    let q = json!([0.1, -0.3, 0.2, -2.0, 0.1, 1.8, 0.5]);
    let (s, fk) = srv.post("/kinematics/fk", json!({"joints": q})).await;
    assert_eq!(s, 200, "{fk}");
    assert_eq!(fk["calibration_id"], hand_eye);
    let (s, ik) = srv
        .post(
            "/kinematics/ik",
            json!({"t_base_ee": fk["t_base_ee"], "seed": [0.0, -0.2, 0.1, -1.9, 0.0, 1.7, 0.4]}),
        )
        .await;
    assert_eq!(s, 200, "{ik}");
    assert!(ik["position_error_mm"].as_f64().unwrap() < 1e-3, "{ik}");
    let (s, back) = srv
        .post("/kinematics/fk", json!({"joints": ik["joints"]}))
        .await;
    assert_eq!(s, 200);
    for r in 0..3 {
        for c in 0..4 {
            let d =
                back["t_base_ee"][r][c].as_f64().unwrap() - fk["t_base_ee"][r][c].as_f64().unwrap();
            assert!(d.abs() < 1e-6, "{back} vs {fk}");
        }
    }

    // Bad inputs: 4xx with a message, never 500.
    let far = json!([
        [1.0, 0.0, 0.0, 5.0],
        [0.0, 1.0, 0.0, 0.0],
        [0.0, 0.0, 1.0, 0.5],
        [0.0, 0.0, 0.0, 1.0]
    ]);
    let not_rigid = json!([
        [2.0, 0.0, 0.0, 0.3],
        [0.0, 1.0, 0.0, 0.0],
        [0.0, 0.0, 1.0, 0.5],
        [0.0, 0.0, 0.0, 1.0]
    ]);
    for (path, body) in [
        (
            "/kinematics/fk",
            json!({"joints": [0.0, 0.0, 0.0, 9.0, 0.0, 1.0, 0.0]}),
        ),
        ("/kinematics/fk", json!({"joints": [0.0, 0.0]})),
        ("/kinematics/ik", json!({"t_base_ee": far})),
        ("/kinematics/ik", json!({"t_base_ee": not_rigid})),
        ("/validations", json!({"standoff_m": -1.0})),
        ("/validations", json!({"placement": 99})),
        ("/validations", json!({"standof_m": 0.05})),
    ] {
        let (s, v) = srv.post(path, body.clone()).await;
        assert!((400..500).contains(&s), "{path} {body}: {s} {v}");
        assert!(v["message"].as_str().is_some_and(|m| !m.is_empty()), "{v}");
    }
    let r = srv
        .req(reqwest::Method::POST, "/kinematics/fk")
        .header("content-type", "application/json")
        .body("{not json")
        .send()
        .await
        .unwrap();
    assert!(r.status().is_client_error());
    let (s, v) = srv.get("/validations/9999").await;
    assert_error(s, &v, 404, "not_found");

    // A solve cancelled while it runs stays cancelled and stores no calibration.
    let (s, solve) = srv
        .post(
            "/solves",
            json!({"session_id": session, "method": "paper-full"}),
        )
        .await;
    assert_eq!(s, 202, "{solve}");
    let id = solve["id"].as_i64().unwrap();
    let (s, v) = srv.post(&format!("/solves/{id}/cancel"), json!({})).await;
    assert_eq!((s, v["status"].as_str()), (200, Some("cancelled")), "{v}");
    let (s, v) = srv.post(&format!("/solves/{id}/cancel"), json!({})).await;
    assert_error(s, &v, 409, "invalid_transition");
    tokio::time::sleep(std::time::Duration::from_secs(3)).await;
    let (_, v) = srv.get(&format!("/solves/{id}")).await;
    assert_eq!(v["status"], "cancelled", "{v}");
    let (_, list) = srv.get("/calibrations").await;
    assert!(
        list.as_array().unwrap().iter().all(|c| c["solve"] != id),
        "{list}"
    );
    srv.stop().await;
}
