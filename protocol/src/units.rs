//! Typed ids and time on the wire. Physical quantities are `f32` in SI units with the unit in
//! the field name (`velocity_m_s`, `normal_force_n`); ids get newtypes because a command id, a
//! sequence number and a ping id are all `u32`s that must never be mixed up.

use postcard_schema::Schema;
use serde::{Deserialize, Serialize};

macro_rules! id_newtype {
    ($(#[$doc:meta])* $name:ident($inner:ty)) => {
        $(#[$doc])*
        #[derive(Serialize, Deserialize, Schema, Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Default)]
        pub struct $name(pub $inner);

        impl core::fmt::Display for $name {
            fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
                core::fmt::Display::fmt(&self.0, f)
            }
        }
    };
}

id_newtype!(
    /// Per-direction frame sequence number; the receiver counts gaps as lost frames.
    Seq(u32)
);
id_newtype!(
    /// Identifies one command; a resend carries the same id so the robot can spot duplicates.
    CommandId(u32)
);
id_newtype!(
    /// Matches a `Pong` to its `Ping`.
    PingId(u32)
);
id_newtype!(
    /// A robot parameter, see [`crate::params::PARAMS`].
    ParamId(u16)
);

impl Seq {
    /// The sequence number after this one (wrapping).
    pub const fn next(self) -> Seq {
        Seq(self.0.wrapping_add(1))
    }
}

/// A time stamp in microseconds on one side's own clock (the robot's since its boot, the
/// station's since its start). Never compared across sides without the ping/pong offset.
#[derive(
    Serialize, Deserialize, Schema, Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Default,
)]
pub struct Micros(pub u64);

impl Micros {
    /// Seconds as a float, for display and the SI maths at the edges.
    pub fn as_secs_f64(self) -> f64 {
        self.0 as f64 / 1e6
    }
    /// From seconds (saturating at zero).
    pub fn from_secs_f64(s: f64) -> Micros {
        Micros(if s <= 0.0 { 0 } else { (s * 1e6) as u64 })
    }
    /// `self - earlier`, zero if `earlier` is later.
    pub fn saturating_sub(self, earlier: Micros) -> Micros {
        Micros(self.0.saturating_sub(earlier.0))
    }
}

/// The 64-bit schema fingerprint exchanged in the handshake.
#[derive(Serialize, Deserialize, Schema, Debug, Clone, Copy, PartialEq, Eq, Hash, Default)]
pub struct Fingerprint(pub u64);

impl core::fmt::Display for Fingerprint {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        write!(f, "{:#018x}", self.0)
    }
}
