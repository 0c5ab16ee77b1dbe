//! `GET /api/v1/ws`: a WebSocket streaming telemetry (rate-limited per client, default 10 Hz,
//! `?rate_hz=` 1–50), alarms, mission progress and lease changes, as JSON text messages with a
//! `type`. Browsers cannot set headers on a WebSocket, so the token comes in the query
//! (`?token=`) or as the subprotocol `bearer.<token>`.
//!
//! Every client has its own task reading the station's `watch` channels: a client that does
//! not read only delays itself. When it falls behind, it is told how many ticks it missed;
//! nobody else, and never the control loop, waits for it. A sample's JSON and a control
//! state's are made once, by the first client that sends them, and shared by the others
//! ([`WsShared`]): each client adds only its own few bytes.

use super::answer::{Fails, INPUT, Upgrade, VIEWER};
use super::auth::Role;
use super::{ApiError, AppState};
use crate::views::{
    AlarmJson, ControlJson, ControlMessage, EventJson, LeaseJson, TelemetryJson, WinchJson, WsMessage, at,
};
use axum::extract::State;
use axum::extract::ws::{Message, WebSocket, WebSocketUpgrade};
use axum::http::HeaderMap;
use serde::Deserialize;
use std::sync::{Arc, Mutex};
use std::time::Duration;
use utoipa_axum::{router::OpenApiRouter, routes};

/// What every WebSocket client shares: the latest sample's JSON and the latest control
/// state's message, each under the key it was made for (the sample's count, the control
/// task's publication).
#[derive(Default)]
pub struct WsShared {
    telemetry: Mutex<Option<(u64, Arc<str>)>>,
    control: Mutex<Option<(u64, Arc<str>)>>,
}

impl WsShared {
    /// The text under `key` in `slot`, made by `make` if it is not there yet.
    fn get(slot: &Mutex<Option<(u64, Arc<str>)>>, key: u64, make: impl FnOnce() -> String) -> Arc<str> {
        let mut held = slot.lock().expect("the WebSocket's shared messages");
        match &*held {
            Some((k, text)) if *k == key => text.clone(),
            _ => {
                let text: Arc<str> = make().into();
                *held = Some((key, text.clone()));
                text
            }
        }
    }
}

/// A message to send: made for this client, or text shared with the others.
enum Out {
    Msg(Box<WsMessage>),
    Text(String),
    Shared(Arc<str>),
}

impl From<WsMessage> for Out {
    fn from(m: WsMessage) -> Out {
        Out::Msg(Box::new(m))
    }
}

/// `{"type": "telemetry", …}` around a sample's JSON, as `WsMessage::Telemetry` serialises.
fn telemetry_message(skipped: u64, received_at_ms: i64, telemetry: &str) -> String {
    format!(
        r#"{{"type":"telemetry","skipped":{skipped},"received_at_ms":{received_at_ms},"telemetry":{telemetry}}}"#
    )
}

/// How a WebSocket client authenticates and how fast it wants telemetry.
#[derive(Deserialize, utoipa::IntoParams)]
#[into_params(parameter_in = Query)]
struct WsQuery {
    /// The bearer token (or send the subprotocol `bearer.<token>`).
    token: Option<String>,
    /// Telemetry messages per second, 1–50 (default 10).
    #[param(minimum = 1.0, maximum = 50.0)]
    rate_hz: Option<f64>,
}

/// The subprotocol prefix carrying a token.
const BEARER_PROTOCOL: &str = "bearer.";

