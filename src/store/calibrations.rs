//! Calibrations (versioned per robot, at most one active) and their validations.
//!
//! "At most one active per robot" is enforced by the database (a partial unique index
//! on `robot WHERE active = 1`), so no code path can break it; activation swaps the
//! flag inside one `BEGIN IMMEDIATE` transaction. Rollback goes to the newest version
//! older than the active one, so repeated rollbacks walk back through the versions.

use super::error::{StoreError, db};
use super::sessions::{parse_json, to_json};
use super::types::*;
use super::{Store, now_ms};
use crate::calib::{CALIBRATION_FORMAT, Calibration};
use sqlx::SqliteConnection;

/// `calibrations` as stored.
#[derive(sqlx::FromRow)]
struct CalibrationRow {
    id: i64,
    robot: String,
    version: i64,
    active: bool,
    session_id: Option<i64>,
    solve_id: Option<i64>,
    calibration_json: String,
    created_at_ms: i64,
    activated_at_ms: Option<i64>,
}

/// Column list of the row struct, in its order.
macro_rules! calibration_columns {
    () => {
        "id, robot, version, active, session_id, solve_id, calibration_json, created_at_ms, activated_at_ms"
    };
}

impl TryFrom<CalibrationRow> for CalibrationRecord {
    type Error = StoreError;
    fn try_from(r: CalibrationRow) -> Result<Self, StoreError> {
        let calibration: Calibration = parse_json(&r.calibration_json, "calibrations", r.id)?;
        Ok(CalibrationRecord {
            id: CalibrationId(r.id),
            robot: r.robot,
            version: r.version,
            active: r.active,
            session: r.session_id.map(SessionId),
            solve: r.solve_id.map(SolveId),
            calibration,
            created_at_ms: r.created_at_ms,
            activated_at_ms: r.activated_at_ms,
        })
    }
}

/// `validations` as stored.
#[derive(sqlx::FromRow)]
struct ValidationRow {
    id: i64,
    calibration_id: i64,
    session_id: Option<i64>,
    status: String,
    metrics_json: String,
    created_at_ms: i64,
}

impl TryFrom<ValidationRow> for Validation {
    type Error = StoreError;
    fn try_from(r: ValidationRow) -> Result<Self, StoreError> {
        Ok(Validation {
            id: ValidationId(r.id),
            calibration: CalibrationId(r.calibration_id),
            session: r.session_id.map(SessionId),
            status: ValidationStatus::parse(&r.status).ok_or_else(|| StoreError::Corrupt {
                table: "validations",
                id: r.id,
                reason: format!("unknown status '{}'", r.status),
            })?,
            metrics: parse_json(&r.metrics_json, "validations", r.id)?,
            created_at_ms: r.created_at_ms,
        })
    }
}

async fn fetch_calibration(
    conn: &mut SqliteConnection,
    id: CalibrationId,
) -> Result<CalibrationRecord, StoreError> {
    let sql = concat!(
        "SELECT ",
        calibration_columns!(),
        " FROM calibrations WHERE id = ?"
    );
    sqlx::query_as::<_, CalibrationRow>(sql)
        .bind(id.0)
        .fetch_optional(conn)
        .await
        .map_err(db("reading a calibration"))?
        .ok_or_else(|| StoreError::not_found("calibration", id))?
        .try_into()
}

/// Makes `id` the only active calibration of `robot` (inside the caller's transaction).
async fn swap_active(
    conn: &mut SqliteConnection,
    robot: &str,
    id: CalibrationId,
) -> Result<(), StoreError> {
    sqlx::query("UPDATE calibrations SET active = 0 WHERE robot = ? AND active = 1 AND id <> ?")
        .bind(robot)
        .bind(id.0)
        .execute(&mut *conn)
        .await
        .map_err(db("deactivating calibrations"))?;
    sqlx::query("UPDATE calibrations SET active = 1, activated_at_ms = ? WHERE id = ?")
        .bind(now_ms())
        .bind(id.0)
        .execute(&mut *conn)
        .await
        .map_err(db("activating a calibration"))?;
    Ok(())
}

