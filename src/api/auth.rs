//! Bearer-token auth: tokens are checked against the store's hashed tokens
//! ([`crate::store::Store::verify_token`]); roles are ordered viewer < operator < admin.
//! Handlers state what they need by taking [`Viewer`], [`Operator`] or [`Admin`] as an
//! extractor. With auth off (`--no-auth`, simulated cells only) every caller is `dev`
//! with the admin role. `EventSource` cannot send headers, so `GET /api/v1/events` also
//! accepts the token as `?access_token=`.

use super::{ApiError, AppState};
use crate::store::Role;
use axum::extract::FromRequestParts;
use axum::http::StatusCode;
use axum::http::request::Parts;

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
    let Some(secret) = presented_token(parts) else {
        return Err(ApiError::new(
            StatusCode::UNAUTHORIZED,
            "unauthorized",
            "this route needs a bearer token: send 'Authorization: Bearer <token>' (armcal serve prints an admin token at first start)",
        ));
    };
    let token = state
        .service
        .store()
        .verify_token(&secret)
        .await?
        .ok_or_else(|| {
            ApiError::new(
                StatusCode::UNAUTHORIZED,
                "unauthorized",
                "the bearer token is unknown or revoked; ask an admin for a valid token",
            )
        })?;
    if rank(token.role) < rank(need) {
        return Err(ApiError::new(
            StatusCode::FORBIDDEN,
            "forbidden",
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
