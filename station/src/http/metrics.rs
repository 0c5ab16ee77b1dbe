//! `GET /api/v1/metrics`: OpenMetrics text of the link, the control loop, the recorder and the
//! HTTP side, written by the `prometheus-client` crate (types, help, units, label escaping and
//! the `_total` of counters are the library's); and the request counter and client key behind
//! it. The figures are read at each scrape from the station's channels and counters (a
//! [`Collector`]), so nothing here keeps a second copy of them.

use super::answer::{Fails, INTERNAL, OpenMetrics, VIEWER};
use super::auth::{Caller, Role};
use super::{ApiError, AppState};
use axum::extract::{MatchedPath, Request, State};
use axum::http::header;
use axum::middleware::Next;
use axum::response::{IntoResponse, Response};
use prometheus_client::collector::Collector;
use prometheus_client::encoding::{DescriptorEncoder, EncodeCounterValue, EncodeMetric};
use prometheus_client::metrics::MetricType;
use prometheus_client::metrics::counter::ConstCounter;
use prometheus_client::metrics::gauge::ConstGauge;
use prometheus_client::registry::{Registry, Unit};
use std::collections::BTreeMap;
use std::fmt::Result as Written;
use std::sync::{Arc, Mutex};
use utoipa_axum::router::OpenApiRouter;
use utoipa_axum::routes;

mod live;

/// Route template, method, status code.
type RequestKey = (String, String, u16);

/// Requests by route, method and status: count and total seconds.
#[derive(Default)]
pub struct HttpMetrics {
    by_route: Mutex<BTreeMap<RequestKey, (u64, f64)>>,
    /// The accept loop's counters.
    pub connections: Arc<super::serve::ConnStats>,
}

/// Count one request (a middleware). Unmatched paths are counted under `unmatched`.
pub(super) async fn count(State(m): State<Arc<HttpMetrics>>, req: Request, next: Next) -> Response {
    let route =
        req.extensions().get::<MatchedPath>().map_or("unmatched".to_owned(), |p| p.as_str().to_owned());
    let method = req.method().to_string();
    let t = std::time::Instant::now();
    let resp = next.run(req).await;
    let secs = t.elapsed().as_secs_f64();
    let mut by = m.by_route.lock().expect("metrics");
    let e = by.entry((route, method, resp.status().as_u16())).or_default();
    e.0 += 1;
    e.1 += secs;
    resp
}

/// Rate-limit key: the authenticated caller, else the peer address, else one shared key.
#[derive(Clone)]
pub(super) struct ClientKey(pub(super) std::sync::Arc<super::auth::Tokens>);

impl tower_governor::key_extractor::KeyExtractor for ClientKey {
    type Key = String;
    /// The authenticated caller (one key per configured token, so the state is bounded by the
    /// configuration), else the peer's address: a request without a token, or with a token
    /// the station does not know, counts against its address. (Keyed on the raw header, a
    /// new bogus token per request was never limited and grew the state without bound.)
    fn extract<T>(&self, req: &axum::http::Request<T>) -> Result<String, tower_governor::GovernorError> {
        let caller = req
            .headers()
            .get(header::AUTHORIZATION)
            .and_then(|v| v.to_str().ok())
            .and_then(|h| h.strip_prefix("Bearer "))
            .and_then(|secret| self.0.check(secret.trim()));
        if let Some(c) = caller {
            return Ok(format!("caller:{}", c.name));
        }
        Ok(req
            .extensions()
            .get::<axum::extract::ConnectInfo<std::net::SocketAddr>>()
            .map_or_else(|| "anonymous".to_owned(), |c| format!("peer:{}", c.0.ip())))
    }
}

/// A gauge: `name` (its unit appended by the library when given).
fn gauge(e: &mut DescriptorEncoder, name: &str, help: &str, unit: Option<Unit>, v: f64) -> Written {
    ConstGauge::new(v).encode(e.encode_descriptor(name, help, unit.as_ref(), MetricType::Gauge)?)
}

/// A counter: `name` without `_total` (the library appends it, after the unit).
fn counter<N: EncodeCounterValue>(
    e: &mut DescriptorEncoder,
    name: &str,
    help: &str,
    unit: Option<Unit>,
    v: N,
) -> Written
where
    ConstCounter<N>: EncodeMetric,
{
    ConstCounter::new(v).encode(e.encode_descriptor(name, help, unit.as_ref(), MetricType::Counter)?)
}

