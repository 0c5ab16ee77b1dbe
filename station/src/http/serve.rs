//! The HTTP server's accept loop: hyper's HTTP/1 with a header-read timeout, and caps on
//! connections, so idle or trickling sockets cannot take the station's file descriptors (and
//! with them the emergency stop, which is HTTP too).
//!
//! - A connection must send a whole request head within [`HEADER_READ_TIMEOUT`] of connecting
//!   or of its previous response (hyper's `header_read_timeout`): an idle keep-alive socket, a
//!   socket that never sends, or one that trickles a header line every few seconds is closed.
//!   A request being answered is never cut (a preload may take a minute).
//! - A write that makes no progress for [`WRITE_STALL_TIMEOUT`] (a client that stopped
//!   reading, a WebSocket included) ends the connection.
//! - A request body must arrive within [`BODY_READ_TIMEOUT`] of its head (408, connection
//!   closed): a body trickled byte by byte does not keep its place.
//! - At most [`PER_PEER`] connections per address (an IPv6 /64 counts as one) and a total
//!   below the descriptor limit (raised to its hard limit at start, less [`RESERVED_FDS`] for
//!   the database, the recordings and the links).
//! - An upgraded WebSocket leaves its address's count (behind the same-host TLS proxy every
//!   client is 127.0.0.1) for its token's and its role's: at most [`WS_PER_TOKEN`] per token,
//!   viewers' WebSockets at most 3/8 of the total and operators' at most 1/8, so viewers cannot
//!   take the places an operator's request needs; beyond them the upgrade is answered 503
//!   `capacity`.
//! - At a cap, a newcomer takes the place of the oldest connection that is not serving an
//!   operator's request (of its address, when the address is full; else anyone's): sockets
//!   that only hold places, idle keep-alives and viewers' requests make room, so they cannot
//!   keep an operator's e-stop out however they come back (`evicted` in `/metrics`). Silent
//!   connections go first: one that has sent nothing, not even bytes still in the kernel's
//!   buffer, makes room before one that has spoken, so a newcomer whose request is on its way
//!   is not closed however fast silent sockets come back.
//! - When nothing can make room (every place serves an operator), [`OVERFLOW`] more
//!   connections are taken on probation: one request each, its head within
//!   [`OVERFLOW_HEADER_TIMEOUT`], served only for an operator's token (others get 503
//!   `capacity`); beyond it the connection is closed at once and counted.
//! - A request with a body and no valid token is answered 401 at once, its body not waited for.

mod room;
mod stall;

use room::{Candidate, Open};

use stall::StallTimeout;
pub use stall::raise_fd_limit;

use axum::Router;
use axum::extract::ConnectInfo;
use std::collections::HashMap;
use std::future::Future;
use std::net::{IpAddr, SocketAddr};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;
use tokio::net::TcpListener;
use tokio_util::sync::CancellationToken;
use tokio_util::task::TaskTracker;

/// A request head must arrive within this, s.
pub const HEADER_READ_TIMEOUT: Duration = Duration::from_secs(10);
/// Open connections per peer address at most.
pub const PER_PEER: usize = 64;
/// Descriptors kept for everything but HTTP.
pub const RESERVED_FDS: u64 = 64;
/// Connections at most, whatever the descriptor limit.
pub const MAX_CONNECTIONS: usize = 1024;
/// A write pending this long without progress ends the connection.
pub const WRITE_STALL_TIMEOUT: Duration = Duration::from_secs(30);
/// A request body must arrive within this of its head.
pub const BODY_READ_TIMEOUT: Duration = Duration::from_secs(10);
/// WebSockets per token at most.
pub const WS_PER_TOKEN: usize = 32;
/// Connections taken beyond the caps, for operators' requests only.
pub const OVERFLOW: usize = 32;
/// The request head of a connection taken beyond the caps must come within this.
pub const OVERFLOW_HEADER_TIMEOUT: Duration = Duration::from_secs(2);

/// In a request's extensions: its connection was taken beyond the caps (only an operator's
/// request is served on it).
#[derive(Clone, Copy, Debug)]
pub struct Overflow;

/// The address a connection counts against: the IPv6 /64 (one host's addresses), or the IPv4.
fn peer_key(ip: IpAddr) -> IpAddr {
    match ip {
        IpAddr::V6(v6) => {
            let s = v6.segments();
            IpAddr::V6(std::net::Ipv6Addr::new(s[0], s[1], s[2], s[3], 0, 0, 0, 0))
        }
        v4 => v4,
    }
}

