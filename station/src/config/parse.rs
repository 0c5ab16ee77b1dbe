//! The values of flags that clap's own parsers do not check: each error names its limit.

use std::net::SocketAddr;

/// Live in Foxglove.
#[derive(clap::Args, Debug, Clone, PartialEq)]
pub struct LiveArgs {
    /// Serve the Foxglove WebSocket protocol at ADDR, for the Foxglove app's live view
    /// (read-only): a port alone binds loopback (127.0.0.1:PORT); HOST:PORT binds that address.
    /// Off by default.
    #[arg(long, env = "STATION_FOXGLOVE", value_name = "ADDR", value_parser = parse_live_addr)]
    pub foxglove: Option<SocketAddr>,
}

/// `PORT` (on loopback) or `HOST:PORT`.
pub(super) fn parse_live_addr(s: &str) -> Result<SocketAddr, String> {
    if let Ok(port) = s.parse::<u16>() {
        return Ok(SocketAddr::from(([127, 0, 0, 1], port)));
    }
    use std::net::ToSocketAddrs;
    let bad =
        || format!("{s:?} is neither a port nor HOST:PORT (e.g. 8765, 127.0.0.1:8765 or localhost:8765)");
    s.to_socket_addrs().map_err(|_| bad())?.next().ok_or_else(bad)
}

pub(super) fn parse_telemetry_hz(s: &str) -> Result<f64, String> {
    let v: f64 = s.parse().map_err(|_| format!("rate {s:?} is not a number"))?;
    if (1.0..=100.0).contains(&v) { Ok(v) } else { Err(format!("must be within 1..=100 Hz, got {v}")) }
}

pub(super) fn parse_station_id(s: &str) -> Result<String, String> {
    crate::ids::check_station_id(s).map(|()| s.to_owned())
}

pub(super) fn parse_topic_level(s: &str) -> Result<String, String> {
    if s.is_empty() || s.len() > 64 || s.contains(['/', '+', '#', '\0']) {
        Err(format!("topic prefix {s:?}: 1 to 64 characters, none of '/', '+', '#'"))
    } else {
        Ok(s.to_owned())
    }
}

pub(super) fn parse_state_hz(s: &str) -> Result<f64, String> {
    let v: f64 = s.parse().map_err(|_| format!("rate {s:?} is not a number"))?;
    if (0.1..=10.0).contains(&v) { Ok(v) } else { Err(format!("must be within 0.1..=10 Hz, got {v}")) }
}

pub(super) fn parse_speedup(s: &str) -> Result<f64, String> {
    let v: f64 = s.parse().map_err(|_| format!("speedup {s:?} is not a number"))?;
    if (0.01..=10_000.0).contains(&v) {
        Ok(v)
    } else {
        Err(format!("speedup must be within 0.01..=10000, got {v}"))
    }
}