/// A family with one label, a sample per value: counters, or gauges (`kind`).
fn family(
    e: &mut DescriptorEncoder,
    kind: MetricType,
    name: &str,
    help: &str,
    label: &str,
    samples: &[(&str, u64)],
) -> Written {
    let mut m = e.encode_descriptor(name, help, None, kind)?;
    for (value, n) in samples {
        let labels = [(label, *value)];
        let at = m.encode_family(&labels)?;
        match kind {
            MetricType::Gauge => ConstGauge::new(*n as f64).encode(at)?,
            _ => ConstCounter::new(*n).encode(at)?,
        }
    }
    Ok(())
}

/// A counter with one label.
fn counters(
    e: &mut DescriptorEncoder,
    name: &str,
    help: &str,
    label: &str,
    samples: &[(&str, u64)],
) -> Written {
    family(e, MetricType::Counter, name, help, label, samples)
}

fn flag(b: bool) -> f64 {
    f64::from(u8::from(b))
}

/// One scrape: the station's figures as they are now.
struct Scrape(AppState);

impl std::fmt::Debug for Scrape {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("Scrape")
    }
}

impl Collector for Scrape {
    fn encode(&self, mut e: DescriptorEncoder) -> Written {
        let st = &self.0;
        let link = st.link.status.borrow().clone();
        link_metrics(&mut e, st, &link)?;
        frame_metrics(&mut e, &link)?;
        control_metrics(&mut e, st)?;
        winch_and_mqtt_metrics(&mut e, st)?;
        live::live_metrics(&mut e, st)?;
        records_metrics(&mut e, st)?;
        http_metrics(&mut e, st)
    }
}

/// The station's metrics (viewer token).
#[utoipa::path(get, path = "/metrics", tag = "meta")]
async fn metrics(
    State(st): State<AppState>,
    who: Caller,
) -> Result<OpenMetrics, Fails<{ VIEWER | INTERNAL }>> {
    who.require(Role::Viewer)?;
    let mut registry = Registry::default();
    registry.register_collector(Box::new(Scrape(st)));
    let mut out = String::with_capacity(12 * 1024);
    prometheus_client::encoding::text::encode(&mut out, &registry)
        .map_err(|_| ApiError::Internal("the metrics could not be written".into()))?;
    Ok(OpenMetrics(
        ([(header::CONTENT_TYPE, "application/openmetrics-text; version=1.0.0; charset=utf-8")], out)
            .into_response(),
    ))
}

/// The link: up, sessions, attempts; the paced clock in `--sim`.
fn link_metrics(e: &mut DescriptorEncoder, st: &AppState, link: &crate::link::LinkStatus) -> Written {
    let up = link.state == crate::link::LinkState::Up;
    gauge(e, "station_link_up", "1 while the link to the robot is up", None, flag(up))?;
    counter(e, "station_link_sessions", "accepted handshakes", None, link.sessions)?;
    counter(e, "station_link_attempts", "connection attempts", None, link.attempts)?;
    if st.clock.is_paced() {
        let pace = st.clock.pace_stats();
        counter(
            e,
            "station_clock_held",
            "simulated seconds the paced clock (--sim) waited for a late task",
            Some(Unit::Seconds),
            pace.held_s,
        )?;
        counter(
            e,
            "station_clock_holds_expired",
            "waits of the paced clock given up after its limit (2 s of wall time with the station running)",
            None,
            pace.expired,
        )?;
        counter(
            e,
            "station_clock_stalled",
            "wall seconds in which the station was not seen running (no read of the clock for over 50 ms)",
            Some(Unit::Seconds),
            pace.stalled_s,
        )?;
        gauge(
            e,
            "station_clock",
            "simulated seconds since the station started",
            Some(Unit::Seconds),
            st.clock.now().as_secs_f64(),
        )?;
    }
    Ok(())
}

