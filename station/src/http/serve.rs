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
//! - At most [`PER_PEER`] connections per address (an IPv6 /64 counts as one) and a total
//!   below the descriptor limit (raised to its hard limit at start, less [`RESERVED_FDS`] for
//!   the database, the recordings and the links); beyond either the connection is closed at
//!   once and counted. An upgraded WebSocket keeps its place until it ends.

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

/// A connection's place in the counts, shared with its upgraded WebSocket (in the request's
/// extensions): it is given back when the last holder drops it.
#[derive(Clone)]
pub struct ConnSlot(#[allow(dead_code)] Arc<Slot>);

/// The stream, with writes that fail once stalled for [`WRITE_STALL_TIMEOUT`].
struct StallTimeout {
    inner: tokio::net::TcpStream,
    stalled: Option<std::pin::Pin<Box<tokio::time::Sleep>>>,
}

impl StallTimeout {
    fn check(&mut self, cx: &mut std::task::Context<'_>, pending: bool) -> Option<std::io::Error> {
        if !pending {
            self.stalled = None;
            return None;
        }
        let timer = self.stalled.get_or_insert_with(|| Box::pin(tokio::time::sleep(WRITE_STALL_TIMEOUT)));
        match timer.as_mut().poll(cx) {
            std::task::Poll::Ready(()) => {
                Some(std::io::Error::new(std::io::ErrorKind::TimedOut, "the client has not read for 30 s"))
            }
            std::task::Poll::Pending => None,
        }
    }
}

impl tokio::io::AsyncRead for StallTimeout {
    fn poll_read(
        mut self: std::pin::Pin<&mut Self>,
        cx: &mut std::task::Context<'_>,
        buf: &mut tokio::io::ReadBuf<'_>,
    ) -> std::task::Poll<std::io::Result<()>> {
        std::pin::Pin::new(&mut self.inner).poll_read(cx, buf)
    }
}

impl tokio::io::AsyncWrite for StallTimeout {
    fn poll_write(
        mut self: std::pin::Pin<&mut Self>,
        cx: &mut std::task::Context<'_>,
        data: &[u8],
    ) -> std::task::Poll<std::io::Result<usize>> {
        let r = std::pin::Pin::new(&mut self.inner).poll_write(cx, data);
        match self.check(cx, r.is_pending()) {
            Some(e) => std::task::Poll::Ready(Err(e)),
            None => r,
        }
    }
    fn poll_flush(
        mut self: std::pin::Pin<&mut Self>,
        cx: &mut std::task::Context<'_>,
    ) -> std::task::Poll<std::io::Result<()>> {
        let r = std::pin::Pin::new(&mut self.inner).poll_flush(cx);
        match self.check(cx, r.is_pending()) {
            Some(e) => std::task::Poll::Ready(Err(e)),
            None => r,
        }
    }
    fn poll_shutdown(
        mut self: std::pin::Pin<&mut Self>,
        cx: &mut std::task::Context<'_>,
    ) -> std::task::Poll<std::io::Result<()>> {
        std::pin::Pin::new(&mut self.inner).poll_shutdown(cx)
    }
}

/// Raise the soft descriptor limit to the hard one; returns the soft limit now.
pub fn raise_fd_limit() -> u64 {
    // SAFETY: getrlimit/setrlimit write and read the struct given, nothing else.
    unsafe {
        let mut l = libc::rlimit { rlim_cur: 0, rlim_max: 0 };
        if libc::getrlimit(libc::RLIMIT_NOFILE, &mut l) != 0 {
            return 1024;
        }
        if l.rlim_cur < l.rlim_max {
            let want = libc::rlimit { rlim_cur: l.rlim_max, rlim_max: l.rlim_max };
            if libc::setrlimit(libc::RLIMIT_NOFILE, &want) == 0 {
                l.rlim_cur = l.rlim_max;
            }
        }
        l.rlim_cur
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
}

#[derive(Default)]
struct Open {
    total: usize,
    by_peer: HashMap<IpAddr, usize>,
}

/// Holds a connection's place in the counts until dropped.
pub struct Slot {
    open: Arc<Mutex<Open>>,
    peer: IpAddr,
}

impl Drop for Slot {
    fn drop(&mut self) {
        let mut o = self.open.lock().expect("connection counts");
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
    let cap = (limit.saturating_sub(RESERVED_FDS) as usize).clamp(16, MAX_CONNECTIONS);
    tracing::debug!("HTTP: at most {cap} connections ({PER_PEER} per address); descriptor limit {limit}");
    let open = Arc::new(Mutex::new(Open::default()));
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
        let key = peer_key(peer.ip());
        let slot = {
            let mut o = open.lock().expect("connection counts");
            let mine = o.by_peer.get(&key).copied().unwrap_or(0);
            if mine >= PER_PEER {
                stats.refused_peer.fetch_add(1, Ordering::Relaxed);
                None
            } else if o.total >= cap {
                stats.refused_total.fetch_add(1, Ordering::Relaxed);
                None
            } else {
                o.total += 1;
                *o.by_peer.entry(key).or_insert(0) += 1;
                Some(ConnSlot(Arc::new(Slot { open: open.clone(), peer: key })))
            }
        };
        let Some(slot) = slot else {
            drop(stream);
            continue;
        };
        stats.accepted.fetch_add(1, Ordering::Relaxed);
        on_accept(&mut stream);
        let held = slot.clone();
        let svc = tower::ServiceExt::map_request(app.clone(), move |mut req: axum::http::Request<_>| {
            req.extensions_mut().insert(ConnectInfo::<SocketAddr>(peer));
            // A WebSocket takes it along when the connection is upgraded.
            req.extensions_mut().insert(held.clone());
            req
        });
        let svc = hyper_util::service::TowerToHyperService::new(svc);
        let stop = shutdown.clone();
        tracker.spawn(async move {
            let _slot = slot;
            let conn = hyper::server::conn::http1::Builder::new()
                .timer(hyper_util::rt::TokioTimer::new())
                .header_read_timeout(HEADER_READ_TIMEOUT)
                .serve_connection(
                    hyper_util::rt::TokioIo::new(StallTimeout { inner: stream, stalled: None }),
                    svc,
                )
                .with_upgrades();
            tokio::pin!(conn);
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
            }
        });
    }
}
