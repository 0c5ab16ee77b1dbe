//! Encode + decode of one full telemetry frame, side by side with the `mavlink` crate (v2
//! framing, common dialect). Our telemetry message is 147 bytes, mostly `f32`s; the closest
//! MAVLink message is ACTUATOR_OUTPUT_STATUS (140-byte payload, 32 `f32`s), and two more
//! bracket it: CONTROL_SYSTEM_STATE (100 B) and ODOMETRY (228 B).
//! Both sides encode into a reused buffer and decode from bytes with full checking (CRC,
//! message parse). Also prints bytes on the wire for each.
//!
//! `cargo bench -p protocol --bench codec`

use criterion::{Criterion, criterion_group, criterion_main};
use mavlink::dialects::common::{
    ACTUATOR_OUTPUT_STATUS_DATA, CONTROL_SYSTEM_STATE_DATA, MavMessage, ODOMETRY_DATA,
};
use mavlink::{MAVLinkV2MessageRaw, MavHeader, MavlinkVersion, Message};
use protocol::codec::{RobotCodec, StationCodec};
use protocol::*;
use std::hint::black_box;
use tokio_util::codec::{Decoder, Encoder};

fn ours_core(env: &Envelope<Uplink>, buf: &mut [u8; MAX_FRAME_LEN]) -> Envelope<Uplink> {
    let n = encode_frame(env, buf).unwrap();
    decode_frame::<Uplink>(&mut buf[..n - 1]).unwrap()
}

fn mav_roundtrip(
    header: MavHeader,
    msg: &MavMessage,
    raw: &mut MAVLinkV2MessageRaw,
    rx: &mut MAVLinkV2MessageRaw,
) -> MavMessage {
    raw.serialize_message(header, msg);
    // The receiving side: bytes land in its own frame buffer, then CRC check and parse.
    let bytes = raw.raw_bytes();
    rx.as_mut_slice()[..bytes.len()].copy_from_slice(bytes);
    assert!(rx.has_valid_crc::<MavMessage>());
    MavMessage::parse(MavlinkVersion::V2, rx.message_id(), rx.payload()).unwrap()
}

fn control_system_state() -> MavMessage {
    let mut d = CONTROL_SYSTEM_STATE_DATA::DEFAULT;
    d.time_usec = 60_000_000;
    let v = [0.1f32, -0.2, 9.81, 0.05, 0.0, 0.01, 12.5, 0.3, -0.1, 0.05];
    (d.x_acc, d.y_acc, d.z_acc, d.x_vel, d.y_vel, d.z_vel, d.x_pos, d.y_pos, d.z_pos, d.airspeed) =
        (v[0], v[1], v[2], v[3], v[4], v[5], v[6], v[7], v[8], v[9]);
    d.vel_variance = [0.01, 0.02, 0.03];
    d.pos_variance = [0.1, 0.2, 0.3];
    d.q = [1.0, 0.001, 0.002, 0.003];
    (d.roll_rate, d.pitch_rate, d.yaw_rate) = (0.01, 0.02, 0.03);
    MavMessage::CONTROL_SYSTEM_STATE(d)
}

fn actuator_output_status() -> MavMessage {
    let mut d = ACTUATOR_OUTPUT_STATUS_DATA::DEFAULT;
    d.time_usec = 60_000_000;
    d.active = 0x3f;
    d.actuator = core::array::from_fn(|i| 1000.0 + 12.5 * i as f32);
    MavMessage::ACTUATOR_OUTPUT_STATUS(d)
}

fn odometry() -> MavMessage {
    let mut d = ODOMETRY_DATA::DEFAULT;
    d.time_usec = 60_000_000;
    (d.x, d.y, d.z) = (12.5, 0.1, -0.2);
    d.q = [1.0, 0.001, 0.002, 0.003];
    (d.vx, d.vy, d.vz, d.rollspeed, d.pitchspeed, d.yawspeed) = (0.05, 0.0, 0.01, 0.01, 0.02, 0.03);
    d.pose_covariance = core::array::from_fn(|i| 0.01 * (i + 1) as f32);
    d.velocity_covariance = core::array::from_fn(|i| 0.02 * (i + 1) as f32);
    MavMessage::ODOMETRY(d)
}

fn bench(c: &mut Criterion) {
    let env = Envelope { seq: Seq(1234), msg: Uplink::Telemetry(vectors::telemetry()) };
    let mut buf = [0u8; MAX_FRAME_LEN];
    let ours_len = encode_frame(&env, &mut buf).unwrap();
    let ours_msg = postcard::to_allocvec(&vectors::telemetry()).unwrap().len();

    let header = MavHeader { system_id: 1, component_id: 1, sequence: 42 };
    let mut raw = MAVLinkV2MessageRaw::new();
    let mut rx = MAVLinkV2MessageRaw::new();
    let css = control_system_state();
    let odo = odometry();
    let aos = actuator_output_status();
    for (name, m) in [("ACTUATOR_OUTPUT_STATUS", &aos), ("CONTROL_SYSTEM_STATE", &css), ("ODOMETRY", &odo)] {
        raw.serialize_message(header, m);
        let wire = raw.raw_bytes().len();
        let payload = raw.payload_length() as usize;
        println!(
            "wire: mavlink v2 {name}: payload {payload} B, frame {wire} B, overhead {} B",
            wire - payload
        );
    }
    println!(
        "wire: ours telemetry: message {ours_msg} B, frame {ours_len} B, overhead {} B",
        ours_len - ours_msg
    );

    let mut g = c.benchmark_group("telemetry_frame_encode_decode");
    g.bench_function("ours_core_147B", |b| b.iter(|| black_box(ours_core(black_box(&env), &mut buf))));
    let mut tx = RobotCodec::new();
    let mut rxc = StationCodec::new();
    let mut wire = bytes::BytesMut::with_capacity(4096);
    g.bench_function("ours_tokio_codec_147B", |b| {
        b.iter(|| {
            tx.encode(black_box(env.msg.clone()), &mut wire).unwrap();
            black_box(rxc.decode(&mut wire).unwrap().unwrap().unwrap())
        })
    });
    g.bench_function("mavlink_actuator_output_status_140B", |b| {
        b.iter(|| black_box(mav_roundtrip(header, black_box(&aos), &mut raw, &mut rx)))
    });
    g.bench_function("mavlink_control_system_state_100B", |b| {
        b.iter(|| black_box(mav_roundtrip(header, black_box(&css), &mut raw, &mut rx)))
    });
    g.bench_function("mavlink_odometry_228B", |b| {
        b.iter(|| black_box(mav_roundtrip(header, black_box(&odo), &mut raw, &mut rx)))
    });
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
