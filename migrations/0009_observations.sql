-- Observations by chainage: what an operator saw in the main during a run (a joint, a
-- valve, tuberculation, …), at the robot's chainage or another, with a note. In step with
-- postgres/0009.
CREATE TABLE observations (
    station_id TEXT    NOT NULL DEFAULT 'station',
    id         INTEGER PRIMARY KEY,
    run_id     INTEGER NOT NULL REFERENCES runs (id),
    at_ms      INTEGER NOT NULL,
    chainage_m REAL    NOT NULL,
    code       TEXT    NOT NULL CHECK (code IN ('joint', 'valve', 'service_connection', 'tuberculation_light',
                                                'tuberculation_heavy', 'deposit', 'damage', 'other')),
    note       TEXT    NOT NULL,
    who        TEXT    NOT NULL
);
CREATE INDEX observations_by_run ON observations (station_id, run_id, chainage_m);
