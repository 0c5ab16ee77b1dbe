//! The robot's world as both sides know it: the statics of `MODEL.md` ([`model`]), the
//! pipeline profiles ([`profile`]), the power budget ([`power`]) and the winch drive's
//! register map with its codec ([`winch`]). The clock the simulator and the station share is
//! tokio code, in the `clock` crate.
//!
//! Architecture invariant: no I/O, no simulation and nothing of the station. The simulator
//! (`robot-stub`) and the station both depend on this crate; it depends on neither, and
//! `model` and `profile` form no cycle (`profile` uses `model`, not the other way round).
#![warn(missing_docs)]

pub mod coverage;
pub mod limits;
pub mod model;
pub mod power;
pub mod profile;
pub mod winch;