/// A connection's place in the counts, shared with its request handlers (in the request's
/// extensions): given back when the last holder drops it. An upgraded WebSocket trades it
/// for a [`WsSlot`] ([`ConnSlot::websocket`]).
#[derive(Clone)]
pub struct ConnSlot(Arc<Slot>);

/// A WebSocket's place in its token's and its role's counts, until dropped.
pub struct WsSlot {
    open: Arc<Mutex<Open>>,
    token: String,
    viewer: bool,
}

impl Drop for WsSlot {
    fn drop(&mut self) {
        let mut o = self.open.lock().expect("connection counts");
        o.ws_total -= 1;
        if self.viewer {
            o.ws_viewers -= 1;
        } else {
            o.ws_operators -= 1;
        }
        if let Some(n) = o.ws_by_token.get_mut(&self.token) {
            *n -= 1;
            if *n == 0 {
                o.ws_by_token.remove(&self.token);
            }
        }
    }
}

impl ConnSlot {
    /// While `on`, the connection serves an operator's request and is never closed to make room.
    pub fn protect(&self, on: bool) {
        self.0.protected.store(on, std::sync::atomic::Ordering::Relaxed);
    }

    /// A place for a WebSocket of `token` (its name) with `role`, or why there is none.
    pub fn websocket(&self, token: &str, role: super::auth::Role) -> Result<WsSlot, String> {
        let viewer = role < super::auth::Role::Operator;
        let open = self.0.open.clone();
        let mut o = open.lock().expect("connection counts");
        let cap = o.cap;
        let mine = o.ws_by_token.get(token).copied().unwrap_or(0);
        if mine >= WS_PER_TOKEN {
            return Err(format!("token {token} has {WS_PER_TOKEN} WebSockets open, the most one token may"));
        }
        let (have, most, who) = if viewer {
            (o.ws_viewers, cap * 3 / 8, "viewers")
        } else {
            (o.ws_operators, cap / 8, "operators")
        };
        if have >= most {
            return Err(format!("{who} have {most} WebSockets open, the most the station gives them"));
        }
        o.ws_total += 1;
        if viewer {
            o.ws_viewers += 1;
        } else {
            o.ws_operators += 1;
        }
        *o.ws_by_token.entry(token.to_owned()).or_insert(0) += 1;
        drop(o);
        Ok(WsSlot { open, token: token.to_owned(), viewer })
    }
}

/// Connection counters, for `/metrics`.
#[derive(Debug, Default)]
pub struct ConnStats {
    /// Connections accepted and served.
    pub accepted: AtomicU64,
    /// Connections closed at once: the peer had [`PER_PEER`] open.
    pub refused_peer: AtomicU64,
    /// Connections closed at once: the total cap was reached.
    pub refused_total: AtomicU64,
    /// Connections taken on probation beyond the caps (only an operator's request served).
    pub overflow: AtomicU64,
    /// Connections closed to make room for a newcomer (idle, or serving a viewer).
    pub evicted: AtomicU64,
}

/// Holds a connection's place in the counts until dropped.
pub struct Slot {
    open: Arc<Mutex<Open>>,
    peer: IpAddr,
    overflow: bool,
    /// Told to close to make room.
    evict: CancellationToken,
    /// Serving an operator's request: never closed to make room.
    protected: Arc<std::sync::atomic::AtomicBool>,
    gone: Arc<std::sync::atomic::AtomicBool>,
    /// Has sent a byte the server has read.
    spoke: Arc<std::sync::atomic::AtomicBool>,
}

impl Slot {
    fn new(open: &Arc<Mutex<Open>>, peer: IpAddr, overflow: bool) -> Slot {
        Slot {
            open: open.clone(),
            peer,
            overflow,
            evict: CancellationToken::new(),
            protected: Default::default(),
            gone: Default::default(),
            spoke: Default::default(),
        }
    }
}

/// Dropped before the connection's socket closes: marks it gone under the counts' lock, so an
/// eviction that holds the lock never peeks at a closed (or reused) descriptor.
struct Closing(Arc<Slot>);

impl Drop for Closing {
    fn drop(&mut self) {
        let _o = self.0.open.lock().expect("connection counts");
        self.0.gone.store(true, Ordering::Relaxed);
    }
}

