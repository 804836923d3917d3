//! `/api/v1/tokens` (admin): the bearer tokens of this daemon.
//!
//! - `GET /tokens`: every token without its secret, revoked ones included.
//! - `POST /tokens` `{"name", "role"}` → 201 `{"token", "secret"}`; the secret is shown
//!   this once. A name in use is 409.
//! - `DELETE /tokens/{id}` → 200 with the revoked record (it stays listed and fails
//!   verification from now on); the last active admin token is refused with 409, since
//!   without one nobody could create tokens again.
//!
//! Every call that changes a token is audit-logged (never with the secret).

use super::AppState;
use super::audit::audit;
use super::auth::Admin;
use super::error::{ApiResult, ErrorBody};
use super::extract::{ApiJson, ApiPath};
use crate::service::{NewToken, TokenRequest};
use crate::store::{ApiToken, TokenId};
use axum::Json;
use axum::extract::State;
use axum::http::StatusCode;
use serde_json::json;
use utoipa_axum::router::OpenApiRouter;
use utoipa_axum::routes;

pub(super) fn router() -> OpenApiRouter<AppState> {
    OpenApiRouter::new()
        .routes(routes!(list, create))
        .routes(routes!(revoke))
}

/// Every API token (no secrets), revoked ones included
#[utoipa::path(
    get,
    path = "/tokens",
    operation_id = "list_tokens",
    tag = "tokens",
    security(("bearer" = ["admin"])),
    responses((status = 200, body = Vec<ApiToken>))
)]
async fn list(_: Admin, State(st): State<AppState>) -> ApiResult<Json<Vec<ApiToken>>> {
    Ok(Json(st.service.tokens().await?))
}

/// Create a token; its secret is in this answer only
#[utoipa::path(
    post,
    path = "/tokens",
    operation_id = "create_token",
    tag = "tokens",
    request_body = TokenRequest,
    security(("bearer" = ["admin"])),
    responses(
        (status = 201, description = "Created; keep the secret, it is not shown again", body = NewToken),
        (status = 409, description = "The name is in use", body = ErrorBody),
        (status = 422, description = "Bad body or name", body = ErrorBody),
    )
)]
async fn create(
    Admin(caller): Admin,
    State(st): State<AppState>,
    ApiJson(req): ApiJson<TokenRequest>,
) -> ApiResult<(StatusCode, Json<NewToken>)> {
    let t = st.service.create_token(req).await?;
    audit(
        &st,
        &caller,
        "token.create",
        format!("token/{}", t.token.id),
        json!({"name": t.token.name, "role": t.token.role}),
    )
    .await;
    Ok((StatusCode::CREATED, Json(t)))
}

/// Revoke a token (it stays listed; requests with it fail from now on)
#[utoipa::path(
    delete,
    path = "/tokens/{id}",
    operation_id = "revoke_token",
    tag = "tokens",
    params(("id" = i64, Path, description = "Token id")),
    security(("bearer" = ["admin"])),
    responses(
        (status = 200, description = "Revoked (revoking a revoked token changes nothing)", body = ApiToken),
        (status = 404, description = "No such token", body = ErrorBody),
        (status = 409, description = "The last active admin token", body = ErrorBody),
    )
)]
async fn revoke(
    Admin(caller): Admin,
    State(st): State<AppState>,
    ApiPath(id): ApiPath<i64>,
) -> ApiResult<Json<ApiToken>> {
    let t = st.service.revoke_token(TokenId(id)).await?;
    audit(
        &st,
        &caller,
        "token.revoke",
        format!("token/{id}"),
        json!({"name": t.name}),
    )
    .await;
    Ok(Json(t))
}
