-- The 1 Hz history also keeps the robot's supply (for a run's energy and the voltage over
-- chainage) and its tools (where the wall was actually cleaned). Old rows have NULL.
ALTER TABLE telemetry_1hz ADD COLUMN supply_voltage_v REAL;
ALTER TABLE telemetry_1hz ADD COLUMN supply_power_w REAL;
ALTER TABLE telemetry_1hz ADD COLUMN arm_rpm REAL;
ALTER TABLE telemetry_1hz ADD COLUMN jet_pressure_bar REAL;
