-- Alarms and robot events, and the command audit log.
CREATE TABLE events (
    id       INTEGER PRIMARY KEY,
    run_id   INTEGER REFERENCES runs (id),
    at_ms    INTEGER NOT NULL,
    source   TEXT    NOT NULL CHECK (source IN ('station', 'robot', 'winch')),
    kind     TEXT    NOT NULL,
    phase    TEXT    NOT NULL CHECK (phase IN ('raised', 'repeated', 'cleared', 'info')),
    severity TEXT    NOT NULL CHECK (severity IN ('info', 'warning', 'error', 'critical')),
    reason   TEXT    NOT NULL
);
CREATE INDEX events_by_time ON events (at_ms);
CREATE INDEX events_by_severity ON events (severity, at_ms);

CREATE TABLE audit (
    id     INTEGER PRIMARY KEY,
    at_ms  INTEGER NOT NULL,
    who    TEXT    NOT NULL,
    action TEXT    NOT NULL,
    detail TEXT    NOT NULL,
    result TEXT    NOT NULL
);
CREATE INDEX audit_by_time ON audit (at_ms);
