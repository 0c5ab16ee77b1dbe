//! The choice of the connection that makes room, on real sockets.

use super::*;
use tokio::io::AsyncWriteExt;

/// A connection accepted from `listener`, its client's end, and its place.
async fn place(
    listener: &TcpListener,
    open: &Arc<Mutex<Open>>,
    stats: &ConnStats,
    cap: usize,
) -> (tokio::net::TcpStream, tokio::net::TcpStream, Option<ConnSlot>) {
    let client = tokio::net::TcpStream::connect(listener.local_addr().unwrap()).await.unwrap();
    let (server, peer) = listener.accept().await.unwrap();
    let fd = std::os::fd::AsRawFd::as_raw_fd(&server);
    let slot = admit(open, peer_key(peer.ip()), fd, stats, cap);
    (client, server, slot)
}

/// Found by CI: sockets that hold places and come back churned the places so fast that an
/// operator's e-stop connection, its request already sent, was closed before the server
/// read it. A connection with bytes waiting is passed over for a silent one, however old.
#[tokio::test]
async fn a_silent_connection_makes_room_before_one_whose_request_is_waiting() {
    let listener = TcpListener::bind("127.0.0.1:0").await.unwrap();
    let open = Arc::new(Mutex::new(Open { cap: 2, ..Default::default() }));
    let stats = ConnStats::default();
    // The oldest has sent its request head (not yet read by the server); the next is silent.
    let (mut speaking, speaking_end, first) = place(&listener, &open, &stats, 2).await;
    speaking.write_all(b"POST /api/v1/estop HTTP/1.1\r\n").await.unwrap();
    speaking_end.readable().await.unwrap();
    let (_silent, _silent_end, second) = place(&listener, &open, &stats, 2).await;
    let (first, second) = (first.expect("a place"), second.expect("a place"));
    // At the cap, a newcomer: the silent one is closed, though it is the younger.
    let (_new, _new_end, third) = place(&listener, &open, &stats, 2).await;
    assert!(third.is_some());
    assert!(second.0.evict.is_cancelled(), "the silent connection makes room");
    assert!(!first.0.evict.is_cancelled(), "the connection whose request waits is kept");
    assert_eq!(stats.evicted.load(Ordering::Relaxed), 1);
    // The silent one closes; the next newcomer closes the silent third, not the first.
    drop(second);
    let (mut n4, e4, fourth) = place(&listener, &open, &stats, 2).await;
    assert!(fourth.is_some());
    let third = third.unwrap();
    assert!(third.0.evict.is_cancelled(), "the silent newcomer makes room next");
    assert!(!first.0.evict.is_cancelled());
    drop(third);
    // When every place has spoken, the oldest makes room.
    n4.write_all(b"GET /api/v1/status HTTP/1.1\r\n").await.unwrap();
    e4.readable().await.unwrap();
    let (_n5, _e5, fifth) = place(&listener, &open, &stats, 2).await;
    assert!(fifth.is_some());
    assert!(first.0.evict.is_cancelled(), "the oldest of those that spoke");
    assert!(!fourth.unwrap().0.evict.is_cancelled());
    assert_eq!(stats.evicted.load(Ordering::Relaxed), 3);
}
