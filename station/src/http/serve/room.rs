//! The connections that may make room for a newcomer, and the choice of one.

use super::*;

/// A connection that may be closed to make room: its flags, shared with its [`Slot`].
pub(super) struct Candidate {
    pub(super) peer: IpAddr,
    pub(super) evict: CancellationToken,
    pub(super) protected: Arc<std::sync::atomic::AtomicBool>,
    pub(super) gone: Arc<std::sync::atomic::AtomicBool>,
    /// Has sent a byte the server has read.
    pub(super) spoke: Arc<std::sync::atomic::AtomicBool>,
    /// The socket; open while `gone` is false under the counts' lock ([`Closing`]).
    pub(super) fd: std::os::fd::RawFd,
}

impl Candidate {
    /// Has sent nothing: no byte read, none waiting in the kernel's buffer.
    fn silent(&self) -> bool {
        if self.spoke.load(Ordering::Relaxed) {
            return false;
        }
        let mut b = [0u8; 1];
        // SAFETY: the descriptor is open (the caller holds the counts' lock and `gone` is
        // false, see `Closing`); recv with MSG_PEEK only reads into `b`, taking nothing.
        let n = unsafe { libc::recv(self.fd, b.as_mut_ptr().cast(), 1, libc::MSG_PEEK | libc::MSG_DONTWAIT) };
        n <= 0
    }
}

#[derive(Default)]
pub(super) struct Open {
    /// The connections not on probation, oldest first (those gone are passed over).
    pub(super) order: std::collections::VecDeque<Candidate>,
    /// The cap on everything open.
    pub(super) cap: usize,
    /// Connections not upgraded (requests, keep-alive), overflow excluded.
    pub(super) total: usize,
    pub(super) by_peer: HashMap<IpAddr, usize>,
    /// Connections on probation beyond the caps.
    pub(super) overflow: usize,
    /// Upgraded WebSockets.
    pub(super) ws_total: usize,
    pub(super) ws_viewers: usize,
    pub(super) ws_operators: usize,
    pub(super) ws_by_token: HashMap<String, usize>,
}

impl Open {
    /// Close the oldest connection that is not serving an operator's request (of `peer`, or
    /// anyone's): a socket that holds a place without a request, or a viewer's, makes room for
    /// a newcomer, who may be an operator with an e-stop. True if one was told to close.
    pub(super) fn evict(&mut self, peer: Option<IpAddr>) -> bool {
        use std::sync::atomic::Ordering::Relaxed;
        self.order.retain(|c| !c.gone.load(Relaxed) && !c.evict.is_cancelled());
        // At the total cap, the address that holds the most gives first: a flood does not
        // cost the operator's tablet its keep-alive.
        // (An address over its own places makes room from its own only.)
        // Silent connections first, then those that have spoken.
        let evictable = |c: &Candidate, p: Option<IpAddr>, silent: bool| {
            !c.protected.load(Relaxed) && p.is_none_or(|p| p == c.peer) && (!silent || c.silent())
        };
        let heaviest = match peer {
            Some(p) => Some(p),
            None => self.by_peer.iter().max_by_key(|(_, n)| **n).map(|(p, _)| *p),
        };
        let mut tries = vec![(heaviest, true), (heaviest, false)];
        if peer.is_none() {
            tries.extend([(None, true), (None, false)]);
        }
        let found =
            tries.into_iter().find_map(|(p, silent)| self.order.iter().position(|c| evictable(c, p, silent)));
        match found.and_then(|i| self.order.remove(i)) {
            Some(c) => {
                c.evict.cancel();
                true
            }
            None => false,
        }
    }
}
