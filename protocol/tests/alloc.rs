//! No allocation per frame: encode and decode through the core and through the tokio codec
//! with a counting global allocator. Its own test binary, and only the test's own thread is
//! counted: the test harness's main thread allocates now and then while a test runs (seen
//! once as "4 allocations per 1000 frames" on a loaded machine).

use bytes::BytesMut;
use protocol::codec::{RobotCodec, StationCodec};
use protocol::*;
use std::alloc::{GlobalAlloc, Layout, System};
use std::sync::atomic::{AtomicUsize, Ordering};
use tokio_util::codec::{Decoder, Encoder};

struct Counting;
static ALLOCS: AtomicUsize = AtomicUsize::new(0);

thread_local! {
    /// This thread's allocations are counted (a const-initialised cell: reading it allocates
    /// nothing).
    static COUNTED: std::cell::Cell<bool> = const { std::cell::Cell::new(false) };
}

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        if COUNTED.try_with(|c| c.get()).unwrap_or(false) {
            ALLOCS.fetch_add(1, Ordering::Relaxed);
        }
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

#[test]
fn telemetry_frames_encode_and_decode_without_allocating() {
    COUNTED.with(|c| c.set(true));
    // The counter sees this thread's allocations (else the test could not fail).
    let probe = ALLOCS.load(Ordering::Relaxed);
    drop(std::hint::black_box(vec![1u8; 10]));
    assert!(ALLOCS.load(Ordering::Relaxed) > probe, "the counting allocator counts this thread");
    let env = Envelope { seq: Seq(9), msg: Uplink::Telemetry(vectors::telemetry()) };

    // The no_std core.
    let mut buf = [0u8; MAX_FRAME_LEN];
    let before = ALLOCS.load(Ordering::Relaxed);
    for _ in 0..1000 {
        let n = encode_frame(&env, &mut buf).unwrap();
        let back: Envelope<Uplink> = decode_frame(&mut buf[..n - 1]).unwrap();
        assert_eq!(back.seq, Seq(9));
    }
    assert_eq!(ALLOCS.load(Ordering::Relaxed) - before, 0, "core allocations per 1000 frames");

    // The tokio codec, with its buffers sized once.
    let mut tx = RobotCodec::new();
    let mut rx = StationCodec::new();
    let mut wire = BytesMut::with_capacity(64 * 1024);
    let before = ALLOCS.load(Ordering::Relaxed);
    for _ in 0..1000 {
        tx.encode(env.msg.clone(), &mut wire).unwrap();
        let got = rx.decode(&mut wire).unwrap().expect("a frame").expect("valid");
        assert!(matches!(got.msg, Uplink::Telemetry(_)));
    }
    assert_eq!(ALLOCS.load(Ordering::Relaxed) - before, 0, "codec allocations per 1000 frames");
    assert_eq!(rx.counters().frames_rx, 1000);
    assert_eq!(rx.counters().frames_lost, 0);
}