/// The live stream: JSON text messages with a `type` ([`WsMessage`], a schema per kind in
/// `components`): `telemetry` (at `rate_hz`, when a new sample came), `control` (the core's
/// state, at most once per telemetry tick), `link` (link state, statistics and the
/// telemetry's age, twice a second), `alarms` (as raised and cleared), `events` (the log's
/// events as they happen; the latest 100 at connection), `coverage` (the run's metres whose
/// cleaned share changed, once a second), `lease` (at connection and on change), `missed`
/// (the client fell behind) (viewer).
///
/// A client sends `{"type": "hold", "hold_s": 1}` while its drive (or hand-set winch line
/// speed) button is held: each renews that motion by hand for `hold_s` (default 1, 0.1–10;
/// operator). When a socket that sent one closes, its client's motion by hand ends at once.
///
/// `{"type": "estop"}` is the emergency stop on the open socket (operator), answered
/// `{"type": "estop", "result": "done"}` or `{"type": "estop", "error": "…"}`: the console
/// sends it beside `POST /estop`, so a stop needs no new connection.
///
/// A token has at most 32 WebSockets open; viewers' WebSockets and operators' have their own
/// shares of the station's connections (503 `capacity` beyond them).
#[utoipa::path(get, path = "/ws", tag = "status", params(WsQuery), security(()))]
async fn upgrade(
    State(st): State<AppState>,
    super::error::ApiQuery(q): super::error::ApiQuery<WsQuery>,
    headers: HeaderMap,
    slot: Option<axum::Extension<super::serve::ConnSlot>>,
    ws: Result<WebSocketUpgrade, axum::extract::ws::rejection::WebSocketUpgradeRejection>,
) -> Result<Upgrade, Fails<{ VIEWER | INPUT }>> {
    // The token and the query first, so a plain GET learns what is wrong with it.
    let ((rate, who), protocol) = check(&st, &q, &headers)?;
    let ws = ws.map_err(|e| ApiError::BadValue {
        field: "upgrade".into(),
        expected: format!("a WebSocket upgrade (GET with Connection: upgrade and Upgrade: websocket): {e}"),
    })?;
    // The socket's place is its token's and its role's, not its address's (every client is
    // 127.0.0.1 behind a same-host proxy): viewers cannot take an operator's places.
    let place = match slot {
        Some(axum::Extension(s)) => Some(s.websocket(&who.name, who.role).map_err(ApiError::Capacity)?),
        None => None,
    };
    let ws = match protocol {
        Some(p) => ws.protocols([p]),
        None => ws,
    };
    Ok(Upgrade(ws.on_upgrade(move |socket| async move {
        let _place = place;
        client(socket, st, rate, who).await
    })))
}

/// The caller's token (query or subprotocol) and the rate asked for.
fn check(
    st: &AppState,
    q: &WsQuery,
    headers: &HeaderMap,
) -> Result<((f64, super::auth::Caller), Option<String>), ApiError> {
    let from_protocol = headers.get("sec-websocket-protocol").and_then(|v| v.to_str().ok()).and_then(|v| {
        v.split(',').map(str::trim).find_map(|p| p.strip_prefix(BEARER_PROTOCOL)).map(str::to_owned)
    });
    let protocol = from_protocol.as_ref().map(|t| format!("{BEARER_PROTOCOL}{t}"));
    let token = q.token.clone().or(from_protocol).ok_or(ApiError::Unauthorized)?;
    let who = st.tokens.check(&token).ok_or(ApiError::Unauthorized)?;
    who.require(Role::Viewer)?;
    let rate = q.rate_hz.unwrap_or(10.0);
    if !(1.0..=50.0).contains(&rate) {
        return Err(ApiError::OutOfRange { field: "rate_hz".into(), value: rate, min: 1.0, max: 50.0 });
    }
    Ok(((rate, who), protocol))
}

/// What a client may send.
#[derive(Deserialize)]
#[serde(tag = "type", rename_all = "snake_case", deny_unknown_fields)]
enum ClientMessage {
    /// Renew the client's motion by hand.
    Hold {
        /// s, 0.1–10 (default 1).
        hold_s: Option<f64>,
    },
    /// Emergency stop, as `POST /estop` (operator): on a socket already open, so it needs no
    /// new connection when the station's connections are all taken.
    Estop,
}

async fn client(socket: WebSocket, st: AppState, rate_hz: f64, who: super::auth::Caller) {
    let mut held = false;
    stream(socket, &st, rate_hz, &who, &mut held).await;
    // The console went away (closed, crashed, its network gone): its motion by hand ends now,
    // not when the hold runs out.
    if held {
        st.control.operator(crate::control::Operator::EndHand { client: who.name.clone() }).await;
    }
}

