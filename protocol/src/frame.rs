//! Framing: `COBS(postcard(envelope) ‖ CRC32-LE) ‖ 0x00`, no I/O, no allocation.
//!
//! [`encode_frame`] writes one whole frame into a caller's buffer; [`Deframer`] collects
//! bytes up to each 0x00 with a fixed buffer of [`MAX_FRAME_LEN`] bytes, and
//! [`decode_frame`] checks and decodes one collected frame. A corrupt or oversize frame is
//! reported as a [`WireError`] and costs only itself: the deframer resynchronises at the next
//! delimiter and never buffers more than the maximum.

use crate::{MAX_ENVELOPE_LEN, MAX_FRAME_LEN, msg::Envelope};
use serde::{Serialize, de::DeserializeOwned};

/// CRC-32/ISO-HDLC (the zlib / Ethernet CRC): poly 0x04C11DB7 reflected, init and xorout
/// 0xFFFFFFFF. `crc32fast` picks the carry-less-multiply kernel at run time where the CPU has
/// one (about 4× the `crc` crate's slice-by-16 on a telemetry frame), and a table otherwise.
pub fn crc32(data: &[u8]) -> u32 {
    crc32fast::hash(data)
}

/// The frame delimiter.
pub const DELIMITER: u8 = 0x00;

/// What can be wrong with a frame. Travels nowhere; each side counts its own.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum WireError {
    /// More than [`MAX_FRAME_LEN`] bytes without a delimiter; dropped up to the next one.
    #[error("frame too long: at least {len} bytes, the maximum is {max}")]
    Oversize {
        /// Bytes seen before giving up.
        len: usize,
        /// [`MAX_FRAME_LEN`].
        max: usize,
    },
    /// The COBS code bytes do not describe the frame.
    #[error("invalid COBS encoding")]
    Cobs,
    /// Fewer bytes than an envelope and its CRC need.
    #[error("frame too short: {len} bytes after COBS decoding, at least 6 needed")]
    TooShort {
        /// Decoded length.
        len: usize,
    },
    /// The CRC does not match the body.
    #[error("CRC mismatch: frame says {received:#010x}, body gives {computed:#010x}")]
    Crc {
        /// CRC carried by the frame.
        received: u32,
        /// CRC of the body.
        computed: u32,
    },
    /// The CRC matched but postcard could not decode an envelope.
    #[error("undecodable envelope (CRC good: a schema mismatch or a sender bug)")]
    Deserialize,
    /// The envelope decoded with bytes left over.
    #[error("{extra} bytes after the envelope")]
    TrailingBytes {
        /// How many.
        extra: usize,
    },
    /// The message does not fit in [`MAX_ENVELOPE_LEN`] (a sender-side error).
    #[error("envelope longer than {max} bytes")]
    EnvelopeTooLong {
        /// [`MAX_ENVELOPE_LEN`].
        max: usize,
    },
    /// The caller's output buffer is too small.
    #[error("output buffer too small: {need} bytes needed, {have} given")]
    BufferTooSmall {
        /// Needed (worst case).
        need: usize,
        /// Given.
        have: usize,
    },
}

/// Encode `env` as one complete frame (with its trailing 0x00) into `out`; returns the
/// number of bytes written. `out` of [`MAX_FRAME_LEN`] bytes always suffices.
pub fn encode_frame<M: Serialize>(env: &Envelope<M>, out: &mut [u8]) -> Result<usize, WireError> {
    // Fast path: serialise straight into `out` behind the first code byte and encode in place.
    // It holds whenever body + CRC fit one COBS block (under 254 bytes): every frame but the
    // largest parameter or event bursts, and always telemetry.
    if out.len() >= 255
        && let Ok(body) = postcard::to_slice(env, &mut out[1..250])
    {
        let n = body.len();
        let crc = crc32(&out[1..1 + n]);
        out[1 + n..5 + n].copy_from_slice(&crc.to_le_bytes());
        crate::cobs::encode_shifted(&mut out[..5 + n]);
        out[5 + n] = DELIMITER;
        return Ok(6 + n);
    }
    let mut body = [0u8; MAX_ENVELOPE_LEN + 4];
    let n = postcard::to_slice(env, &mut body[..MAX_ENVELOPE_LEN])
        .map_err(|_| WireError::EnvelopeTooLong { max: MAX_ENVELOPE_LEN })?
        .len();
    let crc = crc32(&body[..n]);
    body[n..n + 4].copy_from_slice(&crc.to_le_bytes());
    let need = crate::cobs::max_encoded_len(n + 4) + 1;
    if out.len() < need {
        return Err(WireError::BufferTooSmall { need, have: out.len() });
    }
    let k = crate::cobs::encode(&body[..n + 4], out);
    out[k] = DELIMITER;
    Ok(k + 1)
}

