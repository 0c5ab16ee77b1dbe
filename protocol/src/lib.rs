//! The tether protocol between the surface station and the in-pipe cleaning robot.
//!
//! A frame on the wire is `COBS(postcard(Envelope) ‖ CRC32-LE) ‖ 0x00`; `WIRE.md` beside this
//! crate specifies it byte by byte. The core (message types, framing, the deframer) is
//! `no_std` and allocation-free so robot firmware can use the same crate; the `std` feature
//! takes the standard library, and the `tokio` feature adds the tokio codec and the transports
//! (serial, TCP, in-memory).
//!
//! Architecture invariant: this crate knows nothing of HTTP, JSON, the control loop or the
//! robot's physics. It holds wire types and framing only.
#![cfg_attr(not(feature = "std"), no_std)]
#![forbid(unsafe_code)]
#![warn(missing_docs)]

pub mod cobs;
pub mod frame;
pub mod handshake;
pub mod msg;
pub mod params;
pub mod units;
pub mod vectors;

#[cfg(feature = "tokio")]
pub mod codec;
#[cfg(feature = "tokio")]
pub mod transport;

pub use frame::{Deframer, WireError, decode_frame, encode_frame};
pub use handshake::{Incompatible, SCHEMA_FINGERPRINT, check_hello, check_hello_ack};
pub use msg::*;
pub use units::*;

/// The protocol version carried in the handshake. Bump it for any change that alters the
/// meaning of existing bytes; the schema fingerprint catches changes a human forgot.
pub const PROTOCOL_VERSION: u16 = 3;

/// Largest postcard-encoded envelope, in bytes (before CRC and COBS).
pub const MAX_ENVELOPE_LEN: usize = 500;

/// Largest frame on the wire, in bytes, including the COBS overhead and the 0x00 delimiter.
/// A receiver drops (and counts) any frame longer than this, and never buffers more.
pub const MAX_FRAME_LEN: usize = 512;

/// A robot working on a command sends `InProgress` at least this often, ms (WIRE.md §5): the
/// station's deadline for an accepted command restarts with each one.
pub const IN_PROGRESS_EVERY_MS: u32 = 5000;

const _: () = assert!(cobs::max_encoded_len(MAX_ENVELOPE_LEN + 4) < MAX_FRAME_LEN);
