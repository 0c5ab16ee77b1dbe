//! `robot-stub`: the plant simulator that stands in for the robot, its tether and its winch.
//!
//! - [`model`], [`profile`]: from the `domain` crate (the statics of MODEL.md, the pipeline
//!   profiles), and [`clock`] from the `clock` crate (the injected clock), which the station
//!   shares.
//! - [`plant`]: the robot's body (pure, stepped with an explicit time step).
//! - [`firmware`]: the robot's firmware, sans-IO: protocol handling, limits, failsafes.
//! - [`server`]: the one task that owns the firmware and serves a byte stream.
//!
//! Architecture invariant: nothing here knows about the station; the only way in or out is
//! the tether protocol and the winch's Modbus registers.
#![warn(missing_docs)]

pub mod analyze;
pub mod faults;
pub mod firmware;
pub mod plant;
pub mod server;
pub mod winch;

/// The statics and profiles live in the domain crate, the clock in the clock crate, both
/// shared with the station.
pub use ::clock;
pub use domain::{model, power, profile};
