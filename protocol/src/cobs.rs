//! COBS (Cheshire & Baker, 1999), standard form.
//!
//! The `cobs` crate works byte by byte through a state machine; on a 150-byte telemetry
//! frame that was more than half of the whole codec's time. Every frame of this protocol but
//! the longest fits in one COBS block size (under 254 bytes, so no 0xFF codes), and for those
//! encoding is one copy plus a backward pass that turns each zero into the distance to the
//! next, and decoding is the reverse. Longer inputs take the general run-at-a-time path. Both
//! are checked against the `cobs` crate as an oracle by the property tests (identical output
//! for every input; each decodes the other's output).

/// Worst-case encoded length of `len` bytes (without the delimiter).
pub const fn max_encoded_len(len: usize) -> usize {
    len + len / 254 + 1
}

/// Encode `src` into `dst` (no delimiter); returns the encoded length.
///
/// # Panics
/// If `dst` is shorter than [`max_encoded_len`]`(src.len())`.
pub fn encode(src: &[u8], dst: &mut [u8]) -> usize {
    assert!(dst.len() >= max_encoded_len(src.len()), "COBS output buffer too small");
    let n = src.len();
    if n < 254 {
        dst[1..n + 1].copy_from_slice(src);
        encode_shifted(&mut dst[..n + 1]);
        return n + 1;
    }
    let (mut r, mut w) = (0, 0);
    loop {
        let rest = &src[r..];
        let lim = rest.len().min(254);
        match rest[..lim].iter().position(|&b| b == 0) {
            Some(i) => {
                dst[w] = (i + 1) as u8;
                dst[w + 1..w + 1 + i].copy_from_slice(&rest[..i]);
                w += 1 + i;
                r += i + 1;
            }
            None if lim == 254 => {
                dst[w] = 0xFF;
                dst[w + 1..w + 255].copy_from_slice(&rest[..254]);
                w += 255;
                r += 254;
                if r == src.len() {
                    return w;
                }
            }
            None => {
                dst[w] = (lim + 1) as u8;
                dst[w + 1..w + 1 + lim].copy_from_slice(rest);
                return w + 1 + lim;
            }
        }
    }
}

/// Encode in place the `buf.len() - 1 < 254` data bytes held in `buf[1..]`; `buf[0]` is
/// free for the first code byte. Lets a caller serialise straight into its output buffer.
///
/// One block size: link each zero to the next. Zeros are found eight bytes at a time:
/// float-heavy telemetry is full of unpredictable zeros, and a byte loop's branch mispredicts
/// cost more than the whole copy.
///
/// # Panics
/// If `buf` is empty or longer than 254 bytes.
pub fn encode_shifted(buf: &mut [u8]) {
    let n = buf.len() - 1;
    assert!(n < 254, "encode_shifted takes at most 253 data bytes");
    let mut prev = 0;
    let mut base = 1;
    while base + 8 <= n + 1 {
        let c = &buf[base..base + 8];
        let w = u64::from_le_bytes([c[0], c[1], c[2], c[3], c[4], c[5], c[6], c[7]]);
        let mut m = zero_bytes(w);
        while m != 0 {
            let at = base + (m.trailing_zeros() / 8) as usize;
            buf[prev] = (at - prev) as u8;
            prev = at;
            m &= m - 1;
        }
        base += 8;
    }
    for at in base..=n {
        if buf[at] == 0 {
            buf[prev] = (at - prev) as u8;
            prev = at;
        }
    }
    buf[prev] = (n + 1 - prev) as u8;
}

/// The high bit of each byte of `w` that is zero, exactly (no borrow between bytes).
#[inline]
const fn zero_bytes(w: u64) -> u64 {
    const LOW7: u64 = 0x7f7f_7f7f_7f7f_7f7f;
    !(((w & LOW7).wrapping_add(LOW7)) | w | LOW7)
}

/// Decode in place; returns the decoded length, or `None` if the code bytes are invalid
/// (a zero code, or a block running past the end). `buf` must hold no 0x00 data bytes — the
/// deframer guarantees that by splitting at every 0x00.
pub fn decode_in_place(buf: &mut [u8]) -> Option<usize> {
    let r = decode_in_place_range(buf)?;
    let n = r.len();
    buf.copy_within(r, 0);
    Some(n)
}

/// Decode in place without moving the result to the front: returns where the decoded bytes
/// now are (`1..len` for inputs of one block size, `0..n` otherwise).
pub fn decode_in_place_range(buf: &mut [u8]) -> Option<core::ops::Range<usize>> {
    let len = buf.len();
    if len == 0 {
        return Some(0..0);
    }
    if len <= 254 {
        // One block size (a 0xFF code cannot fit, so it is invalid here): follow the chain
        // of codes, turning each later code into the zero it stands for, then drop the first.
        let mut i = 0;
        let mut code = buf[0] as usize;
        loop {
            if code == 0 || i + code > len {
                return None;
            }
            let next = i + code;
            if next == len {
                break;
            }
            code = buf[next] as usize;
            buf[next] = 0;
            i = next;
        }
        return Some(1..len);
    }
    let (mut r, mut w) = (0, 0);
    while r < buf.len() {
        let code = buf[r] as usize;
        if code == 0 || r + code > buf.len() {
            return None;
        }
        buf.copy_within(r + 1..r + code, w);
        w += code - 1;
        r += code;
        if code < 0xFF && r < buf.len() {
            buf[w] = 0;
            w += 1;
        }
    }
    Some(0..w)
}
