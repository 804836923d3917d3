//! Sessions, placements and captures.
//!
//! About 700 lines of code; the rest of the file is its unit tests.

use super::error::{StoreError, db};
use super::images::{self, Checked, Kind};
use super::types::*;
use super::{Store, blocking, now_ms};
use crate::dataset::Split;
use crate::target::{BoardSpec, ImageSize};
use sqlx::SqliteConnection;

/// `sessions` as stored.
#[derive(sqlx::FromRow)]
struct SessionRow {
    id: i64,
    name: String,
    robot: String,
    board_json: String,
    image_width: i64,
    image_height: i64,
    state: String,
    parameters_json: String,
    created_at_ms: i64,
    updated_at_ms: i64,
    nominal_json: Option<String>,
    state_message: Option<String>,
}

/// Column list of the row struct, in its order.
macro_rules! session_columns {
    () => {
        "id, name, robot, board_json, image_width, image_height, state, parameters_json, created_at_ms, updated_at_ms, nominal_json, state_message"
    };
}

fn corrupt(table: &'static str, id: i64) -> impl Fn(String) -> StoreError {
    move |reason| StoreError::Corrupt { table, id, reason }
}

pub(crate) fn parse_json<T: serde::de::DeserializeOwned>(
    text: &str,
    table: &'static str,
    id: i64,
) -> Result<T, StoreError> {
    serde_json::from_str(text).map_err(|source| StoreError::CorruptJson { table, id, source })
}

pub(crate) fn to_json<T: serde::Serialize>(value: &T) -> Result<String, StoreError> {
    serde_json::to_string(value)
        .map_err(|e| StoreError::invalid("serialising a value to JSON", e.to_string()))
}

impl TryFrom<SessionRow> for Session {
    type Error = StoreError;
    fn try_from(r: SessionRow) -> Result<Self, StoreError> {
        let bad = corrupt("sessions", r.id);
        let board: BoardSpec = parse_json(&r.board_json, "sessions", r.id)?;
        let state = SessionState::parse(&r.state)
            .ok_or_else(|| bad(format!("unknown state '{}'", r.state)))?;
        let dim = |v: i64| u32::try_from(v).map_err(|_| bad(format!("image size {v}")));
        Ok(Session {
            id: SessionId(r.id),
            name: r.name,
            robot: r.robot,
            board,
            camera: ImageSize {
                width: dim(r.image_width)?,
                height: dim(r.image_height)?,
            },
            state,
            state_message: r.state_message,
            parameters: parse_json(&r.parameters_json, "sessions", r.id)?,
            nominal: r
                .nominal_json
                .as_deref()
                .map(|t| parse_json(t, "sessions", r.id))
                .transpose()?,
            created_at_ms: r.created_at_ms,
            updated_at_ms: r.updated_at_ms,
        })
    }
}

/// `captures` as stored.
#[derive(sqlx::FromRow)]
struct CaptureRow {
    id: i64,
    session_id: i64,
    capture_key: String,
    seq: i64,
    placement_idx: i64,
    split: String,
    joints_json: Option<String>,
    flange_pose_json: Option<String>,
    image_path: String,
    image_sha256: String,
    depth_path: Option<String>,
    depth_sha256: Option<String>,
    captured_at_ms: i64,
    detection_json: Option<String>,
}

/// Column list of the row struct, in its order.
macro_rules! capture_columns {
    () => {
        "id, session_id, capture_key, seq, placement_idx, split, joints_json, flange_pose_json, image_path, image_sha256, depth_path, depth_sha256, captured_at_ms, detection_json"
    };
}

impl TryFrom<CaptureRow> for CaptureRecord {
    type Error = StoreError;
    fn try_from(r: CaptureRow) -> Result<Self, StoreError> {
        let bad = corrupt("captures", r.id);
        let split = match r.split.as_str() {
            "train" => Split::Train,
            "test" => Split::Test,
            other => return Err(bad(format!("unknown split '{other}'"))),
        };
        let joints = r
            .joints_json
            .as_deref()
            .map(|t| parse_json(t, "captures", r.id))
            .transpose()?;
        let flange_pose = r
            .flange_pose_json
            .as_deref()
            .map(|t| parse_json(t, "captures", r.id))
            .transpose()?;
        let detection = r
            .detection_json
            .as_deref()
            .map(|t| parse_json(t, "captures", r.id))
            .transpose()?;
        let index = |v: i64| usize::try_from(v).map_err(|_| bad(format!("negative index {v}")));
        Ok(CaptureRecord {
            id: CaptureId(r.id),
            session: SessionId(r.session_id),
            key: r.capture_key,
            seq: index(r.seq)?,
            placement: index(r.placement_idx)?,
            split,
            joints,
            flange_pose,
            image_path: r.image_path,
            image_sha256: r.image_sha256,
            depth_path: r.depth_path,
            depth_sha256: r.depth_sha256,
            captured_at_ms: r.captured_at_ms,
            detection,
        })
    }
}

