//! The webhook: POST a run's result JSON to the MES, retrying with exponential backoff.
//!
//! # Signing
//! With a secret (`schedules.webhook_secret`) every attempt carries
//! [`TIMESTAMP_HEADER`] (Unix seconds when it was sent), [`SIGNATURE_HEADER`]
//! (`sha256=` and the lower-case hex HMAC-SHA256 of `"<timestamp>.<body bytes>"` keyed
//! with the secret) and [`DELIVERY_HEADER`] (one id for all attempts of a delivery, so
//! the receiver can drop a retry it already processed). A receiver recomputes the
//! signature over the raw body, compares in constant time and refuses old timestamps;
//! [`verify`] does exactly that.
//!
//! # Retries
//! An attempt succeeds on a 2xx answer. It is retried after a 5xx, 408 or 429 answer or
//! when no answer came (connection refused, time-out); any other 4xx means the MES
//! refuses this payload and is not retried. The wait before retry `k` (1-based) is
//! `backoff_s * 2^(k-1)`, at most [`MAX_BACKOFF`]. Failures are returned, never raised:
//! the caller records them on the run.

use hmac::{KeyInit, Mac};
use serde_json::Value;
use std::time::Duration;

type HmacSha256 = hmac::Hmac<sha2::Sha256>;

/// Unix seconds when the attempt was sent.
pub const TIMESTAMP_HEADER: &str = "x-armcal-timestamp";
/// `sha256=<hex HMAC-SHA256 of "<timestamp>.<body>">`.
pub const SIGNATURE_HEADER: &str = "x-armcal-signature";
/// The same for every attempt of one delivery.
pub const DELIVERY_HEADER: &str = "x-armcal-delivery";

/// How a delivery is signed.
#[derive(Clone)]
pub struct Signing {
    /// The shared secret.
    pub secret: Vec<u8>,
    /// [`DELIVERY_HEADER`] value.
    pub delivery_id: String,
}

impl std::fmt::Debug for Signing {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Signing")
            .field("delivery_id", &self.delivery_id)
            .finish_non_exhaustive()
    }
}

fn mac(secret: &[u8], timestamp: i64, body: &[u8]) -> HmacSha256 {
    // HMAC takes a key of any length.
    let mut m = HmacSha256::new_from_slice(secret).unwrap_or_else(|_| unreachable!());
    m.update(timestamp.to_string().as_bytes());
    m.update(b".");
    m.update(body);
    m
}

/// The [`SIGNATURE_HEADER`] value of `body` sent at `timestamp` (Unix seconds).
pub fn signature(secret: &[u8], timestamp: i64, body: &[u8]) -> String {
    format!(
        "sha256={}",
        hex::encode(mac(secret, timestamp, body).finalize().into_bytes())
    )
}

/// Why a received delivery does not check out.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum VerifyError {
    /// A header is missing or malformed.
    #[error("{header}: {reason}")]
    Header {
        /// Header name.
        header: &'static str,
        /// What is wrong.
        reason: String,
    },
    /// The timestamp is further than the tolerance from now (a replay, or a clock off).
    #[error("timestamp {timestamp} is {age_s} s from now, more than the {tolerance_s} s allowed")]
    Stale {
        /// The header's value.
        timestamp: i64,
        /// Now minus the timestamp, s.
        age_s: i64,
        /// Allowed, s.
        tolerance_s: i64,
    },
    /// The signature does not match the body and timestamp under this secret.
    #[error("the signature does not match: wrong secret, or the body was changed")]
    Mismatch,
}

/// Checks a received delivery as its receiver should: the signature over the raw
/// `body` in constant time, and a timestamp within `tolerance_s` of `now` (Unix s).
pub fn verify(
    secret: &[u8],
    timestamp_header: &str,
    signature_header: &str,
    body: &[u8],
    now: i64,
    tolerance_s: i64,
) -> Result<(), VerifyError> {
    let timestamp: i64 = timestamp_header
        .trim()
        .parse()
        .map_err(|_| VerifyError::Header {
            header: TIMESTAMP_HEADER,
            reason: format!("{timestamp_header:?} is not Unix seconds"),
        })?;
    let age_s = now.saturating_sub(timestamp);
    if age_s.saturating_abs() > tolerance_s {
        return Err(VerifyError::Stale {
            timestamp,
            age_s,
            tolerance_s,
        });
    }
    let tag = signature_header
        .trim()
        .strip_prefix("sha256=")
        .and_then(|h| hex::decode(h).ok())
        .ok_or_else(|| VerifyError::Header {
            header: SIGNATURE_HEADER,
            reason: "expected sha256=<hex>".into(),
        })?;
    mac(secret, timestamp, body)
        .verify_slice(&tag)
        .map_err(|_| VerifyError::Mismatch)
}

