//! Audit log, API tokens and schedules.
//!
//! Tokens: [`Store::add_token`] returns the secret once; only its SHA-256 is stored.
//! Verification hashes the presented token and looks the hash up. The lookup's timing
//! can reveal at most something about the *hash* of a guess, which does not help
//! forge a token (that would need a SHA-256 preimage of a 256-bit random value), so a
//! constant-time comparison is not needed on top of it.

use super::error::{StoreError, db};
use super::images::sha256_hex;
use super::sessions::{parse_json, to_json};
use super::types::*;
use super::{Store, now_ms};
use rand::RngCore;

/// Prefix of every token (lets secret scanners recognise leaked ones).
pub const TOKEN_PREFIX: &str = "armcal_";

/// How stale a token's `last_used_at_ms` may get before verification rewrites it.
const LAST_USED_RESOLUTION_MS: i64 = 60_000;

#[derive(sqlx::FromRow)]
struct AuditRow {
    id: i64,
    at_ms: i64,
    actor: String,
    action: String,
    target: Option<String>,
    detail_json: String,
}

#[derive(sqlx::FromRow)]
struct TokenRow {
    id: i64,
    name: String,
    role: String,
    created_at_ms: i64,
    last_used_at_ms: Option<i64>,
    revoked_at_ms: Option<i64>,
}

impl TryFrom<TokenRow> for ApiToken {
    type Error = StoreError;
    fn try_from(r: TokenRow) -> Result<Self, StoreError> {
        Ok(ApiToken {
            id: TokenId(r.id),
            role: Role::parse(&r.role).ok_or_else(|| StoreError::Corrupt {
                table: "api_tokens",
                id: r.id,
                reason: format!("unknown role '{}'", r.role),
            })?,
            name: r.name,
            created_at_ms: r.created_at_ms,
            last_used_at_ms: r.last_used_at_ms,
            revoked_at_ms: r.revoked_at_ms,
        })
    }
}

#[derive(sqlx::FromRow)]
pub(super) struct ScheduleRow {
    id: i64,
    name: String,
    kind: String,
    cron: String,
    parameters_json: String,
    enabled: bool,
    last_run_at_ms: Option<i64>,
    created_at_ms: i64,
    updated_at_ms: i64,
}

impl TryFrom<ScheduleRow> for Schedule {
    type Error = StoreError;
    fn try_from(r: ScheduleRow) -> Result<Self, StoreError> {
        let bad = |reason: String| StoreError::Corrupt {
            table: "schedules",
            id: r.id,
            reason,
        };
        Ok(Schedule {
            id: ScheduleId(r.id),
            kind: ScheduleKind::parse(&r.kind)
                .ok_or_else(|| bad(format!("unknown kind '{}'", r.kind)))?,
            parameters: parse_json(&r.parameters_json, "schedules", r.id)?,
            name: r.name,
            cron: r.cron,
            enabled: r.enabled,
            last_run_at_ms: r.last_run_at_ms,
            created_at_ms: r.created_at_ms,
            updated_at_ms: r.updated_at_ms,
        })
    }
}

/// Counts of stored things, for `/metrics`.
#[derive(Debug, Clone, Default)]
pub struct MetricCounts {
    /// (state, sessions).
    pub sessions: Vec<(String, i64)>,
    /// Captures.
    pub captures: i64,
    /// (status, solves).
    pub solves: Vec<(String, i64)>,
    /// method → (done solves, total seconds).
    pub solve_seconds: Vec<(String, (i64, f64))>,
    /// Calibrations.
    pub calibrations: i64,
}

impl Store {
    /// Counts for `/metrics`: sessions by state, captures, solves by status, finished
    /// solve durations by method (count, total seconds), calibrations.
    pub async fn metric_counts(&self) -> Result<MetricCounts, StoreError> {
        let sessions: Vec<(String, i64)> =
            sqlx::query_as("SELECT state, COUNT(*) FROM sessions GROUP BY state ORDER BY state")
                .fetch_all(&self.pool)
                .await
                .map_err(db("counting sessions"))?;
        let captures: i64 = sqlx::query_scalar("SELECT COUNT(*) FROM captures")
            .fetch_one(&self.pool)
            .await
            .map_err(db("counting captures"))?;
        let solves: Vec<(String, i64)> =
            sqlx::query_as("SELECT status, COUNT(*) FROM solves GROUP BY status ORDER BY status")
                .fetch_all(&self.pool)
                .await
                .map_err(db("counting solves"))?;
        let durations: Vec<(String, i64, Option<i64>)> = sqlx::query_as(
            "SELECT method, COUNT(*), SUM(finished_at_ms - started_at_ms) FROM solves
             WHERE status = 'done' AND started_at_ms IS NOT NULL AND finished_at_ms IS NOT NULL
             GROUP BY method ORDER BY method",
        )
        .fetch_all(&self.pool)
        .await
        .map_err(db("summing solve times"))?;
        let calibrations: i64 = sqlx::query_scalar("SELECT COUNT(*) FROM calibrations")
            .fetch_one(&self.pool)
            .await
            .map_err(db("counting calibrations"))?;
        Ok(MetricCounts {
            sessions,
            captures,
            solves,
            solve_seconds: durations
                .into_iter()
                .map(|(m, n, ms)| (m, (n, ms.unwrap_or(0) as f64 / 1e3)))
                .collect(),
            calibrations,
        })
    }

