-- armcal store, schema version 1 (see src/store/mod.rs for the design).
--
-- Conventions:
-- - Times are INTEGER milliseconds since the Unix epoch (UTC), columns `*_at_ms`.
-- - JSON columns are TEXT named `*_json`, checked with json_valid(); their shapes are
--   the serde types in src/store/types.rs (and crate::dataset / crate::calib).
-- - Enumerations are TEXT with a CHECK listing every value; the Rust enums in
--   src/store/types.rs use the same spellings. Adding a value needs a migration.
-- - Booleans are INTEGER 0/1 with a CHECK.
-- - Image files live outside the database, under `<data dir>/images/`, named by the
--   SHA-256 of their content; rows hold the relative path and the hash.

-- A capture session: one robot, one board, one camera resolution.
CREATE TABLE sessions (
    id              INTEGER PRIMARY KEY,
    name            TEXT    NOT NULL DEFAULT '',
    robot           TEXT    NOT NULL CHECK (length(robot) > 0),
    board_json      TEXT    NOT NULL CHECK (json_valid(board_json)),
    image_width     INTEGER NOT NULL CHECK (image_width > 0),
    image_height    INTEGER NOT NULL CHECK (image_height > 0),
    state           TEXT    NOT NULL DEFAULT 'created'
                    CHECK (state IN ('created', 'running', 'paused', 'done', 'aborted', 'failed')),
    parameters_json TEXT    NOT NULL DEFAULT '{}' CHECK (json_valid(parameters_json)),
    created_at_ms   INTEGER NOT NULL,
    updated_at_ms   INTEGER NOT NULL
);

-- A board placement within a session; captures refer to it.
CREATE TABLE placements (
    session_id      INTEGER NOT NULL REFERENCES sessions (id) ON DELETE CASCADE,
    idx             INTEGER NOT NULL CHECK (idx >= 0),
    -- Estimated t_base_board (row-major 4x4, metres), once known.
    board_pose_json TEXT    CHECK (board_pose_json IS NULL OR json_valid(board_pose_json)),
    created_at_ms   INTEGER NOT NULL,
    updated_at_ms   INTEGER NOT NULL,
    PRIMARY KEY (session_id, idx)
) WITHOUT ROWID;