async fn stream(
    mut socket: WebSocket,
    st: &AppState,
    rate_hz: f64,
    who: &super::auth::Caller,
    held: &mut bool,
) {
    let mut telemetry = st.link.telemetry.clone();
    let mut snapshot = st.control.snapshot.clone();
    let mut alarms = st.control.alarms.clone();
    let mut events = st.control.events.clone();
    let mut coverage = st.control.coverage.clone();
    let mut coverage_seen = coverage.borrow_and_update().total;
    let period = Duration::from_secs_f64(1.0 / rate_hz);
    let mut tick = tokio::time::interval(period);
    tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
    let mut feed = Feed {
        period,
        // The sample already there is the first one sent, with nothing skipped before it.
        last_count: telemetry.borrow_and_update().map_or(0, |s| s.count.saturating_sub(1)),
        last_tick: tokio::time::Instant::now(),
        last_link: None,
        lease: None,
        alarms_seen: alarms.borrow_and_update().total,
        events_seen: 0,
        backlog: None,
    };
    {
        // The latest events go with the first tick, after the lease.
        let log = events.borrow_and_update();
        feed.backlog = Some(log.recent.iter().map(EventJson::from).collect());
        feed.events_seen = log.total;
    }
    snapshot.mark_changed();
    loop {
        let mut out = Vec::new();
        tokio::select! {
            _ = st.shutdown.cancelled() => {
                let _ = socket.send(Message::Close(None)).await;
                return;
            }
            _ = tick.tick() => feed.tick(st, &mut telemetry, &mut snapshot, &mut out),
            Ok(()) = alarms.changed() => {
                let log = alarms.borrow_and_update();
                let new: Vec<_> = log.since(feed.alarms_seen).map(AlarmJson::from).collect();
                feed.alarms_seen = log.total;
                drop(log);
                if !new.is_empty() {
                    out.push(Some(WsMessage::Alarms { alarms: new }.into()));
                }
            }
            Ok(()) = events.changed() => {
                let log = events.borrow_and_update();
                let new: Vec<_> = log.since(feed.events_seen).map(EventJson::from).collect();
                feed.events_seen = log.total;
                drop(log);
                if !new.is_empty() {
                    out.push(Some(WsMessage::Events { events: new }.into()));
                }
            }
            Ok(()) = coverage.changed() => {
                let feed = coverage.borrow_and_update();
                out.extend(feed.since(coverage_seen).cloned().map(|n| Some(WsMessage::Coverage(n).into())));
                coverage_seen = feed.total;
            }
            incoming = socket.recv() => match incoming {
                None | Some(Err(_)) | Some(Ok(Message::Close(_))) => return,
                Some(Ok(Message::Text(t))) => out.push(answer(st, who, held, &t).await.map(Out::from)),
                Some(Ok(_)) => continue,
            },
        };
        for msg in out.into_iter().flatten() {
            if send(&mut socket, st, msg).await.is_err() {
                return;
            }
        }
    }
}

/// What one client has been sent.
struct Feed {
    period: Duration,
    last_count: u64,
    last_tick: tokio::time::Instant,
    last_link: Option<tokio::time::Instant>,
    /// `None` first, so the lease is told at once, whoever holds it.
    lease: Option<Option<super::auth::LeaseGrant>>,
    alarms_seen: u64,
    events_seen: u64,
    /// The latest events at connection, until the first tick sends them.
    backlog: Option<Vec<EventJson>>,
}

impl Feed {
    /// A tick: ticks missed, the lease if it changed, a new telemetry sample, the core's state
    /// (at most once a tick, however often it changes), and the link's state and the sample's
    /// age twice a second.
    fn tick(
        &mut self,
        st: &AppState,
        telemetry: &mut tokio::sync::watch::Receiver<Option<crate::link::TelemetrySample>>,
        snapshot: &mut tokio::sync::watch::Receiver<crate::control::Snapshot>,
        out: &mut Vec<Option<Out>>,
    ) {
        let now = tokio::time::Instant::now();
        let late = now.duration_since(self.last_tick);
        self.last_tick = now;
        if late > self.period * 3 {
            let missed = (late.as_secs_f64() / self.period.as_secs_f64()) as u64 - 1;
            out.push(Some(WsMessage::Missed { ticks: missed }.into()));
        }
        let l = st.lease.get();
        if self.lease.as_ref() != Some(&l) {
            out.push(Some(WsMessage::Lease { lease: l.as_ref().map(LeaseJson::from) }.into()));
            self.lease = Some(l);
        }
        if let Some(events) = self.backlog.take().filter(|e| !e.is_empty()) {
            out.push(Some(WsMessage::Events { events }.into()));
        }
        let sample = *telemetry.borrow_and_update();
        let fresh = sample.filter(|s| s.count > self.last_count);
        let changed = snapshot.has_changed().unwrap_or(false);
        // So a client sees a stale link or stale telemetry without asking. (A tick's jitter
        // must not halve the rate at 2 Hz.)
        let link_due =
            self.last_link.is_none_or(|t| now.duration_since(t) + Duration::from_millis(25) >= LINK_EVERY);
        if fresh.is_none() && !changed && !link_due {
            return;
        }
        // The messages due: the sample's and the control state's JSON shared with every
        // client; the link's, of this instant, this client's own.
        if let Some(s) = fresh {
            let skipped = s.count - self.last_count - 1;
            self.last_count = s.count;
            let json = WsShared::get(&st.ws.telemetry, s.count, || {
                serde_json::to_string(&TelemetryJson::from(&s.telemetry)).expect("JSON")
            });
            out.push(Some(Out::Text(telemetry_message(skipped, st.timeline.ms_at(s.received), &json))));
        }
        if changed {
            // (Seen, and the guard dropped at once: a reader holding it would hold up the
            // control task's next publication.)
            snapshot.mark_unchanged();
            let key = st.control.snapshot_seq.load(std::sync::atomic::Ordering::Acquire);
            let json = WsShared::get(&st.ws.control, key, || {
                let snap = snapshot.borrow().clone();
                let m = ControlMessage {
                    control: ControlJson::from(&snap),
                    winch: WinchJson::from_snapshot(&snap),
                };
                serde_json::to_string(&WsMessage::Control(m)).expect("JSON")
            });
            out.push(Some(Out::Shared(json)));
        }
        if link_due {
            self.last_link = Some(now);
            let clock_now = st.clock.now();
            let status = st.link.status.borrow().clone();
            out.push(Some(
                WsMessage::Link {
                    station_time_s: at(clock_now.as_secs_f64(), 1e-3),
                    at_ms: st.timeline.ms_at(clock_now),
                    telemetry_age_ms: sample
                        .map(|s| at(clock_now.saturating_sub(s.received).as_secs_f64() * 1e3, 0.1)),
                    link: (&status).into(),
                }
                .into(),
            ));
        }
    }
}