    /// Appends to the audit log.
    pub async fn audit(
        &self,
        actor: &str,
        action: &str,
        target: Option<&str>,
        detail: serde_json::Value,
    ) -> Result<AuditId, StoreError> {
        if actor.is_empty() || action.is_empty() {
            return Err(StoreError::invalid(
                "audit entry",
                "actor and action must not be empty",
            ));
        }
        let id = sqlx::query(
            "INSERT INTO audit_log (at_ms, actor, action, target, detail_json) VALUES (?, ?, ?, ?, ?)",
        )
        .bind(now_ms())
        .bind(actor)
        .bind(action)
        .bind(target)
        .bind(to_json(&detail)?)
        .execute(&self.pool)
        .await
        .map_err(db("writing the audit log"))?
        .last_insert_rowid();
        Ok(AuditId(id))
    }

    /// Audit entries, newest first: at most `limit`, with ids below `before` if given
    /// (pass the last id of a page to get the next).
    pub async fn list_audit(
        &self,
        limit: u32,
        before: Option<AuditId>,
    ) -> Result<Vec<AuditEntry>, StoreError> {
        let rows: Vec<AuditRow> = sqlx::query_as(
            "SELECT id, at_ms, actor, action, target, detail_json FROM audit_log
             WHERE ?1 IS NULL OR id < ?1 ORDER BY id DESC LIMIT ?2",
        )
        .bind(before.map(|b| b.0))
        .bind(i64::from(limit))
        .fetch_all(&self.pool)
        .await
        .map_err(db("reading the audit log"))?;
        rows.into_iter()
            .map(|r| {
                Ok(AuditEntry {
                    id: AuditId(r.id),
                    at_ms: r.at_ms,
                    detail: parse_json(&r.detail_json, "audit_log", r.id)?,
                    actor: r.actor,
                    action: r.action,
                    target: r.target,
                })
            })
            .collect()
    }

    /// Creates a token; returns its record and the secret, which is not stored and
    /// cannot be shown again.
    pub async fn add_token(
        &self,
        name: &str,
        role: Role,
    ) -> Result<(ApiToken, String), StoreError> {
        if name.trim().is_empty() {
            return Err(StoreError::invalid("new token", "name must not be empty"));
        }
        let mut bytes = [0u8; 32];
        rand::rng().fill_bytes(&mut bytes);
        let secret = format!("{TOKEN_PREFIX}{}", hex::encode(bytes));
        let result = sqlx::query(
            "INSERT INTO api_tokens (name, role, token_sha256, created_at_ms) VALUES (?, ?, ?, ?)",
        )
        .bind(name)
        .bind(role.as_str())
        .bind(sha256_hex(secret.as_bytes()))
        .bind(now_ms())
        .execute(&self.pool)
        .await;
        let id = match result {
            Ok(r) => r.last_insert_rowid(),
            Err(sqlx::Error::Database(e)) if e.is_unique_violation() => {
                return Err(StoreError::conflict(
                    format!("creating token '{name}'"),
                    "a token with this name exists; choose another name or revoke the old token",
                ));
            }
            Err(e) => return Err(db("creating a token")(e)),
        };
        let token = self.get_token(TokenId(id)).await?;
        Ok((token, secret))
    }

    /// A token's record by id.
    pub async fn get_token(&self, id: TokenId) -> Result<ApiToken, StoreError> {
        sqlx::query_as::<_, TokenRow>(
            "SELECT id, name, role, created_at_ms, last_used_at_ms, revoked_at_ms FROM api_tokens WHERE id = ?",
        )
        .bind(id.0)
        .fetch_optional(&self.pool)
        .await
        .map_err(db("reading a token"))?
        .ok_or_else(|| StoreError::not_found("token", id))?
        .try_into()
    }