impl Store {
    /// Stores a calibration as the next version for its robot, inactive. With a solve,
    /// the solve must be `done` and belong to the session (which defaults to the
    /// solve's).
    pub async fn add_calibration(&self, c: NewCalibration) -> Result<CalibrationId, StoreError> {
        let what = format!("storing a calibration for robot '{}'", c.robot);
        if c.robot.trim().is_empty() {
            return Err(StoreError::invalid(what, "robot must not be empty"));
        }
        if c.calibration.format != CALIBRATION_FORMAT {
            return Err(StoreError::invalid(
                what,
                format!(
                    "format is '{}', expected '{CALIBRATION_FORMAT}'",
                    c.calibration.format
                ),
            ));
        }
        let mut session = c.session;
        if let Some(solve_id) = c.solve {
            let solve = self.get_solve(solve_id).await?;
            if let Some(s) = session
                && s != solve.session
            {
                return Err(StoreError::invalid(
                    what,
                    format!(
                        "solve {solve_id} belongs to session {}, not session {s}",
                        solve.session
                    ),
                ));
            }
            if solve.status != SolveStatus::Done {
                return Err(StoreError::conflict(
                    what,
                    format!(
                        "solve {solve_id} is '{}'; only a done solve can provide a calibration",
                        solve.status
                    ),
                ));
            }
            session = Some(solve.session);
        }
        let json = to_json(&c.calibration)?;
        let mut tx = self
            .pool
            .begin_with("BEGIN IMMEDIATE")
            .await
            .map_err(db("starting a transaction"))?;
        let id = sqlx::query(
            "INSERT INTO calibrations (robot, version, active, session_id, solve_id, calibration_json, created_at_ms)
             VALUES (?1, (SELECT COALESCE(MAX(version), 0) + 1 FROM calibrations WHERE robot = ?1), 0, ?2, ?3, ?4, ?5)",
        )
        .bind(&c.robot)
        .bind(session.map(|s| s.0))
        .bind(c.solve.map(|s| s.0))
        .bind(json)
        .bind(now_ms())
        .execute(&mut *tx)
        .await
        .map_err(db("storing a calibration"))?
        .last_insert_rowid();
        tx.commit().await.map_err(db("committing a calibration"))?;
        Ok(CalibrationId(id))
    }

    /// Finishes a running solve as `done` with its result and stores its calibration,
    /// in one transaction: a crash leaves either a running solve and no calibration, or
    /// both; a solve cancelled meanwhile is refused ([`StoreError::InvalidTransition`])
    /// and nothing is stored.
    pub async fn complete_solve(
        &self,
        solve: SolveId,
        robot: &str,
        result: serde_json::Value,
        calibration: Calibration,
    ) -> Result<CalibrationId, StoreError> {
        let current = self.get_solve(solve).await?;
        let what = format!("storing the calibration of solve {solve}");
        if calibration.format != CALIBRATION_FORMAT {
            return Err(StoreError::invalid(
                what,
                format!(
                    "format is '{}', expected '{CALIBRATION_FORMAT}'",
                    calibration.format
                ),
            ));
        }
        if robot.trim().is_empty() {
            return Err(StoreError::invalid(what, "robot must not be empty"));
        }
        let json = to_json(&calibration)?;
        let result = to_json(&result)?;
        let mut tx = self
            .pool
            .begin_with("BEGIN IMMEDIATE")
            .await
            .map_err(db("starting a transaction"))?;
        let now = now_ms();
        let n = sqlx::query(
            "UPDATE solves SET status = 'done', result_json = ?, finished_at_ms = ?
             WHERE id = ? AND status = 'running'",
        )
        .bind(result)
        .bind(now)
        .bind(solve.0)
        .execute(&mut *tx)
        .await
        .map_err(db("finishing a solve"))?
        .rows_affected();
        if n == 0 {
            drop(tx);
            let from = self.get_solve(solve).await?.status;
            return Err(StoreError::InvalidTransition {
                what: "solve",
                id: solve.0,
                from: from.to_string(),
                to: SolveStatus::Done.to_string(),
                allowed: super::types::list_states(from.next()),
            });
        }
        let id = sqlx::query(
            "INSERT INTO calibrations (robot, version, active, session_id, solve_id, calibration_json, created_at_ms)
             VALUES (?1, (SELECT COALESCE(MAX(version), 0) + 1 FROM calibrations WHERE robot = ?1), 0, ?2, ?3, ?4, ?5)",
        )
        .bind(robot)
        .bind(current.session.0)
        .bind(solve.0)
        .bind(json)
        .bind(now)
        .execute(&mut *tx)
        .await
        .map_err(db("storing a calibration"))?
        .last_insert_rowid();
        tx.commit()
            .await
            .map_err(db("committing a solve and its calibration"))?;
        Ok(CalibrationId(id))
    }

