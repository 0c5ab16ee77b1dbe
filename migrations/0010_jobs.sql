-- The job a run belongs to, as a utility's report names it (client, asset, access points,
-- direction, material, operator): entered once per job as the station's current job (the
-- latest row of `jobs`), carried by every run started under it (`runs.job_json`). In step with
-- postgres/0010.
CREATE TABLE jobs (
    station_id TEXT    NOT NULL DEFAULT 'station',
    id         INTEGER PRIMARY KEY,
    set_at_ms  INTEGER NOT NULL,
    job_json   TEXT    NOT NULL
);
ALTER TABLE runs ADD COLUMN job_json TEXT;
