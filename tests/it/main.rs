//! End-to-end tests: one binary, one module per feature. Process tests run the real
//! `station` and `robot-stub` binaries (built by the test command before the tests run);
//! in-process tests start the station library on ephemeral ports.

mod analyze;
mod api;
mod browser;
mod conformance;
mod contract;
mod control;
mod coverage;
mod endurance;
mod fault_matrix;
mod fleet;
mod flood;
mod foxglove;
mod full_disk;
mod handshake;
mod hardening;
mod harness;
mod link_commands;
mod link_timers;
mod manual;
mod mission;
mod mqtt;
mod processes;
mod recording;
mod routes;
mod sim;
mod station_control;
mod store;
mod winch_link;
mod wire_timers;