    /// All tokens (without secrets), by id.
    pub async fn list_tokens(&self) -> Result<Vec<ApiToken>, StoreError> {
        sqlx::query_as::<_, TokenRow>(
            "SELECT id, name, role, created_at_ms, last_used_at_ms, revoked_at_ms FROM api_tokens ORDER BY id",
        )
        .fetch_all(&self.pool)
        .await
        .map_err(db("listing tokens"))?
        .into_iter()
        .map(ApiToken::try_from)
        .collect()
    }

    /// The token a presented secret belongs to, if it is known and not revoked; marks
    /// it used.
    pub async fn verify_token(&self, secret: &str) -> Result<Option<ApiToken>, StoreError> {
        if !secret.starts_with(TOKEN_PREFIX) {
            return Ok(None);
        }
        let hash = sha256_hex(secret.as_bytes());
        let row: Option<TokenRow> = sqlx::query_as(
            "SELECT id, name, role, created_at_ms, last_used_at_ms, revoked_at_ms
             FROM api_tokens WHERE token_sha256 = ? AND revoked_at_ms IS NULL",
        )
        .bind(&hash)
        .fetch_optional(&self.pool)
        .await
        .map_err(db("verifying a token"))?;
        let Some(mut token) = row.map(ApiToken::try_from).transpose()? else {
            return Ok(None);
        };
        // Every API request verifies a token: write `last_used` at most once a
        // minute so that reads do not queue behind the single writer.
        let now = now_ms();
        if token
            .last_used_at_ms
            .is_none_or(|t| now - t >= LAST_USED_RESOLUTION_MS)
        {
            sqlx::query("UPDATE api_tokens SET last_used_at_ms = ? WHERE id = ?")
                .bind(now)
                .bind(token.id.0)
                .execute(&self.pool)
                .await
                .map_err(db("marking a token used"))?;
            token.last_used_at_ms = Some(now);
        }
        Ok(Some(token))
    }

    /// Revokes a token (it stays listed, verification fails from now on).
    pub async fn revoke_token(&self, id: TokenId) -> Result<ApiToken, StoreError> {
        // One statement, so two admins revoking each other at once cannot both win:
        // the store always keeps an active admin token (else nobody could make one).
        let n = sqlx::query(
            "UPDATE api_tokens SET revoked_at_ms = COALESCE(revoked_at_ms, ?)
             WHERE id = ? AND (role != 'admin' OR revoked_at_ms IS NOT NULL
                 OR (SELECT COUNT(*) FROM api_tokens WHERE role = 'admin' AND revoked_at_ms IS NULL) > 1)",
        )
        .bind(now_ms())
        .bind(id.0)
        .execute(&self.pool)
        .await
        .map_err(db("revoking a token"))?
        .rows_affected();
        let token = self.get_token(id).await?;
        if n == 0 {
            return Err(StoreError::conflict(
                format!("revoking token '{}'", token.name),
                "it is the last active admin token; create another admin token first",
            ));
        }
        Ok(token)
    }

    /// Adds a schedule.
    pub async fn add_schedule(&self, s: NewSchedule) -> Result<ScheduleId, StoreError> {
        let what = format!("adding schedule '{}'", s.name);
        if !s.cron.trim_start().starts_with('@') && s.cron.split_whitespace().count() < 5 {
            return Err(StoreError::invalid(
                what,
                format!(
                    "'{}' is not a cron expression: give at least 5 fields (minute hour day month weekday)",
                    s.cron
                ),
            ));
        }
        let now = now_ms();
        let result = sqlx::query(
            "INSERT INTO schedules (name, kind, cron, parameters_json, enabled, created_at_ms, updated_at_ms)
             VALUES (?, ?, ?, ?, ?, ?, ?)",
        )
        .bind(&s.name)
        .bind(s.kind.as_str())
        .bind(s.cron.trim())
        .bind(to_json(&s.parameters)?)
        .bind(s.enabled)
        .bind(now)
        .bind(now)
        .execute(&self.pool)
        .await;
        match result {
            Ok(r) => Ok(ScheduleId(r.last_insert_rowid())),
            Err(sqlx::Error::Database(e)) if e.is_unique_violation() => Err(StoreError::conflict(
                what,
                "a schedule with this name exists; choose another name or change that schedule",
            )),
            Err(e) => Err(db("adding a schedule")(e)),
        }
    }

