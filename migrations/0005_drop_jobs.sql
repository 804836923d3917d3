-- armcal store, schema version 5: the `jobs` table goes. It was meant for background
-- work, but nothing ever queued a job (solves have their own table, scheduled runs
-- `schedule_runs`), so every store holds it empty. The columns `schedules.last_result`
-- and `schedules.last_detail_json` are no longer read or written either: a schedule's
-- runs, the last one included, are in `schedule_runs`. They stay, so that a store
-- written before version 2 keeps the outcome it recorded there.
DROP INDEX jobs_status;
DROP TABLE jobs;