fn split_str(s: Split) -> &'static str {
    match s {
        Split::Train => "train",
        Split::Test => "test",
    }
}

/// Checks a new session's fields.
fn validate_session(s: &NewSession) -> Result<(), StoreError> {
    let what = "new session";
    if s.robot.trim().is_empty() {
        return Err(StoreError::invalid(what, "robot must not be empty"));
    }
    if s.board.cols < 2
        || s.board.rows < 2
        || !s.board.square_mm.is_finite()
        || s.board.square_mm <= 0.0
    {
        return Err(StoreError::invalid(
            what,
            format!(
                "board must have at least 2x2 inner corners and a positive square size, got {}x{} with {} mm",
                s.board.cols, s.board.rows, s.board.square_mm
            ),
        ));
    }
    if s.camera.width == 0 || s.camera.height == 0 {
        return Err(StoreError::invalid(
            what,
            "camera width and height must be positive",
        ));
    }
    if !s.parameters.is_object() {
        return Err(StoreError::invalid(
            what,
            "parameters must be a JSON object",
        ));
    }
    // A nominal table must fit its model; a model that cannot be loaded here (a file
    // of another machine) is reported when the session is solved.
    if let (Some(table), Ok(model)) = (&s.nominal, crate::kinematics::RobotModel::load(&s.robot)) {
        model
            .with_nominal(table)
            .map_err(|e| StoreError::invalid(what, format!("nominal kinematics: {e}")))?;
    }
    Ok(())
}

/// Checks a new capture's pose data (not its images).
fn validate_capture(c: &NewCapture) -> Result<(), StoreError> {
    let what = format!("capture '{}'", c.key);
    if c.key.is_empty() || c.key.len() > 200 {
        return Err(StoreError::invalid(
            what,
            "the capture key must be 1 to 200 bytes long",
        ));
    }
    match (&c.joints, &c.flange_pose) {
        (None, None) => {
            return Err(StoreError::invalid(
                what,
                "give joints or flange_pose (or both)",
            ));
        }
        (Some(q), _) if q.is_empty() || q.iter().any(|v| !v.is_finite()) => {
            return Err(StoreError::invalid(
                what,
                "joints must be a non-empty list of finite numbers",
            ));
        }
        (_, Some(m)) if m.iter().flatten().any(|v| !v.is_finite()) => {
            return Err(StoreError::invalid(
                what,
                "flange_pose has a non-finite value",
            ));
        }
        _ => {}
    }
    if let Some(d) = &c.detection
        && let Some(corners) = &d.corners
        && corners.iter().flatten().any(|v| !v.is_finite())
    {
        return Err(StoreError::invalid(
            what,
            "detection has a non-finite corner",
        ));
    }
    Ok(())
}

/// A capture whose images are checked and durable, ready for its row.
pub(crate) struct PreparedCapture {
    pub capture: NewCapture,
    pub image: Checked,
    pub depth: Option<Checked>,
    /// Size of the image file, bytes.
    pub image_size: i64,
}

/// Checks and hashes a capture's images (blocking).
pub(crate) fn check_images(
    c: &NewCapture,
    camera: ImageSize,
    what: &str,
) -> Result<(Checked, Option<Checked>), StoreError> {
    let image = images::check(&c.image_bytes, Kind::Colour, camera, what)?;
    let depth = c
        .depth_bytes
        .as_deref()
        .map(|d| images::check(d, Kind::Depth, camera, &format!("{what} (depth)")))
        .transpose()?;
    Ok((image, depth))
}

