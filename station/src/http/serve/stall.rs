//! The connection's stream, with writes that fail once stalled, and the descriptor limit.

use super::*;

/// The stream, with writes that fail once stalled for [`WRITE_STALL_TIMEOUT`].
pub(super) struct StallTimeout {
    pub(super) inner: tokio::net::TcpStream,
    pub(super) stalled: Option<std::pin::Pin<Box<tokio::time::Sleep>>>,
    /// Set at the first byte read.
    pub(super) spoke: Arc<std::sync::atomic::AtomicBool>,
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
        let before = buf.filled().len();
        let r = std::pin::Pin::new(&mut self.inner).poll_read(cx, buf);
        if buf.filled().len() > before {
            self.spoke.store(true, std::sync::atomic::Ordering::Relaxed);
        }
        r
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
