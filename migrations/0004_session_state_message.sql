-- armcal store, schema version 4: why a session is in its state, written in the same
-- UPDATE as the state itself (what went wrong and what to do, for a pause the runner
-- made on a robot fault or a full disk, or a failure). A reader of the row therefore
-- never sees the new state without its reason. NULL: no reason recorded (a change asked
-- for through the API, or any row written before this version); every state change
-- replaces it.
ALTER TABLE sessions ADD COLUMN state_message TEXT;
