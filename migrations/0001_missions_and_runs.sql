-- Planned pipelines, missions and their runs (with the executor's checkpoint).
CREATE TABLE pipelines (
    id            INTEGER PRIMARY KEY,
    name          TEXT    NOT NULL,
    profile_toml  TEXT    NOT NULL,
    created_at_ms INTEGER NOT NULL
);

CREATE TABLE missions (
    id            INTEGER PRIMARY KEY,
    name          TEXT    NOT NULL,
    pipeline_id   INTEGER REFERENCES pipelines (id),
    steps_json    TEXT    NOT NULL,
    created_at_ms INTEGER NOT NULL
);

CREATE TABLE runs (
    id              INTEGER PRIMARY KEY,
    mission_id      INTEGER REFERENCES missions (id),
    state           TEXT    NOT NULL
        CHECK (state IN ('running', 'paused', 'aborted', 'completed', 'interrupted')),
    started_at_ms   INTEGER NOT NULL,
    ended_at_ms     INTEGER,
    updated_at_ms   INTEGER NOT NULL,
    checkpoint_json TEXT
);
