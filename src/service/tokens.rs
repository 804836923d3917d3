//! API tokens: what an admin lists, creates and revokes through the API. The secret of
//! a new token is returned once and stored only as its hash.

use super::{Service, ServiceError};
use crate::store::{ApiToken, Role, TokenId};
use serde::{Deserialize, Serialize};
use utoipa::ToSchema;

/// Longest token name, in characters.
pub const MAX_TOKEN_NAME: usize = 64;

/// A token to create.
#[derive(Debug, Clone, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct TokenRequest {
    /// Unique name, 1 to 64 characters without control characters (who or what uses
    /// it: `mes-line-3`, `technician-anna`).
    #[schema(min_length = 1, max_length = 64)]
    pub name: String,
    /// What it may do.
    pub role: Role,
}

/// A created token with its secret, shown this once.
#[derive(Debug, Clone, Serialize, ToSchema)]
pub struct NewToken {
    /// The stored record.
    pub token: ApiToken,
    /// The bearer secret (`Authorization: Bearer <secret>`); not retrievable later.
    pub secret: String,
}

impl Service {
    /// Every token (revoked ones included, without secrets), by id.
    pub async fn tokens(&self) -> Result<Vec<ApiToken>, ServiceError> {
        Ok(self.store().list_tokens().await?)
    }

    /// Creates a token; a name in use is a conflict.
    pub async fn create_token(&self, r: TokenRequest) -> Result<NewToken, ServiceError> {
        let name = r.name.trim();
        if name.is_empty()
            || name.chars().count() > MAX_TOKEN_NAME
            || name.chars().any(char::is_control)
        {
            return Err(ServiceError::Invalid {
                what: "token name".into(),
                reason: format!(
                    "give 1 to {MAX_TOKEN_NAME} characters without control characters (got {:?})",
                    r.name
                ),
            });
        }
        let (token, secret) = self.store().add_token(name, r.role).await?;
        Ok(NewToken { token, secret })
    }

    /// Revokes a token (it stays listed); the last active admin token is refused.
    pub async fn revoke_token(&self, id: TokenId) -> Result<ApiToken, ServiceError> {
        Ok(self.store().revoke_token(id).await?)
    }
}
