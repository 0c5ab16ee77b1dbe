//! `GET /api/v1/metrics`: Prometheus text exposition (format 0.0.4) of the link, the control
//! loop, the recorder and the HTTP side; and the request counter and client key behind it.

use super::auth::{Caller, Role};
use super::{ApiError, AppState};
use axum::extract::{MatchedPath, Request, State};
use axum::http::header;
use axum::middleware::Next;
use axum::response::{IntoResponse, Response};
use std::collections::BTreeMap;
use std::fmt::Write;
use std::sync::{Arc, Mutex};
use utoipa_axum::router::OpenApiRouter;
use utoipa_axum::routes;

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

fn metric(out: &mut String, name: &str, kind: &str, help: &str, samples: &[(String, f64)]) {
    let _ = writeln!(out, "# HELP {name} {help}");
    let _ = writeln!(out, "# TYPE {name} {kind}");
    for (labels, v) in samples {
        if labels.is_empty() {
            let _ = writeln!(out, "{name} {v}");
        } else {
            let _ = writeln!(out, "{name}{{{labels}}} {v}");
        }
    }
}

fn one(v: f64) -> Vec<(String, f64)> {
    vec![(String::new(), v)]
}

/// Prometheus label values escape `\`, `"` and newlines.
fn esc(s: &str) -> String {
    s.replace('\\', "\\\\").replace('"', "\\\"").replace('\n', "\\n")
}

/// The station's metrics (viewer token).
#[utoipa::path(get, path = "/metrics", tag = "meta",
    responses((status = 200, description = "Prometheus text format", content_type = "text/plain"),
        (status = 401, body = super::ErrorBody)))]
async fn metrics(State(st): State<AppState>, who: Caller) -> Result<Response, ApiError> {
    who.require(Role::Viewer)?;
    let mut out = String::with_capacity(8 * 1024);
    let link = st.link.status.borrow().clone();
    link_metrics(&mut out, &st, &link);
    frame_metrics(&mut out, &link);
    control_metrics(&mut out, &st);
    winch_and_mqtt_metrics(&mut out, &st);
    records_metrics(&mut out, &st);
    http_metrics(&mut out, &st);
    Ok(([(header::CONTENT_TYPE, "text/plain; version=0.0.4; charset=utf-8")], out).into_response())
}

/// The link: up, sessions, attempts; the paced clock in `--sim`.
fn link_metrics(out: &mut String, st: &AppState, link: &crate::link::LinkStatus) {
    let up = link.state == crate::link::LinkState::Up;
    metric(
        out,
        "station_link_up",
        "gauge",
        "1 while the link to the robot is up",
        &one(f64::from(u8::from(up))),
    );
    metric(out, "station_link_sessions_total", "counter", "accepted handshakes", &one(link.sessions as f64));
    metric(out, "station_link_attempts_total", "counter", "connection attempts", &one(link.attempts as f64));
    if st.clock.is_paced() {
        let pace = st.clock.pace_stats();
        metric(
            out,
            "station_clock_held_seconds_total",
            "counter",
            "simulated seconds the paced clock (--sim) waited for a late task",
            &one(pace.held_s),
        );
        metric(
            out,
            "station_clock_holds_expired_total",
            "counter",
            "waits of the paced clock given up after its limit (2 s of wall time with the station running)",
            &one(pace.expired as f64),
        );
        metric(
            out,
            "station_clock_stalled_seconds_total",
            "counter",
            "wall seconds in which the station was not seen running (no read of the clock for over 50 ms)",
            &one(pace.stalled_s),
        );
        metric(
            out,
            "station_clock_seconds",
            "gauge",
            "simulated seconds since the station started",
            &one(st.clock.now().as_secs_f64()),
        );
    }
}