/// Frames and bytes on the tether, their errors and losses, the round trip, the commands.
fn frame_metrics(e: &mut DescriptorEncoder, link: &crate::link::LinkStatus) -> Written {
    let t = &link.total;
    counters(
        e,
        "station_link_frames",
        "good frames",
        "direction",
        &[("rx", t.frames_rx), ("tx", t.frames_tx)],
    )?;
    counters(
        e,
        "station_link_bytes",
        "bytes on the tether",
        "direction",
        &[("rx", t.bytes_rx), ("tx", t.bytes_tx)],
    )?;
    let errors = [
        ("crc", t.crc_errors),
        ("framing", t.framing_errors),
        ("decode", t.decode_errors),
        ("oversize", t.oversize),
    ];
    counters(e, "station_link_frame_errors", "frames rejected, by cause", "kind", &errors)?;
    counter(e, "station_link_frames_lost", "frames missing by sequence number", None, t.frames_lost)?;
    if let Some(rtt) = link.rtt_ms {
        gauge(e, "station_link_rtt", "latest ping round trip", Some(Unit::Seconds), rtt / 1e3)?;
    }
    let c = &link.commands;
    let results = [
        ("done", c.done),
        ("rejected", c.rejected),
        ("no_answer", c.no_answer),
        ("unfinished", c.unfinished),
        ("link_lost", c.link_lost),
        ("superseded", c.superseded),
    ];
    counters(e, "station_commands", "robot commands by final result", "result", &results)?;
    counter(e, "station_command_resends", "command frames sent again", None, c.resends)
}

/// The control loop's timing and the core: alarms, traction, the winch as the core sees it.
fn control_metrics(e: &mut DescriptorEncoder, st: &AppState) -> Written {
    let l = st.control.stats.snapshot();
    counter(e, "station_control_ticks", "control periods run", None, l.ticks)?;
    counter(
        e,
        "station_control_overruns",
        "control periods that started more than half a period late",
        None,
        l.overruns,
    )?;
    gauge(
        e,
        "station_control_step_seconds_max",
        "longest control step (core and its outputs)",
        None,
        l.max_step_us as f64 / 1e6,
    )?;
    gauge(e, "station_control_step_seconds_last", "latest control step", None, l.last_step_us as f64 / 1e6)?;
    let snap = st.control.snapshot.borrow().clone();
    gauge(e, "station_alarms_active", "active station alarms", None, snap.alarms.len() as f64)?;
    let newtons = || Some(Unit::Other("newtons".into()));
    if let Some(tr) = snap.traction {
        gauge(e, "station_traction_margin", "traction minus load", newtons(), tr.margin_n)?;
        gauge(e, "station_robot_chainage", "robot chainage", Some(Unit::Meters), tr.chainage_m)?;
    }
    if let Some(w) = snap.winch {
        gauge(e, "station_winch_payout", "tether paid out", Some(Unit::Meters), w.payout_m)?;
        gauge(e, "station_winch_tension", "winch load cell", newtons(), w.tension_n)?;
        let per_second = Some(Unit::Other("meters_per_second".into()));
        gauge(
            e,
            "station_winch_line_speed",
            "winch line speed, positive paying out",
            per_second,
            w.line_speed_m_s,
        )?;
        gauge(e, "station_winch_faults", "winch drive fault bits", None, f64::from(w.faults))?;
        if let Some(t) = snap.traction {
            gauge(
                e,
                "station_winch_slack",
                "payout beyond the robot's chainage",
                Some(Unit::Meters),
                w.payout_m - t.chainage_m,
            )?;
        }
    }
    Ok(())
}

/// The winch link's counters and the MQTT bridge's.
fn winch_and_mqtt_metrics(e: &mut DescriptorEncoder, st: &AppState) -> Written {
    use std::sync::atomic::Ordering::Relaxed;
    if let Some(ws) = &st.control.winch_stats {
        let counts = [
            ("read", ws.reads.load(Relaxed)),
            ("write", ws.writes.load(Relaxed)),
            ("error", ws.errors.load(Relaxed)),
        ];
        counters(e, "station_winch_exchanges", "Modbus exchanges with the winch drive", "kind", &counts)?;
    }
    if let Some(m) = &st.mqtt {
        gauge(
            e,
            "station_mqtt_connected",
            "1 while the SCADA's MQTT broker is connected",
            None,
            flag(m.connected.load(Relaxed)),
        )?;
        counter(
            e,
            "station_mqtt_connections",
            "connections the MQTT broker accepted",
            None,
            m.connections.load(Relaxed),
        )?;
        counter(
            e,
            "station_mqtt_published",
            "MQTT messages handed to the broker's queue",
            None,
            m.published.load(Relaxed),
        )?;
        counter(
            e,
            "station_mqtt_dropped",
            "MQTT alarm, event and state messages lost: the queue full while the broker was away",
            None,
            m.dropped.load(Relaxed),
        )?;
        counter(
            e,
            "station_mqtt_state_skipped",
            "MQTT state messages not sent while the broker was away (state is not queued)",
            None,
            m.state_skipped.load(Relaxed),
        )?;
        counter(
            e,
            "station_mqtt_oversized_dropped",
            "messages the broker queued for the station's session beyond the size it reads (it subscribes to nothing: another client used its client id), dropped with the session",
            None,
            m.oversized_dropped.load(Relaxed),
        )?;
    }
    Ok(())
}