/// Longest wait between two attempts.
pub const MAX_BACKOFF: Duration = Duration::from_secs(300);

/// Why one attempt failed.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum AttemptError {
    /// The server answered with a non-2xx status.
    #[error("HTTP {status}{}", if .body.is_empty() { String::new() } else { format!(": {}", .body) })]
    Status {
        /// Status code.
        status: u16,
        /// Start of the answer's body.
        body: String,
    },
    /// No answer (connect error, time-out, …).
    #[error("no answer: {0}")]
    Transport(String),
}

impl AttemptError {
    /// Whether another attempt may succeed.
    pub fn retryable(&self) -> bool {
        match self {
            AttemptError::Status { status, .. } => retryable_status(*status),
            AttemptError::Transport(_) => true,
        }
    }
}

/// Whether an answer with this status is worth retrying (5xx, 408, 429).
pub fn retryable_status(status: u16) -> bool {
    status >= 500 || status == 408 || status == 429
}

/// The waits before retries 1..=`retries` (see the module doc).
pub fn backoff_delays(retries: u32, backoff_s: f64) -> Vec<Duration> {
    (0..retries)
        .map(|k| {
            let s = backoff_s.max(0.0) * 2f64.powi(k.min(62) as i32);
            if s.is_finite() && s < MAX_BACKOFF.as_secs_f64() {
                Duration::from_secs_f64(s)
            } else {
                MAX_BACKOFF
            }
        })
        .collect()
}

/// How a delivery ended.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Delivery {
    /// Whether a 2xx answer came.
    pub delivered: bool,
    /// Attempts made.
    pub attempts: u32,
    /// Every failed attempt's error, in order.
    pub errors: Vec<AttemptError>,
}

/// One POST of the serialised body, signed afresh when `signing` is given.
async fn attempt(
    client: &reqwest::Client,
    url: &str,
    body: &[u8],
    signing: Option<&Signing>,
) -> Result<(), AttemptError> {
    let mut req = client
        .post(url)
        .header(reqwest::header::CONTENT_TYPE, "application/json")
        .body(body.to_vec());
    if let Some(s) = signing {
        let now = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map_or(0, |d| d.as_secs() as i64);
        req = req
            .header(TIMESTAMP_HEADER, now.to_string())
            .header(SIGNATURE_HEADER, signature(&s.secret, now, body))
            .header(DELIVERY_HEADER, &s.delivery_id);
    }
    let resp = req
        .send()
        .await
        .map_err(|e| AttemptError::Transport(e.to_string()))?;
    let status = resp.status();
    if status.is_success() {
        return Ok(());
    }
    let text = resp.text().await.unwrap_or_default();
    Err(AttemptError::Status {
        status: status.as_u16(),
        body: text.chars().take(200).collect(),
    })
}

