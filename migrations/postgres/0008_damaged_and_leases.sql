-- PostgreSQL's form of ../0008: a recording station sync found unreadable is kept as
-- `damaged` (its copy in the archive named `….damaged`); the lease on a station id.
ALTER TABLE recordings DROP CONSTRAINT IF EXISTS recordings_state_check;
ALTER TABLE recordings ADD CONSTRAINT recordings_state_check
    CHECK (state IN ('open', 'closed', 'repaired', 'damaged'));
CREATE TABLE station_leases (
    station_id    TEXT   NOT NULL PRIMARY KEY,
    holder        TEXT   NOT NULL,
    taken_at_ms   BIGINT NOT NULL,
    renewed_at_ms BIGINT NOT NULL
);
