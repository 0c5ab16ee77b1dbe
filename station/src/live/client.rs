//! One Foxglove client: the upgrade (subprotocol `foxglove.websocket.v1`), `serverInfo` and
//! `advertise`, its subscriptions, and its messages from the hub's queue. Anything else it
//! sends (publishing, services, parameters) is refused with a status: the server is read-only.

use super::{CLIENT_QUEUE, Clients, Live, SUBPROTOCOL, Slot, channels, topic_of};
use axum::extract::State;
use axum::extract::ws::{Message, WebSocket, WebSocketUpgrade};
use axum::response::IntoResponse;
use serde::Deserialize;
use std::sync::atomic::Ordering::Relaxed;
use tokio::sync::mpsc;
use tokio_util::sync::CancellationToken;

/// What the live server's connections share.
#[derive(Clone)]
struct Served {
    live: Live,
    name: String,
    session: String,
    shutdown: CancellationToken,
}

/// The live server's routes: the WebSocket at `/`.
pub fn router(live: Live, station_id: &str, session: String, shutdown: CancellationToken) -> axum::Router {
    let served = Served { live, name: format!("ipcr station {station_id}"), session, shutdown };
    axum::Router::new().route("/", axum::routing::get(upgrade)).with_state(served)
}

async fn upgrade(State(s): State<Served>, ws: WebSocketUpgrade) -> axum::response::Response {
    let ws = ws.protocols([SUBPROTOCOL]);
    if ws.selected_protocol().is_none() {
        let why = format!(
            "this is the Foxglove WebSocket protocol: a client asks for the subprotocol {SUBPROTOCOL}"
        );
        return (axum::http::StatusCode::BAD_REQUEST, why).into_response();
    }
    ws.on_upgrade(move |socket| client(socket, s)).into_response()
}

/// What a client may send.
#[derive(Deserialize)]
#[serde(tag = "op", rename_all = "camelCase")]
enum ClientOp {
    Subscribe {
        subscriptions: Vec<Subscription>,
    },
    Unsubscribe {
        #[serde(rename = "subscriptionIds")]
        subscription_ids: Vec<u32>,
    },
}

#[derive(Deserialize)]
struct Subscription {
    id: u32,
    #[serde(rename = "channelId")]
    channel_id: u64,
}

/// A status message (level 0 info, 1 warning, 2 error).
fn status(level: u8, message: &str) -> Message {
    Message::Text(serde_json::json!({"op": "status", "level": level, "message": message}).to_string().into())
}

async fn client(mut socket: WebSocket, s: Served) {
    let clients = s.live.clients.clone();
    let (tx, mut rx) = mpsc::channel::<Vec<u8>>(CLIENT_QUEUE);
    let gone = CancellationToken::new();
    let id = clients.next_id.fetch_add(1, Relaxed) + 1;
    clients.slots.lock().expect("live clients").push(Slot {
        id,
        subs: Default::default(),
        tx,
        gone: gone.clone(),
    });
    let stats = s.live.stats.clone();
    stats.clients.fetch_add(1, Relaxed);
    stats.connections.fetch_add(1, Relaxed);
    tracing::info!("Foxglove client {id} connected");
    let info = serde_json::json!({
        "op": "serverInfo",
        "name": s.name,
        "capabilities": [],
        "supportedEncodings": [],
        "metadata": {},
        "sessionId": s.session,
    });
    let advertise = serde_json::json!({"op": "advertise", "channels": channels()});
    let mut open = true;
    for m in [info, advertise] {
        open &= socket.send(Message::Text(m.to_string().into())).await.is_ok();
    }
    while open {
        open = tokio::select! {
            _ = s.shutdown.cancelled() => false,
            _ = gone.cancelled() => {
                // (It does not read: this may never arrive.)
                let _ = tokio::time::timeout(std::time::Duration::from_millis(100), socket.send(status(2, "dropped: too slow, messages waited unread"))).await;
                false
            }
            m = rx.recv() => match m {
                // A send blocked by a client that does not read ends when the hub drops it.
                Some(bytes) => tokio::select! {
                    r = socket.send(Message::Binary(bytes.into())) => r.is_ok(),
                    _ = gone.cancelled() => false,
                    _ = s.shutdown.cancelled() => false,
                },
                None => false,
            },
            incoming = socket.recv() => match incoming {
                None | Some(Err(_)) | Some(Ok(Message::Close(_))) => false,
                Some(Ok(Message::Text(t))) => match op(&clients, id, &t) {
                    Ok(()) => true,
                    Err(why) => socket.send(status(1, &why)).await.is_ok(),
                },
                Some(Ok(Message::Binary(b))) => {
                    let why = match b.first() {
                        Some(1) => "client publishing is not supported: this server is read-only",
                        Some(2) => "service calls are not supported: this server is read-only",
                        _ => "not a message of the protocol's: this server is read-only",
                    };
                    socket.send(status(1, why)).await.is_ok()
                }
                Some(Ok(_)) => true,
            },
        };
    }
    let mut slots = clients.slots.lock().expect("live clients");
    slots.retain(|x| x.id != id);
    clients.recount(&slots);
    drop(slots);
    stats.clients.fetch_sub(1, Relaxed);
    tracing::info!("Foxglove client {id} disconnected");
}

/// A client's subscribe or unsubscribe, applied; anything else refused in words.
fn op(clients: &Clients, id: u64, text: &str) -> Result<(), String> {
    let v: serde_json::Value =
        serde_json::from_str(text).map_err(|e| format!("not JSON ({e}): the protocol's messages are"))?;
    let name = v.get("op").and_then(|o| o.as_str()).unwrap_or_default().to_owned();
    if name != "subscribe" && name != "unsubscribe" {
        return Err(format!(
            "{name:?} is not supported: this server is read-only (subscribe and unsubscribe only)"
        ));
    }
    let op: ClientOp = serde_json::from_value(v).map_err(|e| format!("{name}: {e}"))?;
    let mut slots = clients.slots.lock().expect("live clients");
    let Some(slot) = slots.iter_mut().find(|x| x.id == id) else { return Ok(()) };
    let mut unknown = Vec::new();
    match op {
        ClientOp::Subscribe { subscriptions } => {
            for sub in subscriptions {
                let Some(t) = topic_of(sub.channel_id) else {
                    unknown.push(format!("no such channel: {}", sub.channel_id));
                    continue;
                };
                // (One id, one channel: a message's id says which channel it is.)
                let taken = slot.subs.iter().enumerate().any(|(i, s)| *s == Some(sub.id) && i != t.index());
                if taken {
                    unknown.push(format!("subscription id {} is in use for another channel", sub.id));
                } else if slot.subs[t.index()].is_some() {
                    unknown.push(format!("channel {} is subscribed already", sub.channel_id));
                } else {
                    slot.subs[t.index()] = Some(sub.id);
                }
            }
        }
        ClientOp::Unsubscribe { subscription_ids } => {
            for s in slot.subs.iter_mut() {
                if s.is_some_and(|x| subscription_ids.contains(&x)) {
                    *s = None;
                }
            }
        }
    }
    clients.recount(&slots);
    if unknown.is_empty() { Ok(()) } else { Err(format!("{}; the rest is done", unknown.join("; "))) }
}