/// Decode one frame's COBS bytes (everything before its 0x00, without it). Decodes in place,
/// so `frame` is clobbered.
pub fn decode_frame<M: DeserializeOwned>(frame: &mut [u8]) -> Result<Envelope<M>, WireError> {
    if frame.len() + 1 > MAX_FRAME_LEN {
        return Err(WireError::Oversize { len: frame.len() + 1, max: MAX_FRAME_LEN });
    }
    let range = crate::cobs::decode_in_place_range(frame).ok_or(WireError::Cobs)?;
    let decoded = &frame[range];
    let n = decoded.len();
    if n < 6 {
        // seq (≥1 byte) + variant (≥1 byte) + CRC (4 bytes)
        return Err(WireError::TooShort { len: n });
    }
    let (body, crc) = decoded.split_at(n - 4);
    let received = u32::from_le_bytes([crc[0], crc[1], crc[2], crc[3]]);
    let computed = crc32(body);
    if received != computed {
        return Err(WireError::Crc { received, computed });
    }
    let (env, rest) = postcard::take_from_bytes(body).map_err(|_| WireError::Deserialize)?;
    if !rest.is_empty() {
        return Err(WireError::TrailingBytes { extra: rest.len() });
    }
    Ok(env)
}

/// What [`Deframer::feed`] found.
#[derive(Debug, PartialEq, Eq)]
pub enum Deframed<'a> {
    /// All input consumed; no delimiter yet.
    NeedMore,
    /// A complete frame's COBS bytes (without the delimiter), ready for [`decode_frame`].
    Frame(&'a mut [u8]),
    /// A frame overran [`MAX_FRAME_LEN`]; its bytes were dropped up to its delimiter.
    Oversize {
        /// Bytes the frame had.
        len: usize,
    },
}

/// Collects bytes into frames with a fixed buffer. Empty frames (0x00 0x00) are skipped, so a
/// sender may emit a lone 0x00 to flush a receiver's partial frame after a line glitch.
#[derive(Debug)]
pub struct Deframer {
    /// Bytes of the frame being collected.
    buf: [u8; MAX_FRAME_LEN],
    /// How many of `buf` are used.
    len: usize,
    /// Bytes of the current frame beyond `buf`: non-zero means we are discarding an oversize
    /// frame until its delimiter.
    overflow: usize,
}

impl Default for Deframer {
    fn default() -> Self {
        Self::new()
    }
}

impl Deframer {
    /// An empty deframer.
    pub const fn new() -> Self {
        Deframer { buf: [0; MAX_FRAME_LEN], len: 0, overflow: 0 }
    }

    /// Bytes held for a frame not yet complete.
    pub fn pending(&self) -> usize {
        self.len
    }

    /// Feed bytes. Returns how many of `input` were consumed and what was found; call again
    /// with the rest. A returned frame borrows either the internal buffer (a frame that
    /// arrived in pieces) or, when a whole frame lies in `input`, `input` itself, so the
    /// common case decodes in place without a copy.
    pub fn feed<'s>(&'s mut self, input: &'s mut [u8]) -> (usize, Deframed<'s>) {
        let mut i = 0;
        while i < input.len() {
            let Some(p) = memchr::memchr(DELIMITER, &input[i..]) else {
                self.absorb(&input[i..]);
                return (input.len(), Deframed::NeedMore);
            };
            let start = i;
            i += p + 1;
            if self.len == 0 && self.overflow == 0 {
                // The whole frame is in `input`.
                match p {
                    0 => continue, // empty frame: padding
                    p if p < MAX_FRAME_LEN => return (i, Deframed::Frame(&mut input[start..start + p])),
                    p => return (i, Deframed::Oversize { len: p + 1 }),
                }
            }
            self.absorb(&input[start..start + p]);
            let (len, overflow) = (self.len, self.overflow);
            self.len = 0;
            self.overflow = 0;
            if overflow > 0 {
                return (i, Deframed::Oversize { len: len + overflow + 1 });
            }
            return (i, Deframed::Frame(&mut self.buf[..len]));
        }
        (i, Deframed::NeedMore)
    }

    fn absorb(&mut self, bytes: &[u8]) {
        // One byte of the maximum is the delimiter.
        let room = (MAX_FRAME_LEN - 1).saturating_sub(self.len);
        if self.overflow == 0 && bytes.len() <= room {
            self.buf[self.len..self.len + bytes.len()].copy_from_slice(bytes);
            self.len += bytes.len();
        } else {
            self.overflow += bytes.len();
        }
    }
}