    /// A calibration by id.
    pub async fn get_calibration(
        &self,
        id: CalibrationId,
    ) -> Result<CalibrationRecord, StoreError> {
        let mut conn = self
            .pool
            .acquire()
            .await
            .map_err(db("reading a calibration"))?;
        fetch_calibration(&mut conn, id).await
    }

    /// Calibrations of one robot (or of all robots), newest version first.
    pub async fn list_calibrations(
        &self,
        robot: Option<&str>,
    ) -> Result<Vec<CalibrationRecord>, StoreError> {
        let sql = concat!(
            "SELECT ",
            calibration_columns!(),
            " FROM calibrations
             WHERE ?1 IS NULL OR robot = ?1 ORDER BY robot, version DESC"
        );
        sqlx::query_as::<_, CalibrationRow>(sql)
            .bind(robot)
            .fetch_all(&self.pool)
            .await
            .map_err(db("listing calibrations"))?
            .into_iter()
            .map(CalibrationRecord::try_from)
            .collect()
    }

    /// The active calibration of a robot, if any.
    pub async fn active_calibration(
        &self,
        robot: &str,
    ) -> Result<Option<CalibrationRecord>, StoreError> {
        let sql = concat!(
            "SELECT ",
            calibration_columns!(),
            " FROM calibrations WHERE robot = ? AND active = 1"
        );
        sqlx::query_as::<_, CalibrationRow>(sql)
            .bind(robot)
            .fetch_optional(&self.pool)
            .await
            .map_err(db("reading the active calibration"))?
            .map(CalibrationRecord::try_from)
            .transpose()
    }

    /// Makes a calibration its robot's only active one; returns it.
    pub async fn activate_calibration(
        &self,
        id: CalibrationId,
    ) -> Result<CalibrationRecord, StoreError> {
        let mut tx = self
            .pool
            .begin_with("BEGIN IMMEDIATE")
            .await
            .map_err(db("starting a transaction"))?;
        let c = fetch_calibration(&mut tx, id).await?;
        swap_active(&mut tx, &c.robot, id).await?;
        let c = fetch_calibration(&mut tx, id).await?;
        tx.commit().await.map_err(db("committing an activation"))?;
        Ok(c)
    }

    /// Activates the newest version of `robot` older than the active one; returns it.
    pub async fn rollback_calibration(&self, robot: &str) -> Result<CalibrationRecord, StoreError> {
        let what = format!("rolling back the calibration of robot '{robot}'");
        let mut tx = self
            .pool
            .begin_with("BEGIN IMMEDIATE")
            .await
            .map_err(db("starting a transaction"))?;
        let active: Option<(i64, i64)> =
            sqlx::query_as("SELECT id, version FROM calibrations WHERE robot = ? AND active = 1")
                .bind(robot)
                .fetch_optional(&mut *tx)
                .await
                .map_err(db("reading the active calibration"))?;
        let Some((_, version)) = active else {
            return Err(StoreError::conflict(
                what,
                "the robot has no active calibration; activate one by id instead",
            ));
        };
        let previous: Option<i64> = sqlx::query_scalar(
            "SELECT id FROM calibrations WHERE robot = ? AND version < ? ORDER BY version DESC LIMIT 1",
        )
        .bind(robot)
        .bind(version)
        .fetch_optional(&mut *tx)
        .await
        .map_err(db("finding the previous calibration"))?;
        let Some(previous) = previous.map(CalibrationId) else {
            return Err(StoreError::conflict(
                what,
                format!("version {version} is the oldest; there is nothing to roll back to"),
            ));
        };
        swap_active(&mut tx, robot, previous).await?;
        let c = fetch_calibration(&mut tx, previous).await?;
        tx.commit().await.map_err(db("committing a rollback"))?;
        Ok(c)
    }