/// Inserts a session row.
pub(crate) async fn insert_session(
    conn: &mut SqliteConnection,
    s: &NewSession,
    state: SessionState,
) -> Result<SessionId, StoreError> {
    validate_session(s)?;
    let now = now_ms();
    let id = sqlx::query(
        "INSERT INTO sessions (name, robot, board_json, image_width, image_height, state, parameters_json, created_at_ms, updated_at_ms, nominal_json)
         VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?)",
    )
    .bind(&s.name)
    .bind(&s.robot)
    .bind(to_json(&s.board)?)
    .bind(i64::from(s.camera.width))
    .bind(i64::from(s.camera.height))
    .bind(state.as_str())
    .bind(to_json(&s.parameters)?)
    .bind(now)
    .bind(now)
    .bind(s.nominal.as_ref().map(to_json).transpose()?)
    .execute(conn)
    .await
    .map_err(db("creating a session"))?
    .last_insert_rowid();
    Ok(SessionId(id))
}

/// Inserts a capture row (and its placement if new). The session must exist; its
/// state is not checked here.
pub(crate) async fn insert_capture(
    conn: &mut SqliteConnection,
    session: SessionId,
    p: &PreparedCapture,
) -> Result<CaptureId, StoreError> {
    let c = &p.capture;
    let now = now_ms();
    let placement = i64::try_from(c.placement)
        .map_err(|_| StoreError::invalid(format!("capture '{}'", c.key), "placement too large"))?;
    sqlx::query(
        "INSERT OR IGNORE INTO placements (session_id, idx, created_at_ms, updated_at_ms) VALUES (?, ?, ?, ?)",
    )
    .bind(session.0)
    .bind(placement)
    .bind(now)
    .bind(now)
    .execute(&mut *conn)
    .await
    .map_err(db("adding a placement"))?;
    let id = sqlx::query(
        "INSERT INTO captures (session_id, placement_idx, capture_key, seq, split, joints_json, flange_pose_json,
                               image_path, image_sha256, image_size, depth_path, depth_sha256, captured_at_ms,
                               detection_json, created_at_ms)
         VALUES (?1, ?2, ?3, (SELECT COALESCE(MAX(seq) + 1, 0) FROM captures WHERE session_id = ?1), ?4, ?5, ?6,
                 ?7, ?8, ?9, ?10, ?11, ?12, ?13, ?14)",
    )
    .bind(session.0)
    .bind(placement)
    .bind(&c.key)
    .bind(split_str(c.split))
    .bind(c.joints.as_ref().map(to_json).transpose()?)
    .bind(c.flange_pose.as_ref().map(to_json).transpose()?)
    .bind(&p.image.rel_path)
    .bind(&p.image.sha256)
    .bind(p.image_size)
    .bind(p.depth.as_ref().map(|d| d.rel_path.clone()))
    .bind(p.depth.as_ref().map(|d| d.sha256.clone()))
    .bind(c.captured_at_ms.unwrap_or(now))
    .bind(c.detection.as_ref().map(to_json).transpose()?)
    .bind(now)
    .execute(&mut *conn)
    .await
    .map_err(db("adding a capture"))?
    .last_insert_rowid();
    Ok(CaptureId(id))
}

/// Deletes files created for captures whose rows were not committed, unless some row
/// refers to them (content addressing may share a file). Caller holds the files lock.
pub(crate) async fn remove_unreferenced(store: &Store, created: Vec<String>) {
    let mut orphans = Vec::new();
    for rel in created {
        let used: Result<i64, _> = sqlx::query_scalar(
            "SELECT COUNT(*) FROM captures WHERE image_path = ?1 OR depth_path = ?1",
        )
        .bind(&rel)
        .fetch_one(&store.pool)
        .await;
        // On a database error keep the file: recover() decides at the next start.
        if matches!(used, Ok(0)) {
            orphans.push(rel);
        }
    }
    let dir = store.data_dir.clone();
    let _ = blocking(move || {
        for rel in orphans {
            images::remove(&dir, &rel)?;
        }
        Ok(())
    })
    .await;
}

impl Store {
    /// Creates a session in state `created`.
    pub async fn create_session(&self, s: NewSession) -> Result<SessionId, StoreError> {
        let mut conn = self
            .pool
            .acquire()
            .await
            .map_err(db("creating a session"))?;
        insert_session(&mut conn, &s, SessionState::Created).await
    }

