//! Bearer-token auth: tokens are checked against the store's hashed tokens
//! ([`crate::store::Store::verify_token`]); roles are ordered viewer < operator < admin.
//! Handlers state what they need by taking [`Viewer`], [`Operator`] or [`Admin`] as an
//! extractor. With auth off (`--no-auth`, simulated cells only) every caller is `dev`
//! with the admin role. `EventSource` cannot send headers, so `GET /api/v1/events` also
//! accepts the token as `?access_token=`.

use super::error::ErrorCode;
use super::{ApiError, AppState};
use crate::store::Role;
use axum::extract::{ConnectInfo, FromRequestParts};
use axum::http::request::Parts;
use std::collections::HashMap;
use std::net::{IpAddr, Ipv4Addr, SocketAddr};
use std::sync::Mutex;
use std::time::{Duration, Instant};

/// Default number of failed token checks allowed per client address within
/// [`FAILURE_WINDOW`] (`[server] auth_failure_limit` changes it).
pub const MAX_FAILURES: u32 = crate::config::ServerSection::DEFAULT_AUTH_FAILURE_LIMIT;
/// Window of the failure limit; an address over the limit is refused until it ends.
pub const FAILURE_WINDOW: Duration = Duration::from_secs(60);

/// Failed token checks per client address (guessing tokens gets slow, not possible:
/// after `limit` failures in [`FAILURE_WINDOW`] the address gets 429 until the window
/// ends, without its tokens being looked at).
#[derive(Debug)]
pub struct AuthFailures {
    /// Failures that lock an address out (at least 1).
    limit: u32,
    by_addr: Mutex<HashMap<IpAddr, (u32, Instant)>>,
}

impl Default for AuthFailures {
    fn default() -> Self {
        Self::new(MAX_FAILURES)
    }
}

impl AuthFailures {
    /// A limiter that locks an address out after `limit` failures in [`FAILURE_WINDOW`]
    /// (a `limit` of 0 is taken as 1).
    pub fn new(limit: u32) -> Self {
        AuthFailures {
            limit: limit.max(1),
            by_addr: Mutex::default(),
        }
    }

    /// Failures that lock an address out.
    pub fn limit(&self) -> u32 {
        self.limit
    }

    /// Seconds left of a lock-out of `addr`, if it is locked out.
    fn locked(&self, addr: IpAddr) -> Option<u64> {
        let m = self.by_addr.lock().unwrap_or_else(|p| p.into_inner());
        let (n, since) = m.get(&addr)?;
        let left = FAILURE_WINDOW.checked_sub(since.elapsed())?;
        (*n >= self.limit).then(|| left.as_secs().max(1))
    }

    fn fail(&self, addr: IpAddr) {
        let mut m = self.by_addr.lock().unwrap_or_else(|p| p.into_inner());
        // Bound the memory an address scan could take.
        if m.len() > 10_000 {
            m.retain(|_, (_, since)| since.elapsed() < FAILURE_WINDOW);
        }
        let e = m.entry(addr).or_insert((0, Instant::now()));
        if e.1.elapsed() >= FAILURE_WINDOW {
            *e = (0, Instant::now());
        }
        e.0 += 1;
    }
}

fn client_addr(parts: &Parts) -> IpAddr {
    parts
        .extensions
        .get::<ConnectInfo<SocketAddr>>()
        .map_or(IpAddr::V4(Ipv4Addr::UNSPECIFIED), |c| c.0.ip())
}

/// Who made a request.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Caller {
    /// Token name (`dev` without auth).
    pub name: String,
    /// Role.
    pub role: Role,
}

fn rank(r: Role) -> u8 {
    match r {
        Role::Viewer => 0,
        Role::Operator => 1,
        Role::Admin => 2,
    }
}

fn presented_token(parts: &Parts) -> Option<String> {
    if let Some(h) = parts.headers.get(axum::http::header::AUTHORIZATION) {
        let text = h.to_str().ok()?;
        let (scheme, token) = text.split_once(' ')?;
        return scheme
            .eq_ignore_ascii_case("bearer")
            .then(|| token.trim().to_string());
    }
    if parts.uri.path().ends_with("/events") {
        let query = parts.uri.query()?;
        return query
            .split('&')
            .filter_map(|kv| kv.split_once('='))
            .find(|(k, _)| *k == "access_token")
            .map(|(_, v)| v.to_string());
    }
    None
}

/// Checks the request's token for at least role `need`.
pub async fn authorize(parts: &Parts, state: &AppState, need: Role) -> Result<Caller, ApiError> {
    if !state.auth {
        return Ok(Caller {
            name: "dev".into(),
            role: Role::Admin,
        });
    }
    let addr = client_addr(parts);
    if let Some(wait_s) = state.auth_failures.locked(addr) {
        return Err(ApiError::new(
            ErrorCode::TooManyAuthFailures, format!(
                "{} failed token checks from {addr} within {} s; wait {wait_s} s and use a valid token",
                state.auth_failures.limit(),
                FAILURE_WINDOW.as_secs()
            ),
        )
        .with_detail(serde_json::json!({"retry_after_s": wait_s})));
    }
    let Some(secret) = presented_token(parts) else {
        return Err(ApiError::new(
            ErrorCode::Unauthorized,
            "this route needs a bearer token: send 'Authorization: Bearer <token>' (armcal serve prints an admin token at first start)",
        ));
    };
    let token = state
        .service
        .store()
        .verify_token(&secret)
        .await?
        .ok_or_else(|| {
            state.auth_failures.fail(addr);
            ApiError::new(
                ErrorCode::Unauthorized,
                "the bearer token is unknown or revoked; ask an admin for a valid token",
            )
        })?;
    if rank(token.role) < rank(need) {
        return Err(ApiError::new(
            ErrorCode::Forbidden,
            format!(
                "token '{}' has role '{}'; this action needs '{}' or higher",
                token.name, token.role, need
            ),
        )
        .with_detail(serde_json::json!({"role": token.role, "needed": need})));
    }
    Ok(Caller {
        name: token.name,
        role: token.role,
    })
}

macro_rules! role_extractor {
    ($(#[$doc:meta])* $name:ident, $role:expr) => {
        $(#[$doc])*
        #[derive(Debug, Clone)]
        pub struct $name(pub Caller);

        impl FromRequestParts<AppState> for $name {
            type Rejection = ApiError;

            async fn from_request_parts(
                parts: &mut Parts,
                state: &AppState,
            ) -> Result<Self, Self::Rejection> {
                authorize(parts, state, $role).await.map($name)
            }
        }
    };
}

role_extractor!(
    /// A caller with at least the viewer role.
    Viewer,
    Role::Viewer
);
role_extractor!(
    /// A caller with at least the operator role.
    Operator,
    Role::Operator
);
role_extractor!(
    /// A caller with the admin role.
    Admin,
    Role::Admin
);