    /// Records a validation of a calibration.
    pub async fn add_validation(
        &self,
        calibration: CalibrationId,
        session: Option<SessionId>,
        status: ValidationStatus,
        metrics: serde_json::Value,
    ) -> Result<ValidationId, StoreError> {
        self.get_calibration(calibration).await?;
        if let Some(s) = session {
            self.get_session(s).await?;
        }
        let id = sqlx::query(
            "INSERT INTO validations (calibration_id, session_id, status, metrics_json, created_at_ms)
             VALUES (?, ?, ?, ?, ?)",
        )
        .bind(calibration.0)
        .bind(session.map(|s| s.0))
        .bind(status.as_str())
        .bind(to_json(&metrics)?)
        .bind(now_ms())
        .execute(&self.pool)
        .await
        .map_err(db("recording a validation"))?
        .last_insert_rowid();
        Ok(ValidationId(id))
    }

    /// One validation.
    pub async fn get_validation(&self, id: ValidationId) -> Result<Validation, StoreError> {
        sqlx::query_as::<_, ValidationRow>(
            "SELECT id, calibration_id, session_id, status, metrics_json, created_at_ms
             FROM validations WHERE id = ?",
        )
        .bind(id.0)
        .fetch_optional(&self.pool)
        .await
        .map_err(db("reading a validation"))?
        .ok_or_else(|| StoreError::not_found("validation", id.0))
        .and_then(Validation::try_from)
    }