    /// A session by id.
    pub async fn get_session(&self, id: SessionId) -> Result<Session, StoreError> {
        let sql = concat!("SELECT ", session_columns!(), " FROM sessions WHERE id = ?");
        sqlx::query_as::<_, SessionRow>(sql)
            .bind(id.0)
            .fetch_optional(&self.pool)
            .await
            .map_err(db("reading a session"))?
            .ok_or_else(|| StoreError::not_found("session", id))?
            .try_into()
    }

    /// All sessions, newest first.
    pub async fn list_sessions(&self) -> Result<Vec<Session>, StoreError> {
        let sql = concat!(
            "SELECT ",
            session_columns!(),
            " FROM sessions ORDER BY id DESC"
        );
        sqlx::query_as::<_, SessionRow>(sql)
            .fetch_all(&self.pool)
            .await
            .map_err(db("listing sessions"))?
            .into_iter()
            .map(Session::try_from)
            .collect()
    }

    /// Moves a session to `to` if the state machine allows it from its current state
    /// ([`SessionState::next`]); returns the updated session. Clears the state's
    /// message ([`Session::state_message`]).
    pub async fn set_session_state(
        &self,
        id: SessionId,
        to: SessionState,
    ) -> Result<Session, StoreError> {
        self.change_session_state(id, to, None).await
    }

    /// [`Store::set_session_state`] that records why, and what to do, in the same
    /// write as the state (a pause for a robot fault, a failure), so no reader sees
    /// the new state without it.
    pub async fn set_session_state_with_message(
        &self,
        id: SessionId,
        to: SessionState,
        message: &str,
    ) -> Result<Session, StoreError> {
        self.change_session_state(id, to, Some(message)).await
    }

    async fn change_session_state(
        &self,
        id: SessionId,
        to: SessionState,
        message: Option<&str>,
    ) -> Result<Session, StoreError> {
        let current = self.get_session(id).await?;
        if !current.state.next().contains(&to) {
            return Err(StoreError::InvalidTransition {
                what: "session",
                id: id.0,
                from: current.state.to_string(),
                to: to.to_string(),
                allowed: list_states(current.state.next()),
            });
        }
        let changed = sqlx::query(
            "UPDATE sessions SET state = ?, state_message = ?, updated_at_ms = ? WHERE id = ? AND state = ?",
        )
        .bind(to.as_str())
        .bind(message)
        .bind(now_ms())
        .bind(id.0)
        .bind(current.state.as_str())
        .execute(&self.pool)
        .await
        .map_err(db("changing a session's state"))?
        .rows_affected();
        if changed == 0 {
            // Someone else changed it between the read and the update.
            let now = self.get_session(id).await?;
            return Err(StoreError::InvalidTransition {
                what: "session",
                id: id.0,
                from: now.state.to_string(),
                to: to.to_string(),
                allowed: list_states(now.state.next()),
            });
        }
        self.get_session(id).await
    }

    /// Placements of a session, by index.
    pub async fn list_placements(&self, session: SessionId) -> Result<Vec<Placement>, StoreError> {
        self.get_session(session).await?;
        let rows: Vec<(i64, Option<String>)> = sqlx::query_as(
            "SELECT idx, board_pose_json FROM placements WHERE session_id = ? ORDER BY idx",
        )
        .bind(session.0)
        .fetch_all(&self.pool)
        .await
        .map_err(db("listing placements"))?;
        rows.into_iter()
            .map(|(idx, pose)| {
                Ok(Placement {
                    session,
                    index: usize::try_from(idx).map_err(|_| StoreError::Corrupt {
                        table: "placements",
                        id: idx,
                        reason: "negative index".into(),
                    })?,
                    board_pose: pose
                        .as_deref()
                        .map(|t| parse_json(t, "placements", idx))
                        .transpose()?,
                })
            })
            .collect()
    }

