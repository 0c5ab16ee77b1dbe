//! The Foxglove live server's lines of `/metrics`.

use super::*;

/// The Foxglove live server's counters (with `--foxglove`).
pub(super) fn live_metrics(e: &mut DescriptorEncoder, st: &AppState) -> Written {
    use std::sync::atomic::Ordering::Relaxed;
    let Some(l) = &st.live else { return Ok(()) };
    gauge(
        e,
        "station_foxglove_clients",
        "Foxglove live clients connected",
        None,
        l.clients.load(Relaxed) as f64,
    )?;
    let counts = [
        ("station_foxglove_connections", "Foxglove live clients that connected", &l.connections),
        (
            "station_foxglove_dropped_clients",
            "Foxglove live clients dropped: they did not read",
            &l.dropped_clients,
        ),
        ("station_foxglove_messages", "messages handed to Foxglove live clients", &l.sent),
        (
            "station_foxglove_lost",
            "messages for Foxglove live clients lost before the hub (its queue full)",
            &l.lost,
        ),
    ];
    for (name, help, v) in counts {
        counter(e, name, help, None, v.load(Relaxed))?;
    }
    Ok(())
}
