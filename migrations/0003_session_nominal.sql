-- armcal store, schema version 3: the nominal kinematics of a session, when they are
-- not the model file's (`robot.nominal = "controller"` or `"calibration_conf"`, or a
-- dataset that recorded its own). JSON {"source": text, "mdh": [rows]} in the layout of
-- truth.json's "mdh"; NULL means the model's published table. Sessions written before
-- this version are NULL, which is what they were planned and solved with.
ALTER TABLE sessions ADD COLUMN nominal_json TEXT
    CHECK (nominal_json IS NULL OR json_valid(nominal_json));
