-- Every row names the station it belongs to (`--station-id`), so that a fleet database holds
-- many stations' rows in the same tables (migrations/postgres/ keeps PostgreSQL's form of
-- this schema in step, file for file). A field station's file holds one station: its rows are
-- given the station's id when it opens the file.
ALTER TABLE pipelines ADD COLUMN station_id TEXT NOT NULL DEFAULT 'station';
ALTER TABLE missions ADD COLUMN station_id TEXT NOT NULL DEFAULT 'station';
ALTER TABLE runs ADD COLUMN station_id TEXT NOT NULL DEFAULT 'station';
ALTER TABLE events ADD COLUMN station_id TEXT NOT NULL DEFAULT 'station';
ALTER TABLE audit ADD COLUMN station_id TEXT NOT NULL DEFAULT 'station';
ALTER TABLE telemetry_1hz ADD COLUMN station_id TEXT NOT NULL DEFAULT 'station';
ALTER TABLE recordings ADD COLUMN station_id TEXT NOT NULL DEFAULT 'station';
-- The keys the store's upserts name, as PostgreSQL's tables have them.
CREATE UNIQUE INDEX telemetry_1hz_by_station ON telemetry_1hz (station_id, run_id, at_ms);
CREATE UNIQUE INDEX recordings_by_station_path ON recordings (station_id, path);
CREATE INDEX runs_by_station_state ON runs (station_id, state);