    /// All schedules, by id.
    pub async fn list_schedules(&self) -> Result<Vec<Schedule>, StoreError> {
        sqlx::query_as::<_, ScheduleRow>(
            "SELECT id, name, kind, cron, parameters_json, enabled, last_run_at_ms,
             created_at_ms, updated_at_ms FROM schedules ORDER BY id",
        )
        .fetch_all(&self.pool)
        .await
        .map_err(db("listing schedules"))?
        .into_iter()
        .map(Schedule::try_from)
        .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::super::test_util::*;
    use super::*;

    #[tokio::test]
    async fn audit_log_is_append_only_and_pages() {
        let (_dir, store) = store().await;
        for i in 0..5 {
            store
                .audit(
                    "alice",
                    "session.create",
                    Some(&format!("session/{i}")),
                    serde_json::json!({"i": i}),
                )
                .await
                .unwrap();
        }
        let page = store.list_audit(2, None).await.unwrap();
        assert_eq!(page.len(), 2);
        assert_eq!(page[0].detail["i"], 4);
        let next = store.list_audit(10, Some(page[1].id)).await.unwrap();
        assert_eq!(next.len(), 3);
        assert_eq!(next[0].detail["i"], 2);
        assert!(
            sqlx::query("DELETE FROM audit_log")
                .execute(store.pool())
                .await
                .is_err()
        );
        assert!(
            sqlx::query("UPDATE audit_log SET actor = 'mallory'")
                .execute(store.pool())
                .await
                .is_err()
        );
    }

    #[tokio::test]
    async fn tokens_store_only_hashes_and_verify() {
        let (_dir, store) = store().await;
        let (tok, secret) = store.add_token("mes", Role::Operator).await.unwrap();
        assert!(secret.starts_with(TOKEN_PREFIX));
        let stored: Vec<String> = sqlx::query_scalar("SELECT token_sha256 FROM api_tokens")
            .fetch_all(store.pool())
            .await
            .unwrap();
        assert_eq!(stored, vec![sha256_hex(secret.as_bytes())]);
        assert!(!stored[0].contains(&secret[TOKEN_PREFIX.len()..]));

        let v = store.verify_token(&secret).await.unwrap().unwrap();
        assert_eq!((v.id, v.role), (tok.id, Role::Operator));
        assert!(v.last_used_at_ms.is_some());
        assert!(store.verify_token("armcal_00").await.unwrap().is_none());
        assert!(store.verify_token("").await.unwrap().is_none());

        let err = store.add_token("mes", Role::Admin).await.unwrap_err();
        assert!(err.to_string().contains("choose another name"), "{err}");

        store.revoke_token(tok.id).await.unwrap();
        assert!(store.verify_token(&secret).await.unwrap().is_none());
        assert!(
            store.list_tokens().await.unwrap()[0]
                .revoked_at_ms
                .is_some()
        );

        // The last active admin token cannot go; with a second one, the first can.
        let (admin, _) = store.add_token("admin", Role::Admin).await.unwrap();
        let err = store.revoke_token(admin.id).await.unwrap_err();
        assert!(
            matches!(err, StoreError::Conflict { .. })
                && err.to_string().contains("last active admin"),
            "{err}"
        );
        assert!(
            store
                .get_token(admin.id)
                .await
                .unwrap()
                .revoked_at_ms
                .is_none()
        );
        let (other, _) = store.add_token("admin2", Role::Admin).await.unwrap();
        assert!(
            store
                .revoke_token(admin.id)
                .await
                .unwrap()
                .revoked_at_ms
                .is_some()
        );
        assert!(store.revoke_token(other.id).await.is_err());
        assert!(matches!(
            store.revoke_token(TokenId(999)).await,
            Err(StoreError::NotFound { .. })
        ));
    }

    #[tokio::test]
    async fn schedules() {
        let (_dir, store) = store().await;
        let s = store
            .add_schedule(NewSchedule {
                name: "nightly".into(),
                kind: ScheduleKind::DriftCheck,
                cron: "0 3 * * *".into(),
                parameters: serde_json::json!({"robot": "cell-a"}),
                enabled: true,
            })
            .await
            .unwrap();
        let mut bad = NewSchedule {
            name: "bad".into(),
            kind: ScheduleKind::Recalibrate,
            cron: "soon".into(),
            parameters: serde_json::json!({}),
            enabled: true,
        };
        assert!(matches!(
            store.add_schedule(bad.clone()).await,
            Err(StoreError::Invalid { .. })
        ));
        bad.name = "nightly".into();
        bad.cron = "0 4 * * *".into();
        assert!(matches!(
            store.add_schedule(bad).await,
            Err(StoreError::Conflict { .. })
        ));
        let list = store.list_schedules().await.unwrap();
        assert_eq!(list.len(), 1);
        assert_eq!((list[0].id, list[0].enabled), (s, true));
    }
}
