-- The recording state `damaged` is the fleet database's (station sync found the file
-- unreadable); a field station's file never holds it, and SQLite's CHECK is left as it is
-- (changing it rebuilds the table). In step with postgres/0008.
--
-- Who runs as a station id: a station given a shared database takes the lease on its id at
-- start and renews it; a second live station with that id is refused, naming the holder.
CREATE TABLE station_leases (
    station_id    TEXT    NOT NULL PRIMARY KEY,
    holder        TEXT    NOT NULL,
    taken_at_ms   INTEGER NOT NULL,
    renewed_at_ms INTEGER NOT NULL
);
