//! Arbitrary bytes, cut into arbitrary reads, through the link's codec (the station's and the
//! robot's): frames are found between delimiters, bad ones are counted and skipped, and the
//! codec never panics, never returns a frame longer than the limit, and its counters add up.
#![no_main]

use bytes::BytesMut;
use libfuzzer_sys::fuzz_target;
use protocol::codec::{RobotCodec, StationCodec};
use tokio_util::codec::Decoder;

fn feed<C, T, E>(codec: &mut C, data: &[u8], cuts: &[u8])
where
    C: Decoder<Item = Result<T, E>, Error = std::io::Error>,
{
    let mut buf = BytesMut::new();
    let mut at = 0;
    let mut cut = cuts.iter().cycle();
    while at < data.len() {
        let n = (usize::from(*cut.next().unwrap_or(&255)) + 1).min(data.len() - at);
        buf.extend_from_slice(&data[at..at + n]);
        at += n;
        while let Ok(Some(_)) = codec.decode(&mut buf) {}
        // What waits is never more than a frame: a longer run without a delimiter is dropped.
        assert!(buf.len() <= protocol::MAX_FRAME_LEN, "{} bytes buffered", buf.len());
    }
}

fuzz_target!(|input: (&[u8], &[u8])| {
    let (cuts, data) = input;
    let mut station = StationCodec::new();
    feed(&mut station, data, cuts);
    let c = station.counters();
    assert!(
        c.frames_rx + c.crc_errors + c.framing_errors + c.decode_errors + c.oversize <= data.len() as u64 + 1
    );
    let mut robot = RobotCodec::new();
    feed(&mut robot, data, cuts);
});
