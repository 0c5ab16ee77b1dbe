-- A run's cleaning coverage (MODEL.md, "Cleaning coverage"), as the control task's map of it
-- is fed from every telemetry sample: one row per metre of wall swept, rewritten once a second
-- while it changes. A station that restarts into the run feeds a new map (`segment`, the
-- station clock's ms when it began); a run's coverage is the sum of its segments, as sweeps
-- add up. In step with postgres/0011.
CREATE TABLE run_coverage (
    station_id     TEXT    NOT NULL DEFAULT 'station',
    run_id         INTEGER NOT NULL REFERENCES runs (id),
    segment        INTEGER NOT NULL,
    bin            INTEGER NOT NULL,
    cells          BLOB    NOT NULL,
    sweeps         INTEGER NOT NULL,
    jet_sweeps     INTEGER NOT NULL,
    strong_sweeps  INTEGER NOT NULL,
    wall_sum_bar   REAL    NOT NULL,
    travel_m       REAL    NOT NULL,
    travel_s       REAL    NOT NULL,
    rpm_sum        REAL    NOT NULL,
    farthest_m     REAL    NOT NULL,
    at_ms          INTEGER NOT NULL,
    PRIMARY KEY (station_id, run_id, segment, bin)
);
