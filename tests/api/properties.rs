//! Property tests of the API's input handling against one real server (the tests/common
//! harness: the daemon on a small simulated cell over HTTP on a random port, with an
//! active calibration so the kinematics, validation and export handlers get past
//! their first check). Generated requests go to the JSON endpoints (sessions create,
//! solves create, kinematics fk/ik, validations, schedules create) and the calibration
//! export query: arbitrary JSON values, valid bodies with fields replaced by values of
//! the wrong type, huge or negative numbers, NaN-ish strings, very long strings, deep
//! nesting, random bytes, wrong content types.
//!
//! Properties: no answer is a 5xx (nor a dropped connection, which is what a panic in a
//! handler looks like from outside), every 4xx has the JSON error shape
//! `{"error", "message", "detail"}`, and afterwards the server is still healthy.
//!
//! `PROPTEST_CASES=N` changes the number of cases (default 250, about 20 s in debug).

use proptest::prelude::*;
use proptest::test_runner::{Config, TestCaseError, TestRunner};
use serde_json::{Map, Value, json};
use std::collections::BTreeMap;
use std::sync::Mutex;

use crate::common::*;

/// Default number of generated requests.
const CASES: u32 = 250;

/// The JSON endpoints under test: (index into the templates, path).
const ENDPOINTS: [&str; 6] = [
    "/sessions",
    "/solves",
    "/kinematics/fk",
    "/kinematics/ik",
    "/validations",
    "/schedules",
];

/// Field names the endpoints know, so generated objects often hit real fields.
const KEYS: [&str; 16] = [
    "name",
    "placements",
    "poses_per_placement",
    "test_poses",
    "seed",
    "confirm_placements",
    "session_id",
    "method",
    "joints",
    "t_base_ee",
    "standoff_m",
    "placement",
    "cron",
    "enabled",
    "auto_activate",
    "format",
];

/// Strings that parsers tend to treat specially.
const NASTY: [&str; 18] = [
    "",
    "NaN",
    "nan",
    "Infinity",
    "-Infinity",
    "1e309",
    "-1e309",
    "-0",
    "0x10",
    "18446744073709551616",
    "\u{0}",
    "../../etc/passwd",
    "0 2 * * *",
    "60 25 32 13 8",
    "ba",
    "paper-full",
    "ros",
    "\u{202e}\u{fffd}😀",
];

/// Numbers at the edges of the integer and float types.
fn edge_number() -> impl Strategy<Value = Value> {
    prop::sample::select(vec![
        json!(0),
        json!(-1),
        json!(1),
        json!(2),
        json!(i64::MIN),
        json!(i64::MAX),
        json!(u64::MAX),
        json!(u64::MAX - 1),
        json!(u32::MAX),
        json!(u32::MAX as u64 + 1),
        json!(usize::MAX / 2 + 1),
        json!(f64::MAX),
        json!(f64::MIN_POSITIVE),
        json!(-f64::MAX),
        json!(1e-320),
        json!(0.5),
        json!(-0.0),
        json!(1e300),
    ])
}

fn leaf() -> impl Strategy<Value = Value> {
    prop_oneof![
        Just(Value::Null),
        any::<bool>().prop_map(Value::Bool),
        any::<i64>().prop_map(|n| json!(n)),
        any::<u64>().prop_map(|n| json!(n)),
        any::<f64>().prop_filter_map("finite", |f| serde_json::Number::from_f64(f)
            .map(Value::Number)),
        edge_number(),
        edge_number(),
        prop::sample::select(NASTY.to_vec()).prop_map(|s| json!(s)),
        ".{0,40}".prop_map(Value::String),
        (0usize..30_000).prop_map(|n| json!("x".repeat(n))),
    ]
}

fn key() -> impl Strategy<Value = String> {
    prop_oneof![
        3 => prop::sample::select(KEYS.to_vec()).prop_map(str::to_string),
        1 => ".{0,12}",
    ]
}

