-- PostgreSQL's form of ../0007: the station id is in every key from 0001; the index on a
-- station's runs by state is the same.
CREATE INDEX runs_by_station_state ON runs (station_id, state);