/// Frames and bytes on the tether, their errors and losses, the round trip, the commands.
fn frame_metrics(out: &mut String, link: &crate::link::LinkStatus) {
    let t = &link.total;
    let frames = vec![
        ("direction=\"rx\"".to_owned(), t.frames_rx as f64),
        ("direction=\"tx\"".to_owned(), t.frames_tx as f64),
    ];
    metric(out, "station_link_frames_total", "counter", "good frames", &frames);
    let bytes = vec![
        ("direction=\"rx\"".to_owned(), t.bytes_rx as f64),
        ("direction=\"tx\"".to_owned(), t.bytes_tx as f64),
    ];
    metric(out, "station_link_bytes_total", "counter", "bytes on the tether", &bytes);
    let errors = vec![
        ("kind=\"crc\"".to_owned(), t.crc_errors as f64),
        ("kind=\"framing\"".to_owned(), t.framing_errors as f64),
        ("kind=\"decode\"".to_owned(), t.decode_errors as f64),
        ("kind=\"oversize\"".to_owned(), t.oversize as f64),
    ];
    metric(out, "station_link_frame_errors_total", "counter", "frames rejected, by cause", &errors);
    metric(
        out,
        "station_link_frames_lost_total",
        "counter",
        "frames missing by sequence number",
        &one(t.frames_lost as f64),
    );
    if let Some(rtt) = link.rtt_ms {
        metric(out, "station_link_rtt_seconds", "gauge", "latest ping round trip", &one(rtt / 1e3));
    }
    let c = &link.commands;
    let cmds = vec![
        ("result=\"done\"".to_owned(), c.done as f64),
        ("result=\"rejected\"".to_owned(), c.rejected as f64),
        ("result=\"no_answer\"".to_owned(), c.no_answer as f64),
        ("result=\"unfinished\"".to_owned(), c.unfinished as f64),
        ("result=\"link_lost\"".to_owned(), c.link_lost as f64),
        ("result=\"superseded\"".to_owned(), c.superseded as f64),
    ];
    metric(out, "station_commands_total", "counter", "robot commands by final result", &cmds);
    metric(
        out,
        "station_command_resends_total",
        "counter",
        "command frames sent again",
        &one(c.resends as f64),
    );
}

/// The control loop's timing and the core: alarms, traction, the winch as the core sees it.
fn control_metrics(out: &mut String, st: &AppState) {
    let l = st.control.stats.snapshot();
    metric(out, "station_control_ticks_total", "counter", "control periods run", &one(l.ticks as f64));
    metric(
        out,
        "station_control_overruns_total",
        "counter",
        "control periods that started more than half a period late",
        &one(l.overruns as f64),
    );
    metric(
        out,
        "station_control_step_seconds_max",
        "gauge",
        "longest control step (core and its outputs)",
        &one(l.max_step_us as f64 / 1e6),
    );
    metric(
        out,
        "station_control_step_seconds_last",
        "gauge",
        "latest control step",
        &one(l.last_step_us as f64 / 1e6),
    );
    let snap = st.control.snapshot.borrow().clone();
    metric(out, "station_alarms_active", "gauge", "active station alarms", &one(snap.alarms.len() as f64));
    if let Some(tr) = snap.traction {
        metric(out, "station_traction_margin_newtons", "gauge", "traction minus load", &one(tr.margin_n));
        metric(out, "station_robot_chainage_meters", "gauge", "robot chainage", &one(tr.chainage_m));
    }
    if let Some(w) = snap.winch {
        metric(out, "station_winch_payout_meters", "gauge", "tether paid out", &one(w.payout_m));
        metric(out, "station_winch_tension_newtons", "gauge", "winch load cell", &one(w.tension_n));
        metric(
            out,
            "station_winch_line_speed_meters_per_second",
            "gauge",
            "winch line speed, positive paying out",
            &one(w.line_speed_m_s),
        );
        metric(out, "station_winch_faults", "gauge", "winch drive fault bits", &one(f64::from(w.faults)));
        if let Some(t) = snap.traction {
            metric(
                out,
                "station_winch_slack_meters",
                "gauge",
                "payout beyond the robot's chainage",
                &one(w.payout_m - t.chainage_m),
            );
        }
    }
}

/// The winch link's counters and the MQTT bridge's.
fn winch_and_mqtt_metrics(out: &mut String, st: &AppState) {
    if let Some(ws) = &st.control.winch_stats {
        use std::sync::atomic::Ordering::Relaxed;
        let counts = [
            ("kind=\"read\"".to_owned(), ws.reads.load(Relaxed) as f64),
            ("kind=\"write\"".to_owned(), ws.writes.load(Relaxed) as f64),
            ("kind=\"error\"".to_owned(), ws.errors.load(Relaxed) as f64),
        ];
        metric(
            out,
            "station_winch_exchanges_total",
            "counter",
            "Modbus exchanges with the winch drive",
            &counts,
        );
    }
    if let Some(m) = &st.mqtt {
        use std::sync::atomic::Ordering::Relaxed;
        metric(
            out,
            "station_mqtt_connected",
            "gauge",
            "1 while the SCADA's MQTT broker is connected",
            &one(f64::from(u8::from(m.connected.load(Relaxed)))),
        );
        metric(
            out,
            "station_mqtt_connections_total",
            "counter",
            "connections the MQTT broker accepted",
            &one(m.connections.load(Relaxed) as f64),
        );
        metric(
            out,
            "station_mqtt_published_total",
            "counter",
            "MQTT messages handed to the broker's queue",
            &one(m.published.load(Relaxed) as f64),
        );
        metric(
            out,
            "station_mqtt_dropped_total",
            "counter",
            "MQTT alarm, event and state messages lost: the queue full while the broker was away",
            &one(m.dropped.load(Relaxed) as f64),
        );
        metric(
            out,
            "station_mqtt_state_skipped_total",
            "counter",
            "MQTT state messages not sent while the broker was away (state is not queued)",
            &one(m.state_skipped.load(Relaxed) as f64),
        );
        metric(
            out,
            "station_mqtt_oversized_dropped_total",
            "counter",
            "messages the broker queued for the station's session beyond the size it reads (it subscribes to nothing: another client used its client id), dropped with the session",
            &one(m.oversized_dropped.load(Relaxed) as f64),
        );
    }
}