/// Arbitrary JSON, a few levels deep.
fn json_value() -> impl Strategy<Value = Value> {
    leaf().prop_recursive(4, 48, 8, |inner| {
        prop_oneof![
            prop::collection::vec(inner.clone(), 0..8).prop_map(Value::Array),
            prop::collection::btree_map(key(), inner, 0..8)
                .prop_map(|m| Value::Object(m.into_iter().collect::<Map<_, _>>())),
        ]
    })
}

/// How a valid body is changed: a field replaced, removed or added.
#[derive(Debug, Clone)]
enum Mutation {
    Set(usize, Value),
    Remove(usize),
    Add(String, Value),
}

fn mutation() -> impl Strategy<Value = Mutation> {
    prop_oneof![
        3 => (any::<usize>(), json_value()).prop_map(|(i, v)| Mutation::Set(i, v)),
        1 => any::<usize>().prop_map(Mutation::Remove),
        1 => (key(), json_value()).prop_map(|(k, v)| Mutation::Add(k, v)),
    ]
}

/// A raw body: bytes with a content type.
#[derive(Debug, Clone)]
enum Raw {
    Bytes(Vec<u8>),
    /// `[` n times then `]` n times (or `{"a":` n times).
    Nested(usize, bool),
    /// A valid JSON body with another content type.
    Template,
}

