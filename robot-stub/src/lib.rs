//! `robot-stub`: the plant simulator that stands in for the robot, its tether and its winch.
//!
//! - [`model`]: the robot's statics as MODEL.md corrects the paper (pure functions).
//! - [`plant`]: the robot's body (pure, stepped with an explicit time step).
//! - [`firmware`]: the robot's firmware, sans-IO: protocol handling, limits, failsafes.
//! - [`server`]: the one task that owns the firmware and serves a byte stream.
//! - [`clock`]: the injected clock, shared with the station in `--sim`.
//!
//! Architecture invariant: nothing here knows about the station; the only way in or out is
//! the tether protocol (and, later, the winch's Modbus registers).
#![warn(missing_docs)]

pub mod analyze;
pub mod clock;
pub mod faults;
pub mod firmware;
pub mod model;
pub mod plant;
pub mod profile;
pub mod server;
pub mod winch;
