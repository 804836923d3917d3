//! Solves: queued, run and finished with a result or an error.

use super::error::{StoreError, db};
use super::sessions::{parse_json, to_json};
use super::types::*;
use super::{Store, now_ms};

/// `solves` as stored.
#[derive(sqlx::FromRow)]
struct SolveRow {
    id: i64,
    session_id: i64,
    method: String,
    options_json: String,
    status: String,
    result_json: Option<String>,
    error: Option<String>,
    log: String,
    armcal_version: String,
    created_at_ms: i64,
    started_at_ms: Option<i64>,
    finished_at_ms: Option<i64>,
}

impl TryFrom<SolveRow> for Solve {
    type Error = StoreError;
    fn try_from(r: SolveRow) -> Result<Self, StoreError> {
        let status = SolveStatus::parse(&r.status).ok_or_else(|| StoreError::Corrupt {
            table: "solves",
            id: r.id,
            reason: format!("unknown status '{}'", r.status),
        })?;
        Ok(Solve {
            id: SolveId(r.id),
            session: SessionId(r.session_id),
            method: r.method,
            options: parse_json(&r.options_json, "solves", r.id)?,
            status,
            result: r
                .result_json
                .as_deref()
                .map(|t| parse_json(t, "solves", r.id))
                .transpose()?,
            error: r.error,
            log: r.log,
            armcal_version: r.armcal_version,
            created_at_ms: r.created_at_ms,
            started_at_ms: r.started_at_ms,
            finished_at_ms: r.finished_at_ms,
        })
    }
}

/// Column list of the row struct, in its order.
macro_rules! solve_columns {
    () => {
        "id, session_id, method, options_json, status, result_json, error, log, armcal_version, created_at_ms, started_at_ms, finished_at_ms"
    };
}

impl Store {
    /// Queues a solve of a session's captures. `method` must be one of
    /// [`crate::calib::Method`]'s names.
    pub async fn add_solve(&self, s: NewSolve) -> Result<SolveId, StoreError> {
        if let Err(reason) = crate::calib::Method::parse(&s.method, None) {
            return Err(StoreError::invalid(
                format!("solve of session {}", s.session),
                reason,
            ));
        }
        if !s.options.is_object() {
            return Err(StoreError::invalid(
                format!("solve of session {}", s.session),
                "options must be a JSON object",
            ));
        }
        self.get_session(s.session).await?;
        let id = sqlx::query(
            "INSERT INTO solves (session_id, method, options_json, armcal_version, created_at_ms)
             VALUES (?, ?, ?, ?, ?)",
        )
        .bind(s.session.0)
        .bind(&s.method)
        .bind(to_json(&s.options)?)
        .bind(env!("CARGO_PKG_VERSION"))
        .bind(now_ms())
        .execute(&self.pool)
        .await
        .map_err(db("queueing a solve"))?
        .last_insert_rowid();
        Ok(SolveId(id))
    }

    /// A solve by id.
    pub async fn get_solve(&self, id: SolveId) -> Result<Solve, StoreError> {
        let sql = concat!("SELECT ", solve_columns!(), " FROM solves WHERE id = ?");
        sqlx::query_as::<_, SolveRow>(sql)
            .bind(id.0)
            .fetch_optional(&self.pool)
            .await
            .map_err(db("reading a solve"))?
            .ok_or_else(|| StoreError::not_found("solve", id))?
            .try_into()
    }

    /// Solves of a session, oldest first.
    pub async fn list_solves(&self, session: SessionId) -> Result<Vec<Solve>, StoreError> {
        self.get_session(session).await?;
        let sql = concat!(
            "SELECT ",
            solve_columns!(),
            " FROM solves WHERE session_id = ? ORDER BY id"
        );
        sqlx::query_as::<_, SolveRow>(sql)
            .bind(session.0)
            .fetch_all(&self.pool)
            .await
            .map_err(db("listing solves"))?
            .into_iter()
            .map(Solve::try_from)
            .collect()
    }

    /// Compare-and-set of a solve's status with the fields that go with it.
    async fn move_solve(
        &self,
        id: SolveId,
        to: SolveStatus,
        result: Option<String>,
        error: Option<String>,
    ) -> Result<Solve, StoreError> {
        // Compare-and-set; a concurrent change (a worker starting the solve while it is
        // being cancelled) makes the update miss, so re-read and try again.
        for _ in 0..3 {
            let current = self.get_solve(id).await?;
            let refuse = |from: SolveStatus| StoreError::InvalidTransition {
                what: "solve",
                id: id.0,
                from: from.to_string(),
                to: to.to_string(),
                allowed: list_states(from.next()),
            };
            if !current.status.next().contains(&to) {
                return Err(refuse(current.status));
            }
            let now = now_ms();
            let (started, finished) = match to {
                SolveStatus::Running => (Some(now), None),
                _ => (current.started_at_ms, Some(now)),
            };
            let n = sqlx::query(
                "UPDATE solves SET status = ?, result_json = ?, error = ?, started_at_ms = ?, finished_at_ms = ?
                 WHERE id = ? AND status = ?",
            )
            .bind(to.as_str())
            .bind(&result)
            .bind(&error)
            .bind(started)
            .bind(finished)
            .bind(id.0)
            .bind(current.status.as_str())
            .execute(&self.pool)
            .await
            .map_err(db("changing a solve's status"))?
            .rows_affected();
            if n == 1 {
                return self.get_solve(id).await;
            }
        }
        let now = self.get_solve(id).await?.status;
        Err(StoreError::InvalidTransition {
            what: "solve",
            id: id.0,
            from: now.to_string(),
            to: to.to_string(),
            allowed: list_states(now.next()),
        })
    }