/// The answer to a client's message (`null`: none): a hold renews this client's motion by
/// hand; an e-stop goes through the control core, audited.
async fn answer(st: &AppState, who: &super::auth::Caller, held: &mut bool, text: &str) -> Option<WsMessage> {
    match serde_json::from_str::<ClientMessage>(text) {
        Ok(ClientMessage::Hold { hold_s }) => {
            let hold = who.require(Role::Operator).and_then(|()| super::control::hold_of(who, hold_s));
            match hold {
                Ok(h) => {
                    *held = true;
                    st.control.operator(crate::control::Operator::Renew(h)).await;
                    None
                }
                Err(e) => Some(WsMessage::Error { error: e.to_string() }),
            }
        }
        Ok(ClientMessage::Estop) => {
            let r = match who.require(Role::Operator) {
                Ok(()) => super::handlers::through_core(st, crate::control::Operator::EmergencyStop).await,
                Err(e) => Err(e),
            };
            let outcome = match &r {
                Ok(_) => "accepted".to_owned(),
                Err(e) => format!("refused: {e}"),
            };
            super::handlers::audit(
                st,
                &who.name,
                "emergency_stop",
                "{\"via\":\"websocket\"}".into(),
                &outcome,
            );
            Some(match r {
                Ok(o) => WsMessage::Estop { result: Some(o.result.to_string()), error: None },
                Err(e) => WsMessage::Estop { result: None, error: Some(e.to_string()) },
            })
        }
        Err(e) => Some(WsMessage::Error { error: format!("unknown message: {e}") }),
    }
}

/// How often the link's state is sent.
const LINK_EVERY: Duration = Duration::from_millis(500);

/// Send one message; a send blocked by a client that does not read ends at shutdown.
async fn send(socket: &mut WebSocket, st: &AppState, m: Out) -> Result<(), ()> {
    let text = match m {
        Out::Msg(m) => serde_json::to_string(&*m).expect("a WebSocket message serialises"),
        Out::Text(t) => t,
        Out::Shared(t) => t.to_string(),
    };
    tokio::select! {
        r = socket.send(Message::Text(text.into())) => r.map_err(|_| ()),
        _ = st.shutdown.cancelled() => Err(()),
    }
}

/// `GET /ws`.
pub fn router() -> OpenApiRouter<AppState> {
    OpenApiRouter::new().routes(routes!(upgrade))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_shared_telemetry_message_is_what_the_message_type_serialises() {
        let t =
            protocol::Telemetry { odometry_m: 12.5, speed_m_s: -0.05, arm_rpm: 20.0, ..Default::default() };
        let typed = WsMessage::Telemetry {
            skipped: 3,
            received_at_ms: 1_797_000_000_123,
            telemetry: TelemetryJson::from(&t),
        };
        let shared = serde_json::to_string(&TelemetryJson::from(&t)).unwrap();
        assert_eq!(telemetry_message(3, 1_797_000_000_123, &shared), serde_json::to_string(&typed).unwrap());
    }

    #[test]
    fn a_shared_text_is_made_once_per_key() {
        let s = WsShared::default();
        let mut made = 0;
        for key in [1, 1, 1, 2, 2] {
            WsShared::get(&s.telemetry, key, || {
                made += 1;
                format!("{key}")
            });
        }
        assert_eq!(made, 2);
        assert_eq!(&*WsShared::get(&s.telemetry, 2, || unreachable!()), "2");
    }
}