/// The recorder and the store.
fn records_metrics(e: &mut DescriptorEncoder, st: &AppState) -> Written {
    if let Some(r) = &st.recorder {
        let h = r.health();
        counter(e, "station_recorder_messages", "MCAP messages written", None, h.written)?;
        counters(
            e,
            "station_recorder_lost_messages",
            "MCAP messages lost, by topic: queued beyond the bound (writer behind) or not written (write failed)",
            "topic",
            &h.lost_by_topic,
        )?;
        gauge(
            e,
            "station_recorder_failed",
            "1 while the recorder cannot write",
            None,
            flag(h.error.is_some()),
        )?;
    }
    if let Some(db) = &st.store {
        let h = db.health();
        let by_table = |m: &BTreeMap<String, u64>| -> Vec<(&'static str, u64)> {
            ["runs", "events", "audit", "telemetry_1hz", "recordings"]
                .iter()
                .map(|t| (*t, m.get(*t).copied().unwrap_or(0)))
                .collect()
        };
        family(
            e,
            MetricType::Gauge,
            "station_store_waiting_records",
            "Records waiting to be written to the database (it cannot be written now)",
            "table",
            &by_table(&h.waiting),
        )?;
        counters(
            e,
            "station_store_lost_records",
            "Records that could not be written to the database and were dropped",
            "table",
            &by_table(&h.lost),
        )?;
        counter(
            e,
            "station_store_write_failures",
            "Failed database write attempts (each retried)",
            None,
            h.write_failures,
        )?;
        gauge(
            e,
            "station_store_failed",
            "1 while the database cannot be written",
            None,
            flag(h.error.is_some()),
        )?;
    }
    Ok(())
}

/// HTTP requests by route, connections, and lost log lines.
fn http_metrics(e: &mut DescriptorEncoder, st: &AppState) -> Written {
    let by = st.http.by_route.lock().expect("metrics").clone();
    let labels: Vec<_> = by
        .keys()
        .map(|(r, m, s)| [("route", r.clone()), ("method", m.clone()), ("status", s.to_string())])
        .collect();
    let mut m = e.encode_descriptor(
        "station_http_requests",
        "HTTP requests by route, method and status",
        None,
        MetricType::Counter,
    )?;
    for (l, (n, _)) in labels.iter().zip(by.values()) {
        ConstCounter::new(*n).encode(m.encode_family(l)?)?;
    }
    let mut m = e.encode_descriptor(
        "station_http_request",
        "time spent answering, by route, method and status",
        Some(&Unit::Seconds),
        MetricType::Counter,
    )?;
    for (l, (_, secs)) in labels.iter().zip(by.values()) {
        ConstCounter::new(*secs).encode(m.encode_family(l)?)?;
    }
    let c = &st.http.connections;
    let load = |a: &std::sync::atomic::AtomicU64| a.load(std::sync::atomic::Ordering::Relaxed);
    let kinds = [
        ("accepted", load(&c.accepted)),
        ("refused_peer", load(&c.refused_peer)),
        ("refused_total", load(&c.refused_total)),
        ("overflow", load(&c.overflow)),
        ("evicted", load(&c.evicted)),
    ];
    counters(
        e,
        "station_http_connections",
        "HTTP connections: accepted, closed at once for the per-address or the total cap (the overflow full too), taken beyond the caps on probation for an operator (overflow), or closed to make room (evicted)",
        "kind",
        &kinds,
    )?;
    counter(
        e,
        "station_log_lines_lost",
        "log lines that could not be written (standard error closed or failing); the station goes on",
        None,
        crate::logging::lost_lines(),
    )
}

pub(super) fn router() -> OpenApiRouter<AppState> {
    OpenApiRouter::new().routes(routes!(metrics))
}