    /// Records the estimated `t_base_board` of a placement (creating the placement).
    pub async fn set_placement_pose(
        &self,
        session: SessionId,
        index: usize,
        pose: [[f64; 4]; 4],
    ) -> Result<(), StoreError> {
        if pose.iter().flatten().any(|v| !v.is_finite()) {
            return Err(StoreError::invalid(
                format!("placement {index} of session {session}"),
                "board pose has a non-finite value",
            ));
        }
        let idx = i64::try_from(index).map_err(|_| {
            StoreError::invalid(
                format!("placement {index} of session {session}"),
                "index too large",
            )
        })?;
        self.get_session(session).await?;
        let now = now_ms();
        sqlx::query(
            "INSERT INTO placements (session_id, idx, board_pose_json, created_at_ms, updated_at_ms)
             VALUES (?1, ?2, ?3, ?4, ?4)
             ON CONFLICT (session_id, idx) DO UPDATE SET board_pose_json = ?3, updated_at_ms = ?4",
        )
        .bind(session.0)
        .bind(idx)
        .bind(to_json(&pose)?)
        .bind(now)
        .execute(&self.pool)
        .await
        .map_err(db("setting a placement's board pose"))?;
        Ok(())
    }

    /// Adds a capture to a session in state `created` or `running`.
    ///
    /// The image (and depth) must decode and have the session's camera size. They are
    /// made durable first and the row is inserted after (see the module doc of
    /// [`super`]). Idempotent on `c.key`: a retry with the same key and the same image,
    /// placement and split returns the existing id; the same key with other content is
    /// a [`StoreError::Conflict`].
    pub async fn add_capture(
        &self,
        session: SessionId,
        c: NewCapture,
    ) -> Result<CaptureId, StoreError> {
        validate_capture(&c)?;
        let s = self.get_session(session).await?;
        let _files = self.files_lock.lock().await;
        if let Some(existing) = self.find_capture(session, &c.key).await? {
            let same = existing.image_sha256 == images::sha256_hex(&c.image_bytes)
                && existing.placement == c.placement
                && existing.split == c.split;
            return if same {
                Ok(existing.id)
            } else {
                Err(StoreError::conflict(
                    format!("adding capture '{}' to session {session}", c.key),
                    format!(
                        "the key is already used by capture {} with a different image, placement or split; use a new key for a new capture",
                        existing.id
                    ),
                ))
            };
        }
        if !s.state.accepts_captures() {
            return Err(StoreError::NotAcceptingCaptures {
                session: session.0,
                key: c.key.clone(),
                state: s.state.to_string(),
            });
        }
        let dir = self.data_dir.clone();
        let camera = s.camera;
        let (prepared, created) = blocking(move || {
            let what = format!("capture '{}'", c.key);
            let (image, depth) = check_images(&c, camera, &what)?;
            let mut created = Vec::new();
            if images::write_durable(&dir, &image, &c.image_bytes)? {
                created.push(image.rel_path.clone());
            }
            if let (Some(d), Some(bytes)) = (&depth, &c.depth_bytes) {
                match images::write_durable(&dir, d, bytes) {
                    Ok(true) => created.push(d.rel_path.clone()),
                    Ok(false) => {}
                    Err(e) => {
                        for rel in &created {
                            let _ = images::remove(&dir, rel);
                        }
                        return Err(e);
                    }
                }
            }
            let image_size = c.image_bytes.len() as i64;
            Ok((
                PreparedCapture {
                    capture: c,
                    image,
                    depth,
                    image_size,
                },
                created,
            ))
        })
        .await?;
        #[cfg(test)]
        if self
            .failpoints
            .crash_after_image_write
            .load(std::sync::atomic::Ordering::SeqCst)
        {
            return Err(StoreError::Io {
                path: prepared.image.rel_path.clone(),
                source: std::io::Error::other("simulated crash after the image write"),
            });
        }
        let result = self.insert_capture_tx(session, &prepared).await;
        if result.is_err() {
            remove_unreferenced(self, created).await;
        }
        result
    }

    async fn insert_capture_tx(
        &self,
        session: SessionId,
        p: &PreparedCapture,
    ) -> Result<CaptureId, StoreError> {
        let mut tx = self
            .pool
            .begin_with("BEGIN IMMEDIATE")
            .await
            .map_err(db("starting a transaction"))?;
        // Re-check the state inside the transaction: it may have changed meanwhile.
        let state: Option<String> = sqlx::query_scalar("SELECT state FROM sessions WHERE id = ?")
            .bind(session.0)
            .fetch_optional(&mut *tx)
            .await
            .map_err(db("reading a session"))?;
        match state.as_deref().and_then(SessionState::parse) {
            None => return Err(StoreError::not_found("session", session)),
            Some(st) if !st.accepts_captures() => {
                return Err(StoreError::NotAcceptingCaptures {
                    session: session.0,
                    key: p.capture.key.clone(),
                    state: st.to_string(),
                });
            }
            Some(_) => {}
        }
        let id = insert_capture(&mut tx, session, p).await?;
        tx.commit().await.map_err(db("committing a capture"))?;
        Ok(id)
    }