/// The recorder and the store.
fn records_metrics(out: &mut String, st: &AppState) {
    if let Some(r) = &st.recorder {
        let h = r.health();
        metric(
            out,
            "station_recorder_messages_total",
            "counter",
            "MCAP messages written",
            &one(h.written as f64),
        );
        let lost: Vec<(String, f64)> =
            h.lost_by_topic.iter().map(|(t, n)| (format!("topic=\"{t}\""), *n as f64)).collect();
        metric(
            out,
            "station_recorder_lost_messages_total",
            "counter",
            "MCAP messages lost, by topic: queued beyond the bound (writer behind) or not written (write failed)",
            &lost,
        );
        metric(
            out,
            "station_recorder_failed",
            "gauge",
            "1 while the recorder cannot write",
            &one(f64::from(u8::from(h.error.is_some()))),
        );
    }
    if let Some(db) = &st.store {
        let h = db.health();
        let by_table = |m: &std::collections::BTreeMap<String, u64>| -> Vec<(String, f64)> {
            ["runs", "events", "audit", "telemetry_1hz", "recordings"]
                .iter()
                .map(|t| (format!("table=\"{t}\""), m.get(*t).copied().unwrap_or(0) as f64))
                .collect()
        };
        metric(
            out,
            "station_store_waiting_records",
            "gauge",
            "Records waiting to be written to the database (it cannot be written now)",
            &by_table(&h.waiting),
        );
        metric(
            out,
            "station_store_lost_records_total",
            "counter",
            "Records that could not be written to the database and were dropped",
            &by_table(&h.lost),
        );
        metric(
            out,
            "station_store_write_failures_total",
            "counter",
            "Failed database write attempts (each retried)",
            &one(h.write_failures as f64),
        );
        metric(
            out,
            "station_store_failed",
            "gauge",
            "1 while the database cannot be written",
            &one(f64::from(u8::from(h.error.is_some()))),
        );
    }
}

/// HTTP requests by route, connections, and lost log lines.
fn http_metrics(out: &mut String, st: &AppState) {
    let by = st.http.by_route.lock().expect("metrics").clone();
    let reqs: Vec<_> = by
        .iter()
        .map(|((r, m, s), (n, _))| (format!("route=\"{}\",method=\"{m}\",status=\"{s}\"", esc(r)), *n as f64))
        .collect();
    metric(out, "station_http_requests_total", "counter", "HTTP requests by route, method and status", &reqs);
    let secs: Vec<_> = by
        .iter()
        .map(|((r, m, s), (_, t))| (format!("route=\"{}\",method=\"{m}\",status=\"{s}\"", esc(r)), *t))
        .collect();
    metric(
        out,
        "station_http_request_seconds_total",
        "counter",
        "time spent answering, by route, method and status",
        &secs,
    );
    let c = &st.http.connections;
    let load = |a: &std::sync::atomic::AtomicU64| a.load(std::sync::atomic::Ordering::Relaxed) as f64;
    metric(
        out,
        "station_http_connections_total",
        "counter",
        "HTTP connections: accepted, closed at once for the per-address or the total cap (the overflow full too), or taken beyond the caps on probation for an operator (overflow)",
        &[
            ("kind=\"accepted\"".to_owned(), load(&c.accepted)),
            ("kind=\"refused_peer\"".to_owned(), load(&c.refused_peer)),
            ("kind=\"refused_total\"".to_owned(), load(&c.refused_total)),
            ("kind=\"overflow\"".to_owned(), load(&c.overflow)),
            ("kind=\"evicted\"".to_owned(), load(&c.evicted)),
        ],
    );
    metric(
        out,
        "station_log_lines_lost_total",
        "counter",
        "log lines that could not be written (standard error closed or failing); the station goes on",
        &one(crate::logging::lost_lines() as f64),
    );
}

pub(super) fn router() -> OpenApiRouter<AppState> {
    OpenApiRouter::new().routes(routes!(metrics))
}