impl Drop for Slot {
    fn drop(&mut self) {
        self.gone.store(true, std::sync::atomic::Ordering::Relaxed);
        let mut o = self.open.lock().expect("connection counts");
        if self.overflow {
            o.overflow -= 1;
            return;
        }
        o.total -= 1;
        if let Some(n) = o.by_peer.get_mut(&self.peer) {
            *n -= 1;
            if *n == 0 {
                o.by_peer.remove(&self.peer);
            }
        }
    }
}

/// Serve `app` on `listener` until `shutdown`; connections are tasks of `tracker`.
pub async fn serve(
    listener: TcpListener,
    app: Router,
    stats: Arc<ConnStats>,
    shutdown: CancellationToken,
    tracker: TaskTracker,
    on_accept: fn(&mut tokio::net::TcpStream),
) {
    let limit = raise_fd_limit();
    let cap = (limit.saturating_sub(RESERVED_FDS + OVERFLOW as u64) as usize).clamp(16, MAX_CONNECTIONS);
    tracing::debug!("HTTP: at most {cap} connections ({PER_PEER} per address); descriptor limit {limit}");
    let open = Arc::new(Mutex::new(Open { cap, ..Default::default() }));
    loop {
        let (mut stream, peer) = tokio::select! {
            _ = shutdown.cancelled() => break,
            r = listener.accept() => match r {
                Ok(x) => x,
                Err(e) => {
                    // Out of descriptors or the like: the next accept may work.
                    tracing::warn!("HTTP accept failed: {e}");
                    tokio::time::sleep(Duration::from_millis(50)).await;
                    continue;
                }
            },
        };
        let fd = std::os::fd::AsRawFd::as_raw_fd(&stream);
        let Some(slot) = admit(&open, peer_key(peer.ip()), fd, &stats, cap) else {
            drop(stream);
            continue;
        };
        stats.accepted.fetch_add(1, Ordering::Relaxed);
        on_accept(&mut stream);
        tracker.spawn(connection(stream, peer, slot, app.clone(), shutdown.clone()));
    }
}

/// A place for a connection from `key`, or none (counted). Full: the oldest connection not
/// serving an operator makes room (of this address when it is the address that is full), so
/// sockets that only hold places cannot keep a newcomer out; the counts run one over until it
/// has closed. When nothing can make room, a place on probation in the overflow.
fn admit(
    open: &Arc<Mutex<Open>>,
    key: IpAddr,
    fd: std::os::fd::RawFd,
    stats: &ConnStats,
    cap: usize,
) -> Option<ConnSlot> {
    let mut o = open.lock().expect("connection counts");
    let mine = o.by_peer.get(&key).copied().unwrap_or(0);
    let full = if mine >= PER_PEER {
        Some(&stats.refused_peer)
    } else if o.total + o.ws_total >= cap {
        Some(&stats.refused_total)
    } else {
        None
    };
    let room = match full {
        None => true,
        Some(_) if mine >= PER_PEER => o.evict(Some(key)),
        Some(_) => o.evict(None),
    };
    if full.is_some() && room {
        stats.evicted.fetch_add(1, Ordering::Relaxed);
    }
    match full {
        _ if room => {
            o.total += 1;
            *o.by_peer.entry(key).or_insert(0) += 1;
            let slot = Slot::new(open, key, false);
            o.order.push_back(Candidate {
                peer: key,
                evict: slot.evict.clone(),
                protected: slot.protected.clone(),
                gone: slot.gone.clone(),
                spoke: slot.spoke.clone(),
                fd,
            });
            if o.order.len() > 2 * cap {
                o.order.retain(|c| !c.gone.load(Ordering::Relaxed));
            }
            Some(ConnSlot(Arc::new(slot)))
        }
        Some(_) if o.overflow < OVERFLOW => {
            o.overflow += 1;
            stats.overflow.fetch_add(1, Ordering::Relaxed);
            Some(ConnSlot(Arc::new(Slot::new(open, key, true))))
        }
        Some(counter) => {
            counter.fetch_add(1, Ordering::Relaxed);
            None
        }
        None => unreachable!("room is true when nothing is full"),
    }
}