    /// Validations of a calibration, oldest first.
    pub async fn list_validations(
        &self,
        calibration: CalibrationId,
    ) -> Result<Vec<Validation>, StoreError> {
        self.get_calibration(calibration).await?;
        sqlx::query_as::<_, ValidationRow>(
            "SELECT id, calibration_id, session_id, status, metrics_json, created_at_ms
             FROM validations WHERE calibration_id = ? ORDER BY id",
        )
        .bind(calibration.0)
        .fetch_all(&self.pool)
        .await
        .map_err(db("listing validations"))?
        .into_iter()
        .map(Validation::try_from)
        .collect()
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::super::test_util::*;
    use super::*;
    use crate::calib::ResidualSummary;
    use crate::camera_model::Intrinsics;
    use crate::kinematics::MdhRow;

    /// A small valid calibration.json.
    pub fn calibration(rms: f64) -> Calibration {
        Calibration {
            format: CALIBRATION_FORMAT.into(),
            robot: "panda".into(),
            method: "ba".into(),
            mdh: vec![
                MdhRow {
                    a: 0.0,
                    alpha: 0.0,
                    d: 0.333,
                    theta: 0.0,
                    beta: 0.0,
                };
                8
            ],
            nominal: None,
            hand_eye: [
                [1.0, 0.0, 0.0, 0.0],
                [0.0, 1.0, 0.0, 0.0],
                [0.0, 0.0, 1.0, 0.05],
                [0.0, 0.0, 0.0, 1.0],
            ],
            intrinsics: Intrinsics {
                fx: 1385.0,
                fy: 1383.0,
                cx: 962.5,
                cy: 541.0,
                k1: 0.1,
                k2: -0.2,
                p1: 0.001,
                p2: -0.0007,
                k3: 0.05,
            },
            boards: vec![],
            fixed: vec![],
            std: Default::default(),
            residuals: ResidualSummary {
                rms_px: rms,
                outliers: 0,
            },
            noise: None,
            model_check: None,
            compliance: Vec::new(),
            payload: None,
            armcal_version: "0.1.0".into(),
            report: serde_json::json!({}),
        }
    }

    fn new_cal(robot: &str, rms: f64) -> NewCalibration {
        NewCalibration {
            robot: robot.into(),
            session: None,
            solve: None,
            calibration: calibration(rms),
        }
    }

    async fn actives(store: &Store, robot: &str) -> Vec<i64> {
        store
            .list_calibrations(Some(robot))
            .await
            .unwrap()
            .iter()
            .filter(|c| c.active)
            .map(|c| c.version)
            .collect()
    }

    #[tokio::test]
    async fn at_most_one_active_calibration_per_robot() {
        let (_dir, store) = store().await;
        let a1 = store.add_calibration(new_cal("cell-a", 0.3)).await.unwrap();
        let a2 = store.add_calibration(new_cal("cell-a", 0.2)).await.unwrap();
        let a3 = store.add_calibration(new_cal("cell-a", 0.1)).await.unwrap();
        let b1 = store.add_calibration(new_cal("cell-b", 0.4)).await.unwrap();
        let versions: Vec<i64> = store
            .list_calibrations(Some("cell-a"))
            .await
            .unwrap()
            .iter()
            .map(|c| c.version)
            .collect();
        assert_eq!(versions, vec![3, 2, 1]);
        assert_eq!(store.get_calibration(b1).await.unwrap().version, 1);
        assert!(store.active_calibration("cell-a").await.unwrap().is_none());

        store.activate_calibration(a1).await.unwrap();
        store.activate_calibration(b1).await.unwrap();
        store.activate_calibration(a3).await.unwrap();
        assert_eq!(actives(&store, "cell-a").await, vec![3]);
        assert_eq!(actives(&store, "cell-b").await, vec![1]);
        let act = store.active_calibration("cell-a").await.unwrap().unwrap();
        assert_eq!(act.id, a3);
        assert_eq!(act.calibration.residuals.rms_px, 0.1);
        // Activating again is harmless.
        store.activate_calibration(a3).await.unwrap();
        assert_eq!(actives(&store, "cell-a").await, vec![3]);

        // The database itself refuses a second active row.
        let err = sqlx::query("UPDATE calibrations SET active = 1 WHERE id = ?")
            .bind(a2.0)
            .execute(store.pool())
            .await
            .map_err(crate::store::error::db("test"))
            .unwrap_err();
        assert!(matches!(err, StoreError::Conflict { .. }), "{err}");

        // Rollback walks back through versions, then says there is nothing older.
        assert_eq!(store.rollback_calibration("cell-a").await.unwrap().id, a2);
        assert_eq!(actives(&store, "cell-a").await, vec![2]);
        assert_eq!(store.rollback_calibration("cell-a").await.unwrap().id, a1);
        let err = store.rollback_calibration("cell-a").await.unwrap_err();
        assert!(err.to_string().contains("nothing to roll back to"), "{err}");
        assert_eq!(actives(&store, "cell-a").await, vec![1]);
        let err = store.rollback_calibration("cell-c").await.unwrap_err();
        assert!(err.to_string().contains("no active calibration"), "{err}");
        assert!(matches!(
            store.activate_calibration(CalibrationId(99)).await,
            Err(StoreError::NotFound { .. })
        ));
        assert_eq!(store.list_calibrations(None).await.unwrap().len(), 4);
    }

    #[tokio::test]
    async fn calibration_provenance_is_checked() {
        let (_dir, store) = store().await;
        let s1 = store.create_session(new_session()).await.unwrap();
        let s2 = store.create_session(new_session()).await.unwrap();
        let solve = store
            .add_solve(NewSolve {
                session: s1,
                method: "ba".into(),
                options: serde_json::json!({}),
            })
            .await
            .unwrap();
        let mut c = new_cal("cell-a", 0.1);
        c.solve = Some(solve);
        let err = store.add_calibration(c.clone()).await.unwrap_err();
        assert!(err.to_string().contains("only a done solve"), "{err}");
        store.start_solve(solve).await.unwrap();
        store
            .finish_solve(solve, SolveOutcome::Done(serde_json::json!({})))
            .await
            .unwrap();
        c.session = Some(s2);
        let err = store.add_calibration(c.clone()).await.unwrap_err();
        assert!(err.to_string().contains("belongs to session"), "{err}");
        c.session = None;
        let id = store.add_calibration(c).await.unwrap();
        let rec = store.get_calibration(id).await.unwrap();
        assert_eq!((rec.session, rec.solve), (Some(s1), Some(solve)));

        // The composite foreign key refuses a mismatched pair written directly.
        let err = sqlx::query("UPDATE calibrations SET session_id = ? WHERE id = ?")
            .bind(s2.0)
            .bind(id.0)
            .execute(store.pool())
            .await;
        assert!(err.is_err());

        let mut bad = new_cal("cell-a", 0.1);
        bad.calibration.format = "other/1".into();
        assert!(matches!(
            store.add_calibration(bad).await,
            Err(StoreError::Invalid { .. })
        ));

        let v = store
            .add_validation(
                id,
                Some(s2),
                ValidationStatus::Passed,
                serde_json::json!({"mean_3d_mm": 0.6}),
            )
            .await
            .unwrap();
        let vs = store.list_validations(id).await.unwrap();
        assert_eq!(vs.len(), 1);
        assert_eq!(vs[0].id, v);
        assert_eq!(vs[0].metrics["mean_3d_mm"], 0.6);
    }
}