-- One arm pose and the image taken there. A row exists only once its image file
-- (and depth file, if any) is durable on disk.
CREATE TABLE captures (
    id               INTEGER PRIMARY KEY,
    session_id       INTEGER NOT NULL REFERENCES sessions (id) ON DELETE CASCADE,
    placement_idx    INTEGER NOT NULL,
    -- Client-supplied key (the dataset's capture id): a retried request with the
    -- same key returns the existing row instead of adding a second one.
    capture_key      TEXT    NOT NULL CHECK (length(capture_key) BETWEEN 1 AND 200),
    -- Order within the session (0-based, dense).
    seq              INTEGER NOT NULL CHECK (seq >= 0),
    split            TEXT    NOT NULL CHECK (split IN ('train', 'test')),
    joints_json      TEXT    CHECK (joints_json IS NULL OR json_valid(joints_json)),
    flange_pose_json TEXT    CHECK (flange_pose_json IS NULL OR json_valid(flange_pose_json)),
    image_path       TEXT    NOT NULL,
    image_sha256     TEXT    NOT NULL CHECK (length(image_sha256) = 64),
    image_size       INTEGER NOT NULL CHECK (image_size > 0),
    depth_path       TEXT,
    depth_sha256     TEXT    CHECK (depth_sha256 IS NULL OR length(depth_sha256) = 64),
    captured_at_ms   INTEGER NOT NULL,
    -- {"found": bool, "corners": [[x, y], ...] | null}, or NULL when not yet detected.
    detection_json   TEXT    CHECK (detection_json IS NULL OR json_valid(detection_json)),
    created_at_ms    INTEGER NOT NULL,
    CHECK (joints_json IS NOT NULL OR flange_pose_json IS NOT NULL),
    CHECK ((depth_path IS NULL) = (depth_sha256 IS NULL)),
    FOREIGN KEY (session_id, placement_idx) REFERENCES placements (session_id, idx),
    UNIQUE (session_id, capture_key),
    UNIQUE (session_id, seq)
);
CREATE INDEX captures_image ON captures (image_path);
CREATE INDEX captures_depth ON captures (depth_path) WHERE depth_path IS NOT NULL;

-- A solve of one session with one method.
CREATE TABLE solves (
    id             INTEGER PRIMARY KEY,
    session_id     INTEGER NOT NULL REFERENCES sessions (id) ON DELETE CASCADE,
    -- crate::calib::Method::name(); validated in Rust so a new method needs no migration.
    method         TEXT    NOT NULL CHECK (length(method) > 0),
    options_json   TEXT    NOT NULL DEFAULT '{}' CHECK (json_valid(options_json)),
    status         TEXT    NOT NULL DEFAULT 'queued'
                   CHECK (status IN ('queued', 'running', 'done', 'failed', 'cancelled')),
    result_json    TEXT    CHECK (result_json IS NULL OR json_valid(result_json)),
    error          TEXT,
    log            TEXT    NOT NULL DEFAULT '',
    armcal_version TEXT    NOT NULL,
    created_at_ms  INTEGER NOT NULL,
    started_at_ms  INTEGER,
    finished_at_ms INTEGER,
    CHECK (status <> 'done' OR result_json IS NOT NULL),
    CHECK (status <> 'failed' OR error IS NOT NULL),
    CHECK (finished_at_ms IS NULL OR started_at_ms IS NULL OR finished_at_ms >= started_at_ms),
    -- Target of the composite provenance key in calibrations.
    UNIQUE (id, session_id)
);
CREATE INDEX solves_session ON solves (session_id);

-- Calibrations, versioned per robot (the robot's identity, e.g. a serial or cell name).
CREATE TABLE calibrations (
    id               INTEGER PRIMARY KEY,
    robot            TEXT    NOT NULL CHECK (length(robot) > 0),
    version          INTEGER NOT NULL CHECK (version >= 1),
    active           INTEGER NOT NULL DEFAULT 0 CHECK (active IN (0, 1)),
    -- Provenance: both NULL for an imported calibration file.
    session_id       INTEGER REFERENCES sessions (id),
    solve_id         INTEGER,
    calibration_json TEXT    NOT NULL CHECK (json_valid(calibration_json)),
    created_at_ms    INTEGER NOT NULL,
    activated_at_ms  INTEGER,
    UNIQUE (robot, version),
    CHECK (solve_id IS NULL OR session_id IS NOT NULL),
    -- The solve must belong to the session named.
    FOREIGN KEY (solve_id, session_id) REFERENCES solves (id, session_id)
);
-- At most one active calibration per robot.
CREATE UNIQUE INDEX calibrations_one_active ON calibrations (robot) WHERE active = 1;

-- A check of a calibration against held-out or newly captured data.
CREATE TABLE validations (
    id             INTEGER PRIMARY KEY,
    calibration_id INTEGER NOT NULL REFERENCES calibrations (id) ON DELETE CASCADE,
    session_id     INTEGER REFERENCES sessions (id) ON DELETE SET NULL,
    status         TEXT    NOT NULL CHECK (status IN ('passed', 'failed', 'error')),
    metrics_json   TEXT    NOT NULL DEFAULT '{}' CHECK (json_valid(metrics_json)),
    created_at_ms  INTEGER NOT NULL
);
CREATE INDEX validations_calibration ON validations (calibration_id);

-- Scheduled re-calibration and drift checks.
CREATE TABLE schedules (
    id               INTEGER PRIMARY KEY,
    name             TEXT    NOT NULL UNIQUE CHECK (length(name) > 0),
    kind             TEXT    NOT NULL CHECK (kind IN ('recalibrate', 'drift-check')),
    -- Cron expression as text; parsed by the jobs module.
    cron             TEXT    NOT NULL CHECK (length(trim(cron)) > 0),
    parameters_json  TEXT    NOT NULL DEFAULT '{}' CHECK (json_valid(parameters_json)),
    enabled          INTEGER NOT NULL DEFAULT 1 CHECK (enabled IN (0, 1)),
    last_run_at_ms   INTEGER,
    last_result      TEXT    CHECK (last_result IS NULL OR last_result IN ('ok', 'failed', 'skipped')),
    last_detail_json TEXT    CHECK (last_detail_json IS NULL OR json_valid(last_detail_json)),
    created_at_ms    INTEGER NOT NULL,
    updated_at_ms    INTEGER NOT NULL
);

-- Background work (a scheduled run, an import, a solve driver).
CREATE TABLE jobs (
    id             INTEGER PRIMARY KEY,
    kind           TEXT    NOT NULL CHECK (length(kind) > 0),
    schedule_id    INTEGER REFERENCES schedules (id) ON DELETE SET NULL,
    status         TEXT    NOT NULL DEFAULT 'queued'
                   CHECK (status IN ('queued', 'running', 'done', 'failed', 'cancelled')),
    payload_json   TEXT    NOT NULL DEFAULT '{}' CHECK (json_valid(payload_json)),
    result_json    TEXT    CHECK (result_json IS NULL OR json_valid(result_json)),
    error          TEXT,
    created_at_ms  INTEGER NOT NULL,
    started_at_ms  INTEGER,
    finished_at_ms INTEGER
);
CREATE INDEX jobs_status ON jobs (status);

-- Who did what, when. Append-only (triggers below).
CREATE TABLE audit_log (
    id          INTEGER PRIMARY KEY,
    at_ms       INTEGER NOT NULL,
    actor       TEXT    NOT NULL CHECK (length(actor) > 0),
    action      TEXT    NOT NULL CHECK (length(action) > 0),
    target      TEXT,
    detail_json TEXT    NOT NULL DEFAULT '{}' CHECK (json_valid(detail_json))
);
CREATE TRIGGER audit_log_no_update BEFORE UPDATE ON audit_log
BEGIN
    SELECT RAISE(ABORT, 'audit_log is append-only');
END;
CREATE TRIGGER audit_log_no_delete BEFORE DELETE ON audit_log
BEGIN
    SELECT RAISE(ABORT, 'audit_log is append-only');
END;

-- API tokens: only the SHA-256 of the token is stored, never the token.
CREATE TABLE api_tokens (
    id              INTEGER PRIMARY KEY,
    name            TEXT    NOT NULL UNIQUE CHECK (length(name) > 0),
    role            TEXT    NOT NULL CHECK (role IN ('viewer', 'operator', 'admin')),
    token_sha256    TEXT    NOT NULL UNIQUE CHECK (length(token_sha256) = 64),
    created_at_ms   INTEGER NOT NULL,
    last_used_at_ms INTEGER,
    revoked_at_ms   INTEGER
);
