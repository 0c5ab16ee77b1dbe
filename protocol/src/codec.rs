//! The tokio-util codec: frames in, frames out, sequence numbers assigned on send and checked
//! on receipt, and the link counters kept in one place. A corrupt frame is an `Ok(Some(Err))`
//! item, never a stream error, so one bad frame does not end the link.

use crate::MAX_FRAME_LEN;
use crate::frame::{Deframed, Deframer, WireError, decode_frame, encode_frame};
use crate::msg::{Downlink, Envelope, Uplink};
use crate::units::Seq;
use bytes::{Buf, BytesMut};
use core::marker::PhantomData;
use serde::{Serialize, de::DeserializeOwned};
use std::io;
use tokio_util::codec::{Decoder, Encoder};

/// Counters of one codec (one link session).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct LinkCounters {
    /// Frames decoded successfully.
    pub frames_rx: u64,
    /// Frames sent.
    pub frames_tx: u64,
    /// Bytes received (including corrupt ones).
    pub bytes_rx: u64,
    /// Bytes sent.
    pub bytes_tx: u64,
    /// Frames dropped for a CRC mismatch.
    pub crc_errors: u64,
    /// Frames dropped for bad COBS or a short body.
    pub framing_errors: u64,
    /// Frames with a good CRC that did not decode (schema mismatch or sender bug).
    pub decode_errors: u64,
    /// Frames dropped for exceeding the maximum size.
    pub oversize: u64,
    /// Times the received sequence number jumped.
    pub seq_gaps: u64,
    /// Frames missing according to sequence numbers (includes the dropped ones).
    pub frames_lost: u64,
}

/// A codec that reads `In` and writes `Out`. Use [`StationCodec`] or [`RobotCodec`].
#[derive(Debug)]
pub struct FrameCodec<In, Out> {
    /// Collects bytes into frames; boxed so moving the codec moves a pointer, not 512 bytes.
    deframer: Box<Deframer>,
    /// Sequence number of the next frame sent.
    tx_seq: Seq,
    /// Sequence number expected next; `None` until the first frame.
    rx_expected: Option<Seq>,
    /// Counters.
    counters: LinkCounters,
    _types: PhantomData<fn(In) -> Out>,
}

/// The station's codec: reads uplink, writes downlink.
pub type StationCodec = FrameCodec<Uplink, Downlink>;
/// The robot's codec: reads downlink, writes uplink.
pub type RobotCodec = FrameCodec<Downlink, Uplink>;

impl<In, Out> Default for FrameCodec<In, Out> {
    fn default() -> Self {
        Self::new()
    }
}

impl<In, Out> FrameCodec<In, Out> {
    /// A fresh codec: sequence numbers start at 0.
    pub fn new() -> Self {
        FrameCodec {
            deframer: Box::new(Deframer::new()),
            tx_seq: Seq(0),
            rx_expected: None,
            counters: LinkCounters::default(),
            _types: PhantomData,
        }
    }

    /// The sequence number the next frame sent will carry.
    pub fn next_tx_seq(&self) -> Seq {
        self.tx_seq
    }

    /// The counters so far.
    pub fn counters(&self) -> LinkCounters {
        self.counters
    }

    fn note_seq(&mut self, seq: Seq) {
        if let Some(expected) = self.rx_expected {
            let gap = seq.0.wrapping_sub(expected.0);
            // A jump backwards (a restarted peer) is not a loss; only count forward gaps.
            // WIRE.md §5: n = (seq − expected) mod 2³², a loss of n when 0 < n < 2³¹.
            if gap != 0 && gap < 1 << 31 {
                self.counters.seq_gaps += 1;
                self.counters.frames_lost += u64::from(gap);
            }
        }
        self.rx_expected = Some(seq.next());
    }
}

impl<In: DeserializeOwned, Out> Decoder for FrameCodec<In, Out> {
    type Item = Result<Envelope<In>, WireError>;
    type Error = io::Error;

    fn decode(&mut self, src: &mut BytesMut) -> io::Result<Option<Self::Item>> {
        if src.is_empty() {
            return Ok(None);
        }
        let (used, found) = self.deframer.feed(&mut src[..]);
        let result = match found {
            Deframed::NeedMore => None,
            Deframed::Oversize { len } => Some(Err(WireError::Oversize { len, max: MAX_FRAME_LEN })),
            Deframed::Frame(frame) => Some(decode_frame::<In>(frame)),
        };
        src.advance(used);
        self.counters.bytes_rx += used as u64;
        match &result {
            None => {}
            Some(Ok(env)) => {
                self.counters.frames_rx += 1;
                let seq = env.seq;
                self.note_seq(seq);
            }
            Some(Err(e)) => match e {
                WireError::Crc { .. } => self.counters.crc_errors += 1,
                WireError::Oversize { .. } => self.counters.oversize += 1,
                WireError::Cobs | WireError::TooShort { .. } => self.counters.framing_errors += 1,
                _ => self.counters.decode_errors += 1,
            },
        }
        Ok(result)
    }
}

impl<In, Out: Serialize> Encoder<Out> for FrameCodec<In, Out> {
    type Error = io::Error;

    fn encode(&mut self, msg: Out, dst: &mut BytesMut) -> io::Result<()> {
        let env = Envelope { seq: self.tx_seq, msg };
        let mut buf = [0u8; MAX_FRAME_LEN];
        let n = encode_frame(&env, &mut buf).map_err(|e| io::Error::new(io::ErrorKind::InvalidInput, e))?;
        dst.extend_from_slice(&buf[..n]);
        self.tx_seq = self.tx_seq.next();
        self.counters.frames_tx += 1;
        self.counters.bytes_tx += n as u64;
        Ok(())
    }
}
