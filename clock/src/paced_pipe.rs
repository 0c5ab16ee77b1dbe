//! An in-memory byte pipe (a `tokio::io::duplex`) that tells a paced clock
//! ([`crate`]) about the bytes in it: bytes written and not yet read hold the clock at
//! their write time plus [`crate::Pace::ALLOWANCE_S`], so that a reader that is late
//! (a starved task) is waited for rather than seen as silence. A dropped end releases what was
//! sent to it. On an unpaced clock it is a plain duplex.

use crate::{Clock, Keeper};
use protocol::Micros;
use std::collections::VecDeque;
use std::io;
use std::pin::Pin;
use std::sync::{Arc, Mutex};
use std::task::{Context, Poll};

/// A pipe of `buffer` bytes each way between two ends.
pub fn pair(clock: Clock, buffer: usize) -> (PacedEnd, PacedEnd) {
    let (a, b) = tokio::io::duplex(buffer);
    let (ab, ba) = (InFlight::new(&clock), InFlight::new(&clock));
    (
        PacedEnd { inner: a, clock, out: ab.clone(), inbound: ba.clone() },
        PacedEnd { inner: b, clock, out: ba, inbound: ab },
    )
}

/// One direction of a pipe on a paced clock: bytes written and not yet read, with
/// the clock time each write ended, so that time waits for a reader that is late.
struct InFlight {
    keeper: Keeper,
    written: u64,
    read: u64,
    /// (bytes written up to here, when), oldest first.
    marks: VecDeque<(u64, Micros)>,
    /// The reader is gone: nothing written will be read.
    closed: bool,
}

impl InFlight {
    fn new(clock: &Clock) -> Arc<Mutex<InFlight>> {
        Arc::new(Mutex::new(InFlight {
            keeper: clock.keeper(),
            written: 0,
            read: 0,
            marks: VecDeque::new(),
            closed: false,
        }))
    }
    fn wrote(&mut self, n: usize, now: Micros) {
        if self.closed || n == 0 {
            return;
        }
        self.written += n as u64;
        // The reader may have taken these bytes already (it runs on another thread between
        // the write and this note): then they hold nothing.
        if self.read >= self.written {
            return;
        }
        self.marks.push_back((self.written, now));
        if self.marks.len() == 1 {
            self.keeper.owe(Some(now));
        }
    }
    fn took(&mut self, n: usize) {
        self.read += n as u64;
        let before = self.marks.front().copied();
        while self.marks.front().is_some_and(|&(end, _)| end <= self.read) {
            self.marks.pop_front();
        }
        if self.marks.front().copied() != before {
            self.keeper.owe(self.marks.front().map(|&(_, at)| at));
        }
    }
    fn close(&mut self) {
        self.closed = true;
        self.marks.clear();
        self.keeper.owe(None);
    }
}

/// One end of an in-memory pipe, keeping its paced clock informed (a no-op on an unpaced one).
pub struct PacedEnd {
    inner: tokio::io::DuplexStream,
    clock: Clock,
    /// What this end writes and the other reads.
    out: Arc<Mutex<InFlight>>,
    /// What the other end writes and this one reads.
    inbound: Arc<Mutex<InFlight>>,
}

fn lock(m: &Mutex<InFlight>) -> std::sync::MutexGuard<'_, InFlight> {
    m.lock().unwrap_or_else(|e| e.into_inner())
}

impl tokio::io::AsyncRead for PacedEnd {
    fn poll_read(
        mut self: Pin<&mut Self>,
        cx: &mut Context<'_>,
        buf: &mut tokio::io::ReadBuf<'_>,
    ) -> Poll<io::Result<()>> {
        let before = buf.filled().len();
        let r = Pin::new(&mut self.inner).poll_read(cx, buf);
        let n = buf.filled().len() - before;
        if n > 0 {
            lock(&self.inbound).took(n);
        }
        r
    }
}

impl tokio::io::AsyncWrite for PacedEnd {
    fn poll_write(mut self: Pin<&mut Self>, cx: &mut Context<'_>, buf: &[u8]) -> Poll<io::Result<usize>> {
        let r = Pin::new(&mut self.inner).poll_write(cx, buf);
        if let Poll::Ready(Ok(n)) = r {
            let now = self.clock.now();
            lock(&self.out).wrote(n, now);
        }
        r
    }
    fn poll_flush(mut self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<io::Result<()>> {
        Pin::new(&mut self.inner).poll_flush(cx)
    }
    fn poll_shutdown(mut self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<io::Result<()>> {
        Pin::new(&mut self.inner).poll_shutdown(cx)
    }
}

impl Drop for PacedEnd {
    fn drop(&mut self) {
        // What was sent to this end will never be read.
        lock(&self.inbound).close();
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::time::Duration;
    use tokio::io::{AsyncReadExt, AsyncWriteExt};

    #[tokio::test(start_paused = true)]
    async fn unread_bytes_hold_the_clock_and_reading_them_releases_it() {
        let clock = Clock::paced(100.0);
        let (mut a, mut b) = pair(clock, 1024);
        a.write_all(b"frame\0").await.unwrap();
        tokio::time::advance(Duration::from_secs(1)).await;
        let held = clock.now().as_secs_f64();
        assert!((held - crate::Pace::ALLOWANCE_S).abs() < 0.01, "held at the allowance: {held}");
        let mut buf = [0u8; 16];
        let n = b.read(&mut buf).await.unwrap();
        assert_eq!(&buf[..n], b"frame\0");
        tokio::time::advance(Duration::from_millis(100)).await;
        assert!(clock.now().as_secs_f64() > held + 9.0, "runs on once read");
    }

    #[test]
    fn a_write_noted_after_its_bytes_were_read_holds_nothing() {
        let clock = Clock::paced(100.0);
        let dir = InFlight::new(&clock);
        let mut d = dir.lock().unwrap();
        d.took(6); // the reader got there first
        d.wrote(6, Micros(0));
        assert!(d.marks.is_empty(), "{:?}", d.marks);
        d.wrote(4, Micros(1));
        assert_eq!(d.marks.len(), 1);
        d.took(4);
        assert!(d.marks.is_empty());
    }

    #[tokio::test(start_paused = true)]
    async fn a_dropped_reader_releases_what_was_sent_to_it() {
        let clock = Clock::paced(100.0);
        let (mut a, b) = pair(clock, 1024);
        a.write_all(b"lost\0").await.unwrap();
        drop(b);
        tokio::time::advance(Duration::from_millis(100)).await;
        assert!(clock.now().as_secs_f64() > 9.0, "{}", clock.now().as_secs_f64());
    }
}
