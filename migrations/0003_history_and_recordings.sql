-- The 1 Hz telemetry summary for history plots, and the MCAP recordings of each run.
CREATE TABLE telemetry_1hz (
    run_id      INTEGER NOT NULL REFERENCES runs (id),
    at_ms       INTEGER NOT NULL,
    chainage_m  REAL    NOT NULL,
    speed_m_min REAL    NOT NULL,
    tension_n   REAL,
    payout_m    REAL,
    traction_n  REAL,
    load_n      REAL,
    margin_n    REAL,
    slip_ratio  REAL    NOT NULL,
    pitch_deg   REAL    NOT NULL,
    roll_deg    REAL    NOT NULL,
    PRIMARY KEY (run_id, at_ms)
) WITHOUT ROWID;

CREATE TABLE recordings (
    id            INTEGER PRIMARY KEY,
    run_id        INTEGER NOT NULL REFERENCES runs (id),
    path          TEXT    NOT NULL UNIQUE,
    started_at_ms INTEGER NOT NULL,
    ended_at_ms   INTEGER,
    bytes         INTEGER,
    state         TEXT    NOT NULL CHECK (state IN ('open', 'closed', 'repaired'))
);
