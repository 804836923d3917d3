-- armcal store, schema version 2: one row per run of a schedule (scheduled
-- re-calibration, see src/jobs/mod.rs and src/service/schedules.rs). Conventions as in
-- 0001_store.sql.
--
-- The schedules table of 0001 keeps the schedule itself (its run parameters in
-- parameters_json) and `last_run_at_ms`, the time the scheduler last fired it, which
-- the next due time is computed from. Its `last_result` CHECK has no 'drift', so the
-- outcome of a run lives here instead and `last_result` is not written any more.
CREATE TABLE schedule_runs (
    id               INTEGER PRIMARY KEY,
    schedule_id      INTEGER NOT NULL REFERENCES schedules (id) ON DELETE CASCADE,
    -- 'cron': fired by the scheduler at or after its due time; 'manual': POST .../run.
    trigger          TEXT    NOT NULL CHECK (trigger IN ('cron', 'manual')),
    -- The cron slot this run is for (NULL for a manual run).
    due_at_ms        INTEGER,
    -- NULL while the run is in progress.
    verdict          TEXT    CHECK (verdict IS NULL OR verdict IN ('ok', 'drift', 'failed', 'skipped')),
    -- Why this verdict (human text), NULL while running.
    reason           TEXT,
    session_id       INTEGER REFERENCES sessions (id) ON DELETE SET NULL,
    solve_id         INTEGER REFERENCES solves (id) ON DELETE SET NULL,
    -- The calibration the run produced, and the active one it was compared with.
    calibration_id   INTEGER REFERENCES calibrations (id) ON DELETE SET NULL,
    compared_with_id INTEGER REFERENCES calibrations (id) ON DELETE SET NULL,
    -- Whether the run activated its calibration (verdict 'drift' with auto_activate).
    activated        INTEGER NOT NULL DEFAULT 0 CHECK (activated IN (0, 1)),
    -- Drift and error numbers (mm, px), see src/service/schedules.rs.
    metrics_json     TEXT    NOT NULL DEFAULT '{}' CHECK (json_valid(metrics_json)),
    -- Delivery of the result to the webhook: 'none' (no URL configured), 'pending',
    -- 'delivered' or 'failed' (after every retry).
    webhook_status   TEXT    NOT NULL DEFAULT 'none'
                     CHECK (webhook_status IN ('none', 'pending', 'delivered', 'failed')),
    webhook_attempts INTEGER NOT NULL DEFAULT 0 CHECK (webhook_attempts >= 0),
    webhook_error    TEXT,
    webhook_at_ms    INTEGER,
    started_at_ms    INTEGER NOT NULL,
    finished_at_ms   INTEGER,
    CHECK ((verdict IS NULL) = (finished_at_ms IS NULL)),
    CHECK (finished_at_ms IS NULL OR finished_at_ms >= started_at_ms)
);
CREATE INDEX schedule_runs_schedule ON schedule_runs (schedule_id, id);
