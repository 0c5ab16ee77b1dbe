//! The handshake rule: the station sends `Hello{version, schema}`; the robot answers
//! `HelloAck{version, schema, accepted}`, accepting only an exact match of both. Either side
//! refuses a mismatch with an error that names both sides' versions and fingerprints.

use crate::PROTOCOL_VERSION;
use crate::msg::{Downlink, Envelope, Hello, HelloAck, Uplink};
use crate::units::Fingerprint;
use postcard_schema::{Schema, key::hash::fnv1a64::hash_ty_path};

/// Both directions' envelopes; exists only so the fingerprint covers the whole protocol.
#[derive(Schema)]
#[allow(dead_code)]
struct WireSchema {
    down: Envelope<Downlink>,
    up: Envelope<Uplink>,
}

/// FNV-1a 64 over the postcard schema of every message (types, field and variant order),
/// computed at compile time. Any change to a wire type changes it.
pub const SCHEMA_FINGERPRINT: Fingerprint =
    Fingerprint(u64::from_le_bytes(hash_ty_path::<WireSchema>("ipcr-tether")));

/// The two sides do not speak the same protocol.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
#[error(
    "protocol mismatch: station speaks v{station_version} (schema {station_schema}), \
     robot speaks v{robot_version} (schema {robot_schema})"
)]
pub struct Incompatible {
    /// The station's protocol version.
    pub station_version: u16,
    /// The station's schema fingerprint.
    pub station_schema: Fingerprint,
    /// The robot's protocol version.
    pub robot_version: u16,
    /// The robot's schema fingerprint.
    pub robot_schema: Fingerprint,
}

impl Hello {
    /// This build's hello.
    pub const fn ours() -> Hello {
        Hello { version: PROTOCOL_VERSION, schema: SCHEMA_FINGERPRINT }
    }
}

impl HelloAck {
    /// This build's answer to `hello`.
    pub fn answer(hello: &Hello) -> HelloAck {
        HelloAck {
            version: PROTOCOL_VERSION,
            schema: SCHEMA_FINGERPRINT,
            accepted: check_hello(hello).is_ok(),
        }
    }
}

/// Robot side: may this station's `Hello` open the link?
pub fn check_hello(hello: &Hello) -> Result<(), Incompatible> {
    compare(*hello, Hello::ours())
}

/// Station side: does the robot's answer open the link? A robot that refused, or whose
/// version or schema differs from ours, is refused.
pub fn check_hello_ack(ack: &HelloAck) -> Result<(), Incompatible> {
    let theirs = Hello { version: ack.version, schema: ack.schema };
    compare(Hello::ours(), theirs)?;
    if ack.accepted {
        Ok(())
    } else {
        // Same version and schema but refused: report it as what it is, both sides named.
        Err(Incompatible {
            station_version: PROTOCOL_VERSION,
            station_schema: SCHEMA_FINGERPRINT,
            robot_version: ack.version,
            robot_schema: ack.schema,
        })
    }
}

fn compare(station: Hello, robot: Hello) -> Result<(), Incompatible> {
    if station == robot {
        Ok(())
    } else {
        Err(Incompatible {
            station_version: station.version,
            station_schema: station.schema,
            robot_version: robot.version,
            robot_schema: robot.schema,
        })
    }
}
