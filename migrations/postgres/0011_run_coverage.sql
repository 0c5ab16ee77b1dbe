-- PostgreSQL's form of ../0011: a run's cleaning coverage by metre of wall, per map fed.
CREATE TABLE run_coverage (
    station_id     TEXT             NOT NULL DEFAULT 'station',
    run_id         BIGINT           NOT NULL,
    segment        BIGINT           NOT NULL,
    bin            BIGINT           NOT NULL,
    cells          BYTEA            NOT NULL,
    sweeps         BIGINT           NOT NULL,
    jet_sweeps     BIGINT           NOT NULL,
    strong_sweeps  BIGINT           NOT NULL,
    wall_sum_bar   DOUBLE PRECISION NOT NULL,
    travel_m       DOUBLE PRECISION NOT NULL,
    travel_s       DOUBLE PRECISION NOT NULL,
    rpm_sum        DOUBLE PRECISION NOT NULL,
    farthest_m     DOUBLE PRECISION NOT NULL,
    at_ms          BIGINT           NOT NULL,
    PRIMARY KEY (station_id, run_id, segment, bin),
    FOREIGN KEY (station_id, run_id) REFERENCES runs (station_id, id)
);