/// One connection, served until it ends, the station stops (gracefully, 5 s at most) or it is
/// closed to make room for a newcomer.
async fn connection(
    stream: tokio::net::TcpStream,
    peer: SocketAddr,
    slot: ConnSlot,
    app: Router,
    stop: CancellationToken,
) {
    let held = slot.clone();
    let probation = slot.0.overflow;
    let svc = tower::ServiceExt::map_request(app, move |mut req: axum::http::Request<_>| {
        req.extensions_mut().insert(ConnectInfo::<SocketAddr>(peer));
        // A WebSocket trades it for its own when the connection is upgraded.
        req.extensions_mut().insert(held.clone());
        if probation {
            req.extensions_mut().insert(Overflow);
        }
        req
    });
    let svc = hyper_util::service::TowerToHyperService::new(svc);
    let evicted = slot.0.evict.clone();
    let spoke = slot.0.spoke.clone();
    let closing = Closing(slot.0.clone());
    let _slot = slot;
    let conn = hyper::server::conn::http1::Builder::new()
        .timer(hyper_util::rt::TokioTimer::new())
        .header_read_timeout(if probation { OVERFLOW_HEADER_TIMEOUT } else { HEADER_READ_TIMEOUT })
        .keep_alive(!probation)
        .serve_connection(
            hyper_util::rt::TokioIo::new(StallTimeout { inner: stream, stalled: None, spoke }),
            svc,
        )
        .with_upgrades();
    tokio::pin!(conn);
    // Declared after the connection: dropped, and the place marked gone, before its socket closes.
    let _closing = closing;
    tokio::select! {
        r = conn.as_mut() => {
            if let Err(e) = r {
                tracing::debug!("HTTP connection from {peer}: {e}");
            }
        }
        _ = stop.cancelled() => {
            conn.as_mut().graceful_shutdown();
            let _ = tokio::time::timeout(Duration::from_secs(5), conn).await;
        }
        // Closed to make room for a newcomer.
        _ = evicted.cancelled() => {}
    }
}

/// The layer in front of every route: a request on a connection taken beyond the caps passes
/// only with an operator's token; a body must arrive within [`BODY_READ_TIMEOUT`] (it is read
/// here, whole, within the body limit the layer outside sets).
pub async fn gate(
    axum::extract::State(tokens): axum::extract::State<Arc<super::auth::Tokens>>,
    req: axum::extract::Request,
    next: axum::middleware::Next,
) -> axum::response::Response {
    use axum::response::IntoResponse;
    let role = req
        .headers()
        .get(axum::http::header::AUTHORIZATION)
        .and_then(|v| v.to_str().ok())
        .and_then(|h| h.strip_prefix("Bearer "))
        .and_then(|t| tokens.check(t.trim()))
        .map(|c| c.role);
    let operator = role.is_some_and(|r| r >= super::auth::Role::Operator);
    if req.extensions().get::<Overflow>().is_some() && !operator {
        return super::ApiError::Capacity(
            "the station is at its connection limit: only an operator's request is served now".into(),
        )
        .into_response();
    }
    // A body with no valid token is not waited for (every route that takes one needs a token).
    let has_body = req.headers().contains_key(axum::http::header::TRANSFER_ENCODING)
        || req
            .headers()
            .get(axum::http::header::CONTENT_LENGTH)
            .and_then(|v| v.to_str().ok())
            .is_some_and(|n| n.trim() != "0");
    if has_body && role.is_none() {
        let mut r = super::ApiError::Unauthorized.into_response();
        r.headers_mut().insert(axum::http::header::CONNECTION, axum::http::HeaderValue::from_static("close"));
        return r;
    }
    let slot = req.extensions().get::<ConnSlot>().cloned();
    if operator && let Some(s) = &slot {
        s.protect(true);
    }
    let (parts, body) = req.into_parts();
    let r = match tokio::time::timeout(BODY_READ_TIMEOUT, axum::body::to_bytes(body, usize::MAX)).await {
        Ok(Ok(bytes)) => {
            next.run(axum::extract::Request::from_parts(parts, axum::body::Body::from(bytes))).await
        }
        // Beyond the body limit (the layer outside words it) or a connection gone.
        Ok(Err(_)) => axum::http::StatusCode::PAYLOAD_TOO_LARGE.into_response(),
        Err(_) => super::ApiError::BodyTimeout { limit_s: BODY_READ_TIMEOUT.as_secs() }.into_response(),
    };
    if let Some(s) = &slot {
        s.protect(false);
    }
    r
}

#[cfg(test)]
mod tests;
