-- no-transaction
-- A run the station stopped cleanly (SIGTERM, ctrl-c) is `stopped`, not `interrupted`: the
-- robot was stopped and the winch held first, and the next start resumes its mission paused.
-- SQLite cannot change a CHECK constraint in place, so the table is rebuilt with foreign keys
-- off (only possible outside a transaction); the rows and every reference to `runs` are kept.
PRAGMA foreign_keys = OFF;
BEGIN;
CREATE TABLE runs_new (
    id              INTEGER PRIMARY KEY,
    mission_id      INTEGER REFERENCES missions (id),
    state           TEXT    NOT NULL
        CHECK (state IN ('running', 'paused', 'aborted', 'completed', 'interrupted', 'stopped')),
    started_at_ms   INTEGER NOT NULL,
    ended_at_ms     INTEGER,
    updated_at_ms   INTEGER NOT NULL,
    checkpoint_json TEXT
);
INSERT INTO runs_new (id, mission_id, state, started_at_ms, ended_at_ms, updated_at_ms, checkpoint_json)
    SELECT id, mission_id, state, started_at_ms, ended_at_ms, updated_at_ms, checkpoint_json FROM runs;
DROP TABLE runs;
ALTER TABLE runs_new RENAME TO runs;
COMMIT;
PRAGMA foreign_keys = ON;