    /// Marks a queued solve as running (a worker took it).
    pub async fn start_solve(&self, id: SolveId) -> Result<Solve, StoreError> {
        self.move_solve(id, SolveStatus::Running, None, None).await
    }

    /// Finishes a solve: `Done` from running, `Failed` from running, `Cancelled` from
    /// queued or running.
    pub async fn finish_solve(
        &self,
        id: SolveId,
        outcome: SolveOutcome,
    ) -> Result<Solve, StoreError> {
        match outcome {
            SolveOutcome::Done(result) => {
                self.move_solve(id, SolveStatus::Done, Some(to_json(&result)?), None)
                    .await
            }
            SolveOutcome::Failed(error) => {
                self.move_solve(id, SolveStatus::Failed, None, Some(error))
                    .await
            }
            SolveOutcome::Cancelled => {
                self.move_solve(id, SolveStatus::Cancelled, None, None)
                    .await
            }
        }
    }

    /// Appends text to a solve's log (a newline is added after it).
    pub async fn append_solve_log(&self, id: SolveId, text: &str) -> Result<(), StoreError> {
        let n = sqlx::query("UPDATE solves SET log = log || ? || char(10) WHERE id = ?")
            .bind(text)
            .bind(id.0)
            .execute(&self.pool)
            .await
            .map_err(db("appending to a solve's log"))?
            .rows_affected();
        if n == 0 {
            return Err(StoreError::not_found("solve", id));
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::super::test_util::*;
    use super::*;

    fn new_solve(session: SessionId) -> NewSolve {
        NewSolve {
            session,
            method: "ba".into(),
            options: serde_json::json!({"robust": true}),
        }
    }

    #[tokio::test]
    async fn solve_life_cycle() {
        let (_dir, store) = store().await;
        let s = store.create_session(new_session()).await.unwrap();
        let id = store.add_solve(new_solve(s)).await.unwrap();
        let q = store.get_solve(id).await.unwrap();
        assert_eq!(q.status, SolveStatus::Queued);
        assert_eq!(q.options["robust"], true);
        // Cannot finish a solve that never started.
        let err = store
            .finish_solve(id, SolveOutcome::Done(serde_json::json!({})))
            .await
            .unwrap_err();
        assert!(matches!(err, StoreError::InvalidTransition { .. }), "{err}");
        let r = store.start_solve(id).await.unwrap();
        assert_eq!(r.status, SolveStatus::Running);
        assert!(r.started_at_ms.is_some());
        store.append_solve_log(id, "iteration 1").await.unwrap();
        store.append_solve_log(id, "iteration 2").await.unwrap();
        let d = store
            .finish_solve(id, SolveOutcome::Done(serde_json::json!({"rms_px": 0.2})))
            .await
            .unwrap();
        assert_eq!(d.status, SolveStatus::Done);
        assert_eq!(d.result.unwrap()["rms_px"], 0.2);
        assert_eq!(d.log, "iteration 1\niteration 2\n");
        assert!(d.finished_at_ms >= d.started_at_ms);
        assert!(store.start_solve(id).await.is_err());

        let f = store.add_solve(new_solve(s)).await.unwrap();
        store.start_solve(f).await.unwrap();
        let f = store
            .finish_solve(f, SolveOutcome::Failed("singular".into()))
            .await
            .unwrap();
        assert_eq!(f.error.as_deref(), Some("singular"));
        let c = store.add_solve(new_solve(s)).await.unwrap();
        let c = store
            .finish_solve(c, SolveOutcome::Cancelled)
            .await
            .unwrap();
        assert_eq!(c.status, SolveStatus::Cancelled);
        assert_eq!(store.list_solves(s).await.unwrap().len(), 3);
    }

    #[tokio::test]
    async fn solve_inputs_are_checked() {
        let (_dir, store) = store().await;
        let s = store.create_session(new_session()).await.unwrap();
        let mut bad = new_solve(s);
        bad.method = "magic".into();
        assert!(matches!(
            store.add_solve(bad).await,
            Err(StoreError::Invalid { .. })
        ));
        assert!(matches!(
            store.add_solve(new_solve(SessionId(77))).await,
            Err(StoreError::NotFound {
                what: "session",
                ..
            })
        ));
        assert!(matches!(
            store.get_solve(SolveId(5)).await,
            Err(StoreError::NotFound { what: "solve", .. })
        ));
    }
}
