//! Every input the fuzzers (scripts/fuzz) ever crashed on, replayed: each is kept in
//! fuzz/regressions/<target>/ and must now decode to a message or a counted error.

use bytes::BytesMut;
use protocol::codec::{RobotCodec, StationCodec};
use protocol::{Downlink, Uplink, decode_frame};
use tokio_util::codec::Decoder;

fn inputs(target: &str) -> Vec<(String, Vec<u8>)> {
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../fuzz/regressions").join(target);
    let mut out = Vec::new();
    for e in std::fs::read_dir(&dir).unwrap_or_else(|e| panic!("{}: {e}", dir.display())) {
        let path = e.unwrap().path();
        if path.file_name().is_some_and(|n| n.to_string_lossy().starts_with('.')) {
            continue;
        }
        out.push((path.display().to_string(), std::fs::read(&path).unwrap()));
    }
    out
}

/// The fuzzers' seeds, WIRE.md's frames: each decodes in its own direction (and the replay
/// below has something to replay before any crash was kept).
#[test]
fn the_seed_frames_of_wire_md_decode() {
    let text =
        std::fs::read_to_string(std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("WIRE.md")).unwrap();
    let mut n = 0;
    for block in text.split("```hex ").skip(1) {
        let (name, rest) = block.split_once('\n').unwrap();
        let hex: String = rest.split("```").next().unwrap().split_whitespace().collect();
        let bytes: Vec<u8> =
            (0..hex.len()).step_by(2).map(|i| u8::from_str_radix(&hex[i..i + 2], 16).unwrap()).collect();
        let (last, body) = bytes.split_last().unwrap();
        assert_eq!(*last, 0, "{name}");
        let up = decode_frame::<Uplink>(&mut body.to_vec()).is_ok();
        let down = decode_frame::<Downlink>(&mut body.to_vec()).is_ok();
        assert!(up || down, "{name} decodes in neither direction");
        n += 1;
    }
    assert!(n >= 8, "{n} frames in WIRE.md");
}

#[test]
fn the_frame_decoders_inputs_that_once_failed_decode_or_are_refused() {
    let found = inputs("frame");
    for (name, data) in &found {
        let _ = decode_frame::<Uplink>(&mut data.clone());
        let down = decode_frame::<Downlink>(&mut data.clone());
        if name.ends_with("set-bend-nan-centre") {
            // A NaN decodes: it is the robot's to refuse (its firmware checks every value).
            let env = down.expect("a downlink frame");
            assert!(
                matches!(env.msg, Downlink::Command(c) if matches!(c.command, protocol::Command::SetBend { centre_rad, .. } if centre_rad.is_nan())),
                "{env:?}"
            );
        }
        eprintln!("replayed {name}");
    }
    assert!(!found.is_empty(), "the kept inputs are found");
}

#[test]
fn the_codecs_inputs_that_once_failed_are_read_to_the_end() {
    for (name, data) in inputs("stream") {
        let mut station = StationCodec::new();
        let mut buf = BytesMut::from(&data[..]);
        while let Ok(Some(_)) = station.decode(&mut buf) {}
        let mut robot = RobotCodec::new();
        let mut buf = BytesMut::from(&data[..]);
        while let Ok(Some(_)) = robot.decode(&mut buf) {}
        eprintln!("replayed {name}");
    }
}
