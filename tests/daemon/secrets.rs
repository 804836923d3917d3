//! Bearer tokens never leak: `armcal serve` with auth prints the first admin token once
//! (by design, so the operator can copy it) and never again, not on good requests, not
//! on refused ones, not at shutdown; a wrong token is never echoed; and no file in the
//! data directory (SQLite database, WAL, audit log rows) holds a token, only its hash.

use crate::common::files_under;
use std::io::{BufRead, BufReader, Read};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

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
    let mut child = Command::new(env!("CARGO_BIN_EXE_armcal"))
        .args(["serve", "--listen", "127.0.0.1:0", "--config"])
        .arg(&config)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("start armcal serve");
    let mut stderr = child.stderr.take().unwrap();
    let err_reader = std::thread::spawn(move || {
        let mut s = String::new();
        let _ = stderr.read_to_string(&mut s);
        s
    });
    let mut lines = BufReader::new(child.stdout.take().unwrap()).lines();
    let mut seen = Vec::new();
    let mut token = None;
    let deadline = Instant::now() + Duration::from_secs(60);
    let base = loop {
        assert!(Instant::now() < deadline, "armcal serve did not start");
        let line = lines.next().expect("serve exited").expect("stdout");
        seen.push(line.clone());
        if let Some(t) = line.split("(shown once, keep it): ").nth(1) {
            token = Some(t.trim().to_string());
        }
        if let Some(rest) = line.split("on http://").nth(1) {
            break format!("http://{}/api/v1", rest.split('/').next().unwrap());
        }
    };
    let out_reader = std::thread::spawn(move || {
        for l in lines.map_while(Result::ok) {
            seen.push(l);
        }
        seen.join("\n")
    });
    let token = token.expect("the first start prints an admin token");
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
    let _ = Command::new("kill").arg(child.id().to_string()).status();
    let deadline = Instant::now() + Duration::from_secs(30);
    while child.try_wait().unwrap().is_none() {
        assert!(Instant::now() < deadline, "serve did not stop on SIGTERM");
        std::thread::sleep(Duration::from_millis(50));
    }
    let output = format!(
        "{}\n{}",
        out_reader.join().unwrap(),
        err_reader.join().unwrap()
    );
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
