-- PostgreSQL's form of ../0005.
ALTER TABLE telemetry_1hz ADD COLUMN supply_voltage_v DOUBLE PRECISION;
ALTER TABLE telemetry_1hz ADD COLUMN supply_power_w DOUBLE PRECISION;
ALTER TABLE telemetry_1hz ADD COLUMN arm_rpm DOUBLE PRECISION;
ALTER TABLE telemetry_1hz ADD COLUMN jet_pressure_bar DOUBLE PRECISION;