    async fn find_capture(
        &self,
        session: SessionId,
        key: &str,
    ) -> Result<Option<CaptureRecord>, StoreError> {
        let sql = concat!(
            "SELECT ",
            capture_columns!(),
            " FROM captures WHERE session_id = ? AND capture_key = ?"
        );
        sqlx::query_as::<_, CaptureRow>(sql)
            .bind(session.0)
            .bind(key)
            .fetch_optional(&self.pool)
            .await
            .map_err(db("reading a capture"))?
            .map(CaptureRecord::try_from)
            .transpose()
    }

    /// A capture by id.
    pub async fn get_capture(&self, id: CaptureId) -> Result<CaptureRecord, StoreError> {
        let sql = concat!("SELECT ", capture_columns!(), " FROM captures WHERE id = ?");
        sqlx::query_as::<_, CaptureRow>(sql)
            .bind(id.0)
            .fetch_optional(&self.pool)
            .await
            .map_err(db("reading a capture"))?
            .ok_or_else(|| StoreError::not_found("capture", id))?
            .try_into()
    }

    /// Captures of a session in capture order.
    pub async fn list_captures(
        &self,
        session: SessionId,
    ) -> Result<Vec<CaptureRecord>, StoreError> {
        self.get_session(session).await?;
        let sql = concat!(
            "SELECT ",
            capture_columns!(),
            " FROM captures WHERE session_id = ? ORDER BY seq"
        );
        sqlx::query_as::<_, CaptureRow>(sql)
            .bind(session.0)
            .fetch_all(&self.pool)
            .await
            .map_err(db("listing captures"))?
            .into_iter()
            .map(CaptureRecord::try_from)
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::super::test_util::*;
    use super::*;

    #[tokio::test]
    async fn session_transitions_follow_the_state_machine() {
        let (_dir, store) = store().await;
        let id = store.create_session(new_session()).await.unwrap();
        assert_eq!(
            store.get_session(id).await.unwrap().state,
            SessionState::Created
        );
        for to in [
            SessionState::Running,
            SessionState::Paused,
            SessionState::Running,
            SessionState::Done,
        ] {
            assert_eq!(store.set_session_state(id, to).await.unwrap().state, to);
        }
        let err = store
            .set_session_state(id, SessionState::Running)
            .await
            .unwrap_err();
        match &err {
            StoreError::InvalidTransition {
                from, to, allowed, ..
            } => {
                assert_eq!((from.as_str(), to.as_str()), ("done", "running"));
                assert!(allowed.contains("final"));
            }
            e => panic!("unexpected {e}"),
        }
        assert!(
            err.to_string()
                .contains("cannot go from 'done' to 'running'")
        );

        // Every pair: allowed exactly when listed in next().
        for &from in SessionState::ALL {
            for &to in SessionState::ALL {
                let s = store.create_session(new_session()).await.unwrap();
                // Drive to `from` along allowed edges.
                let path: &[SessionState] = match from {
                    SessionState::Created => &[],
                    SessionState::Running => &[SessionState::Running],
                    SessionState::Paused => &[SessionState::Running, SessionState::Paused],
                    SessionState::Done => &[SessionState::Running, SessionState::Done],
                    SessionState::Aborted => &[SessionState::Aborted],
                    SessionState::Failed => &[SessionState::Running, SessionState::Failed],
                };
                for &step in path {
                    store.set_session_state(s, step).await.unwrap();
                }
                let ok = store.set_session_state(s, to).await.is_ok();
                assert_eq!(ok, from.next().contains(&to), "{from} -> {to}");
            }
        }
        assert!(matches!(
            store
                .set_session_state(SessionId(9999), SessionState::Running)
                .await,
            Err(StoreError::NotFound {
                what: "session",
                ..
            })
        ));
    }

    #[tokio::test]
    async fn a_state_change_records_its_message_and_the_next_clears_it() {
        let (_dir, store) = store().await;
        let id = store.create_session(new_session()).await.unwrap();
        // Rows written without one (by insert, or before schema version 4) have none.
        assert_eq!(store.get_session(id).await.unwrap().state_message, None);
        store
            .set_session_state(id, SessionState::Running)
            .await
            .unwrap();
        let why = "robot fault: protective stop; resume the session";
        let s = store
            .set_session_state_with_message(id, SessionState::Paused, why)
            .await
            .unwrap();
        assert_eq!(
            (s.state, s.state_message.as_deref()),
            (SessionState::Paused, Some(why))
        );
        let listed = store.list_sessions().await.unwrap();
        assert_eq!(listed[0].state_message.as_deref(), Some(why));
        let s = store
            .set_session_state(id, SessionState::Running)
            .await
            .unwrap();
        assert_eq!(s.state_message, None);
        // A refused change writes nothing, message included.
        assert!(
            store
                .set_session_state_with_message(id, SessionState::Created, "no")
                .await
                .is_err()
        );
        assert_eq!(store.get_session(id).await.unwrap().state_message, None);
    }

    #[tokio::test]
    async fn sessions_round_trip_and_list() {
        let (_dir, store) = store().await;
        let a = store.create_session(new_session()).await.unwrap();
        let b = store.create_session(new_session()).await.unwrap();
        let s = store.get_session(a).await.unwrap();
        assert_eq!(s.camera, CAMERA);
        assert_eq!(s.board.cols, 7);
        assert_eq!(s.parameters["placements"], 2);
        let ids: Vec<_> = store
            .list_sessions()
            .await
            .unwrap()
            .iter()
            .map(|s| s.id)
            .collect();
        assert_eq!(ids, vec![b, a]);
        let mut bad = new_session();
        bad.parameters = serde_json::json!([1]);
        assert!(matches!(
            store.create_session(bad).await,
            Err(StoreError::Invalid { .. })
        ));
    }

    /// A paused session refuses captures with its own variant, which the runner treats
    /// as "take it again after the resume" (not a failure), and stores nothing.
    #[tokio::test]
    async fn paused_session_refuses_captures_by_variant() {
        let (_dir, store) = store().await;
        let s = store.create_session(new_session()).await.unwrap();
        store
            .set_session_state(s, SessionState::Running)
            .await
            .unwrap();
        store
            .set_session_state(s, SessionState::Paused)
            .await
            .unwrap();
        let err = store
            .add_capture(s, new_capture("k1", 1))
            .await
            .unwrap_err();
        assert!(
            matches!(&err, StoreError::NotAcceptingCaptures { state, .. } if state == "paused"),
            "{err}"
        );
        assert!(err.to_string().contains("resume a paused session first"));
        assert!(store.list_captures(s).await.unwrap().is_empty());
        assert!(images::list_images(store.data_dir()).unwrap().is_empty());
    }

    #[tokio::test]
    async fn add_capture_is_idempotent_on_its_key() {
        let (_dir, store) = store().await;
        let s = store.create_session(new_session()).await.unwrap();
        let first = store.add_capture(s, new_capture("k1", 1)).await.unwrap();
        let again = store.add_capture(s, new_capture("k1", 1)).await.unwrap();
        assert_eq!(first, again);
        assert_eq!(store.list_captures(s).await.unwrap().len(), 1);
        assert_eq!(images::list_images(store.data_dir()).unwrap().len(), 1);

        // Same key, other image: a conflict that says what to do.
        let err = store
            .add_capture(s, new_capture("k1", 2))
            .await
            .unwrap_err();
        assert!(matches!(err, StoreError::Conflict { .. }), "{err}");
        assert!(err.to_string().contains("use a new key"));
        // Nothing was written for the refused request.
        assert_eq!(images::list_images(store.data_dir()).unwrap().len(), 1);

        // Same image under another key is stored once on disk (content addressing).
        let other = store.add_capture(s, new_capture("k2", 1)).await.unwrap();
        let caps = store.list_captures(s).await.unwrap();
        assert_eq!(caps.len(), 2);
        assert_eq!(caps[0].image_path, caps[1].image_path);
        assert_eq!((caps[0].seq, caps[1].seq), (0, 1));
        assert_eq!(caps[1].id, other);
        assert_eq!(images::list_images(store.data_dir()).unwrap().len(), 1);
        let c = store.get_capture(first).await.unwrap();
        assert_eq!(c.joints.as_ref().unwrap().len(), 7);
        assert_eq!(
            std::fs::read(store.file_path(&c.image_path)).unwrap(),
            png(1)
        );
        assert_eq!(c.image_sha256, images::sha256_hex(&png(1)));
        assert!(
            c.image_path
                .starts_with(&format!("images/{}/", &c.image_sha256[..2]))
        );
    }

    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn concurrent_retries_of_one_capture_store_one_row() {
        let (_dir, store) = store().await;
        let s = store.create_session(new_session()).await.unwrap();
        let tasks: Vec<_> = (0..4)
            .map(|_| {
                let store = store.clone();
                tokio::spawn(async move { store.add_capture(s, new_capture("same", 9)).await })
            })
            .collect();
        let mut ids = Vec::new();
        for t in tasks {
            ids.push(t.await.unwrap().unwrap());
        }
        assert!(ids.windows(2).all(|w| w[0] == w[1]), "{ids:?}");
        assert_eq!(store.list_captures(s).await.unwrap().len(), 1);
        assert!(store.recover().await.unwrap().is_clean());
    }

    #[tokio::test]
    async fn add_capture_rejects_bad_input_with_clear_errors() {
        let (_dir, store) = store().await;
        let s = store.create_session(new_session()).await.unwrap();
        let mut c = new_capture("bad", 1);
        c.image_bytes.truncate(c.image_bytes.len() / 2);
        let err = store.add_capture(s, c).await.unwrap_err();
        assert!(err.to_string().contains("truncated or corrupt"), "{err}");
        let mut c = new_capture("bad", 1);
        c.image_bytes = b"hello".to_vec();
        let err = store.add_capture(s, c).await.unwrap_err();
        assert!(err.to_string().contains("not a PNG or JPEG"), "{err}");
        let mut c = new_capture("bad", 1);
        c.joints = None;
        assert!(matches!(
            store.add_capture(s, c).await,
            Err(StoreError::Invalid { .. })
        ));
        // Wrong size.
        let mut c = new_capture("bad", 1);
        let big = image::GrayImage::new(4, 4);
        let mut buf = std::io::Cursor::new(Vec::new());
        big.write_to(&mut buf, image::ImageFormat::Png).unwrap();
        c.image_bytes = buf.into_inner();
        let err = store.add_capture(s, c).await.unwrap_err();
        assert!(err.to_string().contains("image is 4x4"), "{err}");
        // Depth that is 8-bit.
        let mut c = new_capture("bad", 1);
        c.depth_bytes = Some(png(3));
        let err = store.add_capture(s, c).await.unwrap_err();
        assert!(err.to_string().contains("16-bit"), "{err}");
        // Done session.
        store
            .set_session_state(s, SessionState::Aborted)
            .await
            .unwrap();
        let err = store
            .add_capture(s, new_capture("late", 1))
            .await
            .unwrap_err();
        assert!(err.to_string().contains("'aborted'"), "{err}");
        // No files left behind by any of these.
        assert!(images::list_images(store.data_dir()).unwrap().is_empty());
        assert!(store.recover().await.unwrap().is_clean());
    }

    #[tokio::test]
    async fn placements_and_detections() {
        let (_dir, store) = store().await;
        let s = store.create_session(new_session()).await.unwrap();
        let mut c = new_capture("a", 1);
        c.placement = 1;
        let id = store.add_capture(s, c).await.unwrap();
        let pose = [
            [1.0, 0.0, 0.0, 0.5],
            [0.0, 1.0, 0.0, 0.0],
            [0.0, 0.0, 1.0, 0.2],
            [0.0, 0.0, 0.0, 1.0],
        ];
        store.set_placement_pose(s, 1, pose).await.unwrap();
        store.set_placement_pose(s, 0, pose).await.unwrap();
        let p = store.list_placements(s).await.unwrap();
        assert_eq!(p.len(), 2);
        assert_eq!(p[1].board_pose, Some(pose));
        assert_eq!(store.get_capture(id).await.unwrap().placement, 1);
        assert!(matches!(
            store.get_capture(CaptureId(42)).await,
            Err(StoreError::NotFound {
                what: "capture",
                ..
            })
        ));
    }
}
