//! Live in Foxglove (`--foxglove ADDR`): the Foxglove WebSocket protocol
//! (`foxglove.websocket.v1`) serving the recording's channels as they happen, read-only (no
//! client publishing, no services, no parameters).
//!
//! The station's tasks hand each message to a [`Live`] handle, which never blocks: it queues
//! the message for the hub only when a client subscribes to its channel (telemetry's JSON is
//! made on the hub, not on the link's task; raw frames are encoded only when subscribed). The
//! hub encodes each message once and hands every subscribed client its bytes through a
//! bounded queue; a client whose queue is full (it stopped reading) is dropped and counted,
//! and nobody else waits for it, the control loop least of all.
//!
//! The protocol is small (`serverInfo`, `advertise`, `subscribe`, `unsubscribe`, binary
//! message data), and the station's own WebSocket server (its connection caps, its send
//! buffer) serves it; ARCHITECTURE.md says why the Foxglove SDK's server is not used.

mod client;

use crate::recorder::Topic;
use crate::recorder::standard_schemas;
use std::sync::atomic::{AtomicU64, AtomicUsize, Ordering::Relaxed};
use std::sync::{Arc, Mutex};
use tokio::sync::mpsc;
use tokio_util::sync::CancellationToken;

/// Messages waiting for the hub at most (beyond them a message is lost and counted).
const HUB_QUEUE: usize = 8192;
/// Messages waiting for one client at most: some seconds of every channel. Beyond them the
/// client is dropped.
pub const CLIENT_QUEUE: usize = 1024;

/// The subprotocol.
pub const SUBPROTOCOL: &str = "foxglove.websocket.v1";

/// What the live server counted.
#[derive(Debug, Default)]
pub struct LiveStats {
    /// Clients connected now.
    pub clients: AtomicUsize,
    /// Clients that connected.
    pub connections: AtomicU64,
    /// Clients dropped because they did not read (their queue full).
    pub dropped_clients: AtomicU64,
    /// Messages handed to clients' queues.
    pub sent: AtomicU64,
    /// Messages lost before the hub (its queue full).
    pub lost: AtomicU64,
}

/// A message's content as the station hands it on.
enum Payload {
    /// Already encoded (JSON, or a raw frame's bytes).
    Bytes(Vec<u8>),
    /// A telemetry sample, turned into JSON on the hub.
    Telemetry(Box<protocol::Telemetry>),
}

struct Item {
    topic: Topic,
    log_time_ns: u64,
    payload: Payload,
}

/// One client as the hub sees it.
struct Slot {
    id: u64,
    /// Its subscription id for each topic it subscribed to.
    subs: [Option<u32>; Topic::ALL.len()],
    tx: mpsc::Sender<Vec<u8>>,
    /// Cancelled when the hub drops it.
    gone: CancellationToken,
}

/// The clients, and how many subscribe to each topic.
#[derive(Default)]
struct Clients {
    slots: Mutex<Vec<Slot>>,
    wanted: [AtomicUsize; Topic::ALL.len()],
    next_id: AtomicU64,
}

impl Clients {
    fn recount(&self, slots: &[Slot]) {
        for t in Topic::ALL {
            let n = slots.iter().filter(|s| s.subs[t.index()].is_some()).count();
            self.wanted[t.index()].store(n, Relaxed);
        }
    }
}

/// The handle the station's tasks hand messages to. Never blocks.
#[derive(Clone)]
pub struct Live {
    tx: mpsc::Sender<Item>,
    clients: Arc<Clients>,
    /// Its counters.
    pub stats: Arc<LiveStats>,
}

impl Live {
    /// Whether a client subscribes to `topic` (cheap: check it before encoding anything).
    pub fn wants(&self, topic: Topic) -> bool {
        self.clients.wanted[topic.index()].load(Relaxed) > 0
    }

    /// A message already encoded as its channel's (JSON, or a raw frame).
    pub fn bytes(&self, topic: Topic, log_time_ns: u64, data: Vec<u8>) {
        if self.wants(topic) {
            self.send(Item { topic, log_time_ns, payload: Payload::Bytes(data) });
        }
    }

