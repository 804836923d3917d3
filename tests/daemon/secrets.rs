//! Bearer tokens never leak: `armcal serve` with auth prints the first admin token once
//! (by design, so the operator can copy it) and never again, not on good requests, not
//! on refused ones, not at shutdown; a wrong token is never echoed; and no file in the
//! data directory (SQLite database, WAL, audit log rows) holds a token, only its hash.

use crate::common::cli::Daemon;
use crate::common::files_under;
use std::time::Duration;

#[test]
fn tokens_are_printed_once_and_stored_only_hashed() {
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("data");
    let config = dir.path().join("armcal.toml");
    std::fs::write(
        &config,
        format!(
            "[data]\ndir = \"{}\"\nreserve_mb = 0\n[sim]\ntime_scale = 0.0\n",
            data.display()
        ),
    )
    .unwrap();
    let config = config.to_str().expect("a UTF-8 path");
    let daemon = Daemon::start_capturing_stderr(&["--listen", "127.0.0.1:0", "--config", config]);
    let base = daemon.api();
    // The token line comes before the address line, which `start` waited for.
    let token = daemon
        .stdout_lines()
        .iter()
        .find_map(|l| l.split("(shown once, keep it): ").nth(1))
        .map(|t| t.trim().to_string())
        .expect("the first start prints an admin token");
    assert!(token.len() >= 32, "{token}");

    let http = reqwest::blocking::Client::new();
    let ok = http
        .get(format!("{base}/cell"))
        .bearer_auth(&token)
        .send()
        .unwrap();
    assert_eq!(ok.status(), 200);
    let created = http
        .post(format!("{base}/sessions"))
        .bearer_auth(&token)
        .json(&serde_json::json!({"placements": 1, "poses_per_placement": 2}))
        .send()
        .unwrap();
    assert_eq!(created.status(), 201);
    let wrong = format!("{}x", &token[..token.len() - 1]);
    for _ in 0..12 {
        let r = http
            .get(format!("{base}/cell"))
            .bearer_auth(&wrong)
            .send()
            .unwrap();
        assert!(matches!(r.status().as_u16(), 401 | 429), "{}", r.status());
        let body = r.text().unwrap();
        assert!(
            !body.contains(&wrong),
            "the refusal echoes the token: {body}"
        );
    }

    // Graceful stop (SIGTERM), then read everything the process wrote.
    let (stdout, stderr) = daemon.terminate(Duration::from_secs(30));
    let output = format!("{stdout}\n{stderr}");
    assert_eq!(
        output.matches(&token).count(),
        1,
        "the admin token is printed exactly once:\n{output}"
    );
    assert!(
        !output.contains(&wrong),
        "a wrong token was logged:\n{output}"
    );

    let files = files_under(&data);
    assert!(
        files.iter().any(|f| f.ends_with("armcal.sqlite")),
        "{files:?}"
    );
    for f in &files {
        let bytes = std::fs::read(f).unwrap();
        for secret in [&token, &wrong] {
            assert!(
                !bytes.windows(secret.len()).any(|w| w == secret.as_bytes()),
                "{} holds a token in clear",
                f.display()
            );
        }
    }
}