/// POSTs `body` to `url`: one attempt, then one retry after each of `delays` while the
/// failure is retryable; each attempt signed when `signing` is given.
pub async fn deliver(
    client: &reqwest::Client,
    url: &str,
    body: &Value,
    delays: &[Duration],
    signing: Option<&Signing>,
) -> Delivery {
    // Serialised once: every attempt (and its signature) covers the same bytes.
    let body = serde_json::to_vec(body).unwrap_or_default();
    let mut errors = Vec::new();
    let mut attempts = 0;
    let mut waits = delays.iter();
    loop {
        attempts += 1;
        match attempt(client, url, &body, signing).await {
            Ok(()) => {
                return Delivery {
                    delivered: true,
                    attempts,
                    errors,
                };
            }
            Err(e) => {
                let again = e.retryable();
                errors.push(e);
                match waits.next() {
                    Some(d) if again => tokio::time::sleep(*d).await,
                    _ => {
                        return Delivery {
                            delivered: false,
                            attempts,
                            errors,
                        };
                    }
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use tokio::io::{AsyncReadExt, AsyncWriteExt};

    #[test]
    fn backoff_doubles_from_the_base_and_is_capped() {
        let d = backoff_delays(5, 1.0);
        let secs: Vec<f64> = d.iter().map(|d| d.as_secs_f64()).collect();
        assert_eq!(secs, vec![1.0, 2.0, 4.0, 8.0, 16.0]);
        assert!(backoff_delays(0, 1.0).is_empty());
        let long = backoff_delays(20, 1.0);
        assert_eq!(long[19], MAX_BACKOFF);
        assert!(long.windows(2).all(|w| w[0] <= w[1]));
        assert_eq!(backoff_delays(3, 0.0), vec![Duration::ZERO; 3]);
    }

    #[test]
    fn which_answers_are_retried() {
        for s in [500, 502, 503, 408, 429] {
            assert!(retryable_status(s), "{s}");
        }
        for s in [400, 401, 403, 404, 422] {
            assert!(!retryable_status(s), "{s}");
        }
        assert!(AttemptError::Transport("refused".into()).retryable());
    }

    /// A server that answers each connection with the next status of `statuses`.
    async fn server(statuses: Vec<u16>) -> (String, tokio::task::JoinHandle<Vec<String>>) {
        let l = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
        let url = format!("http://{}/hook", l.local_addr().unwrap());
        let task = tokio::spawn(async move {
            let mut bodies = Vec::new();
            for status in statuses {
                let (mut s, _) = l.accept().await.unwrap();
                let mut buf = Vec::new();
                let mut chunk = [0u8; 4096];
                loop {
                    let n = s.read(&mut chunk).await.unwrap();
                    buf.extend_from_slice(&chunk[..n]);
                    let text = String::from_utf8_lossy(&buf).to_string();
                    if let Some((head, body)) = text.split_once("\r\n\r\n") {
                        let len = head
                            .lines()
                            .find_map(|l| {
                                l.to_ascii_lowercase()
                                    .strip_prefix("content-length:")
                                    .map(|v| v.trim().parse::<usize>().unwrap())
                            })
                            .unwrap_or(0);
                        if body.len() >= len {
                            bodies.push(body.to_string());
                            break;
                        }
                    }
                    if n == 0 {
                        break;
                    }
                }
                let resp = format!(
                    "HTTP/1.1 {status} X\r\ncontent-length: 2\r\nconnection: close\r\n\r\nno"
                );
                s.write_all(resp.as_bytes()).await.unwrap();
            }
            bodies
        });
        (url, task)
    }

    #[tokio::test]
    async fn retries_until_a_2xx_and_stops_on_a_refusal() {
        let client = reqwest::Client::new();
        let body = serde_json::json!({"verdict": "ok"});
        let (url, task) = server(vec![503, 500, 204]).await;
        let d = deliver(&client, &url, &body, &backoff_delays(5, 0.01), None).await;
        assert!(d.delivered, "{d:?}");
        assert_eq!(d.attempts, 3);
        assert_eq!(
            d.errors[0],
            AttemptError::Status {
                status: 503,
                body: "no".into()
            }
        );
        let bodies = task.await.unwrap();
        assert!(bodies.iter().all(|b| b.contains("\"verdict\":\"ok\"")));

        let (url, task) = server(vec![500, 422]).await;
        let d = deliver(&client, &url, &body, &backoff_delays(5, 0.01), None).await;
        assert!(!d.delivered);
        assert_eq!(d.attempts, 2, "a 422 is not retried");
        task.await.unwrap();

        let (url, task) = server(vec![500, 500]).await;
        let d = deliver(&client, &url, &body, &backoff_delays(1, 0.01), None).await;
        assert_eq!((d.delivered, d.attempts), (false, 2), "one retry only");
        task.await.unwrap();
    }

    #[test]
    fn signatures_match_an_independent_hmac_and_verify() {
        let key = b"0123456789abcdef";
        let body = br#"{"a":1}"#;
        // Python's hmac.new(key, b'1700000000.{"a":1}', hashlib.sha256).hexdigest().
        assert_eq!(
            signature(key, 1_700_000_000, body),
            "sha256=9eb18f493f8ec135d9eb2dad817c369bb4e9cbfa818657897a7437c1cd8c3a23"
        );
        let sig = signature(key, 1_700_000_000, body);
        let now = 1_700_000_100;
        assert_eq!(verify(key, "1700000000", &sig, body, now, 300), Ok(()));
        assert_eq!(
            verify(key, "1700000000", &sig, br#"{"a":2}"#, now, 300),
            Err(VerifyError::Mismatch)
        );
        assert_eq!(
            verify(b"another secret!!", "1700000000", &sig, body, now, 300),
            Err(VerifyError::Mismatch)
        );
        // The timestamp is signed too: moving it breaks the signature.
        assert_eq!(
            verify(key, "1700000001", &sig, body, now, 300),
            Err(VerifyError::Mismatch)
        );
        assert!(matches!(
            verify(key, "1700000000", &sig, body, now + 1000, 300),
            Err(VerifyError::Stale { age_s: 1100, .. })
        ));
        for (ts, sig) in [
            ("soon", sig.as_str()),
            ("1700000000", "md5=00"),
            ("1700000000", "sha256=zz"),
        ] {
            assert!(
                matches!(
                    verify(key, ts, sig, body, now, 300),
                    Err(VerifyError::Header { .. })
                ),
                "{ts} {sig}"
            );
        }
    }
}