    /// A value, in JSON, if a client subscribes to its channel.
    pub fn message<T: serde::Serialize>(&self, topic: Topic, log_time_ns: u64, value: &T) {
        if self.wants(topic) {
            let data = serde_json::to_vec(value).expect("JSON");
            self.send(Item { topic, log_time_ns, payload: Payload::Bytes(data) });
        }
    }

    /// A telemetry sample (`/robot/telemetry`), in JSON made on the hub.
    pub fn telemetry(&self, log_time_ns: u64, sample: &protocol::Telemetry) {
        if self.wants(Topic::Telemetry) {
            let payload = Payload::Telemetry(Box::new(*sample));
            self.send(Item { topic: Topic::Telemetry, log_time_ns, payload });
        }
    }

    fn send(&self, item: Item) {
        if self.tx.try_send(item).is_err() {
            self.stats.lost.fetch_add(1, Relaxed);
        }
    }
}

/// Start the hub; returns the handle and the hub's future (spawn it), which ends at
/// `shutdown`.
pub fn start(shutdown: CancellationToken) -> (Live, impl std::future::Future<Output = ()> + Send) {
    let (tx, rx) = mpsc::channel(HUB_QUEUE);
    let live = Live { tx, clients: Default::default(), stats: Default::default() };
    let hub = hub(rx, live.clients.clone(), live.stats.clone(), shutdown);
    (live, hub)
}

async fn hub(
    mut rx: mpsc::Receiver<Item>,
    clients: Arc<Clients>,
    stats: Arc<LiveStats>,
    shutdown: CancellationToken,
) {
    loop {
        let item = tokio::select! {
            _ = shutdown.cancelled() => return,
            i = rx.recv() => match i { Some(i) => i, None => return },
        };
        // Encoded once, whatever the number of clients.
        let payload = match item.payload {
            Payload::Bytes(b) => b,
            Payload::Telemetry(t) => {
                serde_json::to_vec(&crate::views::TelemetryJson::from(&*t)).expect("JSON")
            }
        };
        let mut slots = clients.slots.lock().expect("live clients");
        let before = slots.len();
        slots.retain(|s| {
            let Some(sub) = s.subs[item.topic.index()] else { return true };
            match s.tx.try_send(frame(sub, item.log_time_ns, &payload)) {
                Ok(()) => {
                    stats.sent.fetch_add(1, Relaxed);
                    true
                }
                Err(mpsc::error::TrySendError::Full(_)) => {
                    stats.dropped_clients.fetch_add(1, Relaxed);
                    tracing::warn!(
                        "Foxglove client {} dropped: it did not read ({CLIENT_QUEUE} messages waited)",
                        s.id
                    );
                    s.gone.cancel();
                    false
                }
                Err(mpsc::error::TrySendError::Closed(_)) => false,
            }
        });
        if slots.len() != before {
            clients.recount(&slots);
        }
    }
}

/// The protocol's Message Data: opcode 1, the subscription id (u32), the log time (u64 ns),
/// the payload.
fn frame(sub: u32, log_time_ns: u64, payload: &[u8]) -> Vec<u8> {
    let mut f = Vec::with_capacity(13 + payload.len());
    f.push(1);
    f.extend_from_slice(&sub.to_le_bytes());
    f.extend_from_slice(&log_time_ns.to_le_bytes());
    f.extend_from_slice(payload);
    f
}

/// The channels advertised: every topic of the recording, id = its index + 1, with the JSON
/// Schema the recording holds (raw frames: the tether protocol's own bytes, no schema).
fn channels() -> serde_json::Value {
    let mut out: Vec<serde_json::Value> = standard_schemas()
        .into_iter()
        .map(|(t, schema)| {
            serde_json::json!({
                "id": t.index() + 1,
                "topic": t.name(),
                "encoding": "json",
                "schemaName": t.schema_name(),
                "schema": schema.to_string(),
                "schemaEncoding": "jsonschema",
            })
        })
        .collect();
    let raw = Topic::RawFrames;
    out.push(serde_json::json!({
        "id": raw.index() + 1,
        "topic": raw.name(),
        "encoding": "ipcr-tether",
        "schemaName": "ipcr-tether",
        "schema": "",
    }));
    serde_json::Value::Array(out)
}

/// The topic of an advertised channel id.
fn topic_of(channel_id: u64) -> Option<Topic> {
    Topic::ALL.into_iter().find(|t| (t.index() + 1) as u64 == channel_id)
}

pub use client::router;
