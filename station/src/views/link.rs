//! The link's state as `/status`, the WebSocket and MQTT show it.

use super::at;
use crate::link::{LinkState, LinkStatus};
use serde::Serialize;

/// Where the link stands.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, schemars::JsonSchema, utoipa::ToSchema)]
#[serde(rename_all = "snake_case")]
pub enum LinkStateJson {
    /// Opening the transport or waiting for the handshake.
    Connecting,
    /// Handshake accepted, frames flowing.
    Up,
    /// Lost or not reachable; reconnecting with backoff.
    Down,
    /// The robot speaks another protocol version or schema; retrying slowly.
    Refused,
}

impl From<LinkState> for LinkStateJson {
    fn from(s: LinkState) -> Self {
        match s {
            LinkState::Connecting => LinkStateJson::Connecting,
            LinkState::Up => LinkStateJson::Up,
            LinkState::Down => LinkStateJson::Down,
            LinkState::Refused => LinkStateJson::Refused,
        }
    }
}

/// The robot's protocol identity, from its `HelloAck`.
#[derive(Debug, Clone, Serialize, utoipa::ToSchema)]
pub struct PeerJson {
    /// Its protocol version.
    pub protocol_version: u16,
    /// Its schema fingerprint, hex.
    pub schema: String,
}

/// A link session's frame counters (or their sum over sessions).
#[derive(Debug, Clone, Serialize, utoipa::ToSchema)]
pub struct FrameCountsJson {
    /// Frames decoded.
    pub frames_rx: u64,
    /// Frames sent.
    pub frames_tx: u64,
    /// Bytes received, corrupt ones included.
    pub bytes_rx: u64,
    /// Bytes sent.
    pub bytes_tx: u64,
    /// Frames dropped for a CRC mismatch.
    pub crc_errors: u64,
    /// Frames dropped for bad COBS or a short body.
    pub framing_errors: u64,
    /// Frames with a good CRC that did not decode.
    pub decode_errors: u64,
    /// Frames dropped for exceeding the maximum size.
    pub oversize: u64,
    /// Times the received sequence number jumped.
    pub seq_gaps: u64,
    /// Frames missing by sequence number, the dropped ones included.
    pub frames_lost: u64,
}

impl From<&protocol::codec::LinkCounters> for FrameCountsJson {
    fn from(c: &protocol::codec::LinkCounters) -> Self {
        FrameCountsJson {
            frames_rx: c.frames_rx,
            frames_tx: c.frames_tx,
            bytes_rx: c.bytes_rx,
            bytes_tx: c.bytes_tx,
            crc_errors: c.crc_errors,
            framing_errors: c.framing_errors,
            decode_errors: c.decode_errors,
            oversize: c.oversize,
            seq_gaps: c.seq_gaps,
            frames_lost: c.frames_lost,
        }
    }
}

/// The command table's counters.
#[derive(Debug, Clone, Serialize, utoipa::ToSchema)]
pub struct CommandCountsJson {
    /// Commands submitted.
    pub submitted: u64,
    /// Resends of unanswered commands.
    pub resends: u64,
    /// Resends of accepted commands, asking for their final result.
    pub status_queries: u64,
    /// Ended done.
    pub done: u64,
    /// Ended rejected.
    pub rejected: u64,
    /// Ended without an answer.
    pub no_answer: u64,
    /// Ended accepted but unfinished.
    pub unfinished: u64,
    /// Ended by a link loss.
    pub link_lost: u64,
    /// Ended superseded by a later stop.
    pub superseded: u64,
}

impl From<&crate::commands::TableStats> for CommandCountsJson {
    fn from(c: &crate::commands::TableStats) -> Self {
        CommandCountsJson {
            submitted: c.submitted,
            resends: c.resends,
            status_queries: c.status_queries,
            done: c.done,
            rejected: c.rejected,
            no_answer: c.no_answer,
            unfinished: c.unfinished,
            link_lost: c.link_lost,
            superseded: c.superseded,
        }
    }
}

/// Everything the link tells about itself.
#[derive(Debug, Clone, Serialize, utoipa::ToSchema)]
pub struct LinkJson {
    /// Where it stands.
    pub state: LinkStateJson,
    /// What it connects to.
    pub transport: String,
    /// Station clock when the state last changed, s.
    pub state_since_s: f64,
    /// The robot's identity, once its `HelloAck` was seen.
    pub peer: Option<PeerJson>,
    /// Why the link last went down or was refused.
    pub last_error: Option<String>,
    /// Connection attempts so far.
    pub attempts: u64,
    /// Accepted handshakes so far.
    pub sessions: u64,
    /// Counters of the current (or last) session.
    pub session: FrameCountsJson,
    /// Counters over all sessions, the current one included.
    pub total: FrameCountsJson,
    /// Latest round-trip time, ms (to 1 µs).
    pub rtt_ms: Option<f64>,
    /// Robot clock minus station clock from the latest pong, ms (to 1 µs).
    pub clock_offset_ms: Option<f64>,
    /// Station clock of the last good frame, s.
    pub last_rx_s: Option<f64>,
    /// The robot's mode from its latest heartbeat (snake_case).
    pub robot_mode: Option<&'static str>,
    /// The command table's counters.
    pub commands: CommandCountsJson,
    /// The robot's failsafes from its latest heartbeat, by name.
    pub robot_failsafes: Option<Vec<&'static str>>,
}

impl From<&LinkStatus> for LinkJson {
    fn from(l: &LinkStatus) -> Self {
        LinkJson {
            state: l.state.into(),
            transport: l.transport.clone(),
            state_since_s: at(l.state_since_s, 1e-3),
            peer: l
                .peer
                .map(|p| PeerJson { protocol_version: p.protocol_version, schema: p.schema.to_string() }),
            last_error: l.last_error.clone(),
            attempts: l.attempts,
            sessions: l.sessions,
            session: (&l.session).into(),
            total: (&l.total).into(),
            rtt_ms: l.rtt_ms.map(|x| at(x, 1e-3)),
            clock_offset_ms: l.clock_offset_ms.map(|x| at(x, 1e-3)),
            last_rx_s: l.last_rx_s.map(|x| at(x, 1e-3)),
            robot_mode: l.robot_mode.map(protocol::Mode::name),
            commands: (&l.commands).into(),
            robot_failsafes: l.robot_failsafes.map(|f| f.names().collect()),
        }
    }
}