/// One generated request.
#[derive(Debug, Clone)]
enum Case {
    /// Any JSON value as the body of an endpoint.
    Json(usize, Value),
    /// The endpoint's valid body with mutations.
    Mutated(usize, Vec<Mutation>),
    /// A raw body with a content type (None: no header).
    Raw(usize, Raw, Option<&'static str>),
    /// `GET /calibrations/{id}/export?{query}`.
    Export(String, Vec<(String, String)>),
}

const CONTENT_TYPES: [Option<&str>; 6] = [
    Some("application/json"),
    None,
    Some("text/plain"),
    Some("application/x-www-form-urlencoded"),
    Some("application/json; charset=utf-16"),
    Some("application/vnd.api+json"),
];

fn query_value() -> impl Strategy<Value = String> {
    prop_oneof![
        prop::sample::select(vec![
            "json",
            "ros",
            "opencv",
            "urdf",
            "ur",
            "JSON",
            "",
            "0",
            "-1",
            "4294967295",
            "4294967296",
            "1",
            "99999",
            "NaN",
            "1e3",
            "%00",
            "../x",
        ])
        .prop_map(str::to_string),
        any::<i64>().prop_map(|n| n.to_string()),
        ".{0,20}",
        (0usize..5000).prop_map(|n| "y".repeat(n)),
    ]
}

fn case() -> impl Strategy<Value = Case> {
    let endpoint = 0..ENDPOINTS.len();
    let raw = prop_oneof![
        prop::collection::vec(any::<u8>(), 0..3000).prop_map(Raw::Bytes),
        (1usize..30_000, any::<bool>()).prop_map(|(n, o)| Raw::Nested(n, o)),
        Just(Raw::Template),
    ];
    let export_id = prop_oneof![
        3 => Just("1".to_string()),
        1 => prop::sample::select(vec!["0", "-1", "9223372036854775807", "9223372036854775808", "abc", "1.5"]).prop_map(str::to_string),
    ];
    let export_query = prop::collection::vec(
        (
            prop_oneof![
                4 => prop::sample::select(vec!["format", "width", "height"]).prop_map(str::to_string),
                1 => ".{0,8}",
            ],
            query_value(),
        ),
        0..4,
    );
    prop_oneof![
        2 => (endpoint.clone(), json_value()).prop_map(|(e, v)| Case::Json(e, v)),
        4 => (endpoint.clone(), prop::collection::vec(mutation(), 1..4))
            .prop_map(|(e, m)| Case::Mutated(e, m)),
        2 => (endpoint, raw, prop::sample::select(CONTENT_TYPES.to_vec()))
            .prop_map(|(e, r, c)| Case::Raw(e, r, c)),
        2 => (export_id, export_query).prop_map(|(i, q)| Case::Export(i, q)),
    ]
}

/// Applies mutations to a template object.
fn mutate(template: &Value, ms: &[Mutation]) -> Value {
    let mut obj = template.as_object().cloned().unwrap_or_default();
    for m in ms {
        let keys: Vec<String> = obj.keys().cloned().collect();
        match m {
            Mutation::Set(i, v) if !keys.is_empty() => {
                obj.insert(keys[i % keys.len()].clone(), v.clone());
            }
            Mutation::Remove(i) if !keys.is_empty() => {
                obj.remove(&keys[i % keys.len()]);
            }
            Mutation::Add(k, v) => {
                obj.insert(k.clone(), v.clone());
            }
            _ => {}
        }
    }
    Value::Object(obj)
}

fn query_string(q: &[(String, String)]) -> String {
    let enc = |s: &str| -> String {
        s.bytes()
            .map(|b| {
                if b.is_ascii_alphanumeric() || b"-_.~".contains(&b) {
                    (b as char).to_string()
                } else {
                    format!("%{b:02X}")
                }
            })
            .collect()
    };
    q.iter()
        .map(|(k, v)| format!("{}={}", enc(k), enc(v)))
        .collect::<Vec<_>>()
        .join("&")
}

/// Sends a case; returns (what was sent, status, body text).
async fn send(
    srv: &Server,
    templates: &[Value],
    c: &Case,
) -> Result<(String, u16, String), String> {
    let post = |e: usize| srv.req(reqwest::Method::POST, ENDPOINTS[e]);
    let (what, req) = match c {
        Case::Json(e, v) => (format!("POST {}", ENDPOINTS[*e]), post(*e).json(v)),
        Case::Mutated(e, ms) => {
            let body = mutate(&templates[*e], ms);
            (format!("POST {}", ENDPOINTS[*e]), post(*e).json(&body))
        }
        Case::Raw(e, raw, ct) => {
            let bytes = match raw {
                Raw::Bytes(b) => b.clone(),
                Raw::Nested(n, false) => {
                    let mut s = "[".repeat(*n);
                    s.push_str(&"]".repeat(*n));
                    s.into_bytes()
                }
                Raw::Nested(n, true) => {
                    let mut s = "{\"a\":".repeat(*n);
                    s.push('1');
                    s.push_str(&"}".repeat(*n));
                    s.into_bytes()
                }
                Raw::Template => templates[*e].to_string().into_bytes(),
            };
            let mut r = post(*e).body(bytes);
            if let Some(ct) = ct {
                r = r.header("content-type", *ct);
            }
            (format!("POST {} ({ct:?})", ENDPOINTS[*e]), r)
        }
        Case::Export(id, q) => {
            let path = format!("/calibrations/{id}/export?{}", query_string(q));
            (format!("GET {path}"), srv.req(reqwest::Method::GET, &path))
        }
    };
    let request = req
        .build()
        .map_err(|e| format!("{what}: building the request: {e}"))?;
    // A fresh connection per request: a pooled keep-alive connection that the server
    // closes just then (hyper closes one after answering 413 without reading the body)
    // fails like a dropped one. Seen once in CI under load; without pooling a dropped
    // connection can only be the server's doing.
    static NO_POOL: std::sync::LazyLock<reqwest::Client> = std::sync::LazyLock::new(|| {
        reqwest::Client::builder()
            .pool_max_idle_per_host(0)
            .build()
            .expect("HTTP client")
    });
    let resp = NO_POOL
        .execute(request)
        .await
        .map_err(|e| format!("{what}: no answer (a panic drops the connection): {e:?}"))?;
    let status = resp.status().as_u16();
    let text = resp
        .text()
        .await
        .map_err(|e| format!("{what}: reading the body: {e}"))?;
    Ok((what, status, text))
}

/// The properties of one answer.
fn check(what: &str, status: u16, text: &str) -> Result<(), String> {
    let short: String = text.chars().take(300).collect();
    if status >= 500 {
        return Err(format!("{what}: {status} {short}"));
    }
    if (400..500).contains(&status) {
        let v: Value = serde_json::from_str(text)
            .map_err(|e| format!("{what}: {status} body is not JSON ({e}): {short}"))?;
        let ok = v["error"].as_str().is_some_and(|s| !s.is_empty())
            && v["message"].as_str().is_some_and(|s| !s.is_empty())
            && v["detail"].is_object();
        if !ok {
            return Err(format!("{what}: {status} without the error shape: {short}"));
        }
    }
    Ok(())
}

#[test]
fn generated_bodies_never_get_a_5xx_and_errors_have_the_shape() {
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .expect("runtime");
    let dir = tempfile::tempdir().expect("tempdir");
    let srv = rt.block_on(Server::start(&dir.path().join("data"), false));

    // An active calibration, a created session for solves, a reachable pose for IK.
    let templates = rt.block_on(async {
        let done = srv.run_session(2, 4, 1).await;
        let cal = srv.solve(done, "ba").await;
        let (s, v) = srv
            .post(&format!("/calibrations/{cal}/activate"), json!({}))
            .await;
        assert_eq!(s, 200, "{v}");
        let (s, created) = srv
            .post(
                "/sessions",
                json!({"placements": 1, "poses_per_placement": 2}),
            )
            .await;
        assert_eq!(s, 201, "{created}");
        let joints = json!([0.0, -0.3, 0.0, -2.2, 0.0, 1.9, 0.8]);
        let (s, fk) = srv.post("/kinematics/fk", json!({"joints": joints})).await;
        assert_eq!(s, 200, "{fk}");
        vec![
            json!({"name": "p", "placements": 2, "poses_per_placement": 4, "test_poses": 1, "seed": 1, "confirm_placements": false}),
            json!({"session_id": created["id"], "method": "ba"}),
            json!({"joints": joints}),
            json!({"t_base_ee": fk["t_base_ee"], "seed": joints}),
            json!({"placement": 0, "standoff_m": 0.05}),
            json!({"name": "s", "cron": "0 2 * * *", "method": "ba", "placements": 2, "poses_per_placement": 4, "test_poses": 1, "enabled": false, "auto_activate": false}),
        ]
    });

    let mut config = Config {
        failure_persistence: None,
        ..Config::default()
    };
    if std::env::var_os("PROPTEST_CASES").is_none() {
        config.cases = CASES;
    }
    let statuses = Mutex::new(BTreeMap::<String, usize>::new());
    let result = TestRunner::new(config).run(&case(), |c| {
        let (what, status, text) = rt
            .block_on(send(&srv, &templates, &c))
            .map_err(TestCaseError::fail)?;
        if let Ok(mut m) = statuses.lock() {
            let route = what.split(['?', ' ']).take(2).collect::<Vec<_>>().join(" ");
            *m.entry(format!("{route} {status}")).or_insert(0) += 1;
        }
        check(&what, status, &text).map_err(TestCaseError::fail)
    });
    eprintln!("answers: {:?}", statuses.lock().map(|m| m.clone()));

    rt.block_on(async {
        let (s, v) = srv.get("/health").await;
        assert_eq!((s, v["status"].as_str()), (200, Some("ok")), "{v}");
        let (s, v) = srv.get("/cell").await;
        assert_eq!(s, 200, "still serving after the generated requests: {v}");
    });
    if let Err(e) = result {
        panic!("{e}");
    }
    rt.block_on(srv.stop());
}

/// Regression: `poses_per_placement + test_poses` overflowed on two huge counts (a
/// panic and a dropped connection in a debug build; in release the sum wrapped to a
/// small number and the session was accepted). Now a 422 for sessions and schedules.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn huge_pose_counts_are_a_422_not_a_panic() {
    let dir = tempfile::tempdir().expect("tempdir");
    let srv = Server::start(&dir.path().join("data"), false).await;
    let huge = u64::MAX;
    let (s, v) = srv
        .post(
            "/sessions",
            json!({"placements": 1, "poses_per_placement": huge, "test_poses": 1}),
        )
        .await;
    assert_error(s, &v, 422, "invalid_request");
    let (s, v) = srv
        .post(
            "/schedules",
            json!({"name": "n", "cron": "0 2 * * *", "poses_per_placement": 2, "test_poses": huge}),
        )
        .await;
    assert_error(s, &v, 422, "invalid_request");
    let (s, _) = srv.get("/health").await;
    assert_eq!(s, 200);
    srv.stop().await;
}
