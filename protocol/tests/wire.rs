//! The wire format: WIRE.md's vectors, round trips, corruption, resynchronisation, limits.

use proptest::prelude::*;
use protocol::frame::{Deframed, Deframer};
use protocol::vectors::{self, Vector};
use protocol::*;

fn encode<M: serde::Serialize>(env: &Envelope<M>) -> Vec<u8> {
    let mut buf = [0u8; MAX_FRAME_LEN];
    let n = encode_frame(env, &mut buf).expect("encodes");
    buf[..n].to_vec()
}

/// Every frame a byte stream holds, decoded (errors included), in order.
fn deframe_all<M: serde::de::DeserializeOwned>(stream: &[u8]) -> Vec<Result<Envelope<M>, WireError>> {
    let mut d = Deframer::new();
    let mut out = Vec::new();
    let mut owned = stream.to_vec();
    let mut rest = &mut owned[..];
    while !rest.is_empty() {
        let (used, found) = d.feed(rest);
        match found {
            Deframed::NeedMore => {}
            Deframed::Frame(f) => out.push(decode_frame(f)),
            Deframed::Oversize { len } => out.push(Err(WireError::Oversize { len, max: MAX_FRAME_LEN })),
        }
        assert!(d.pending() < MAX_FRAME_LEN, "deframer buffers at most one frame");
        rest = &mut rest[used..];
    }
    out
}

/// `(name, bytes)` of every ```hex block in WIRE.md.
fn wire_md_vectors() -> Vec<(String, Vec<u8>)> {
    let md = include_str!("../WIRE.md");
    let mut out = Vec::new();
    let mut lines = md.lines();
    while let Some(line) = lines.next() {
        if let Some(name) = line.strip_prefix("```hex ") {
            let mut bytes = Vec::new();
            for l in lines.by_ref() {
                if l.starts_with("```") {
                    break;
                }
                for tok in l.split_whitespace() {
                    bytes.push(
                        u8::from_str_radix(tok, 16)
                            .unwrap_or_else(|_| panic!("bad hex {tok:?} in vector {name}")),
                    );
                }
            }
            out.push((name.trim().to_owned(), bytes));
        }
    }
    out
}

#[test]
fn every_wire_md_vector_decodes_and_reencodes_byte_for_byte() {
    let doc = wire_md_vectors();
    let expected = vectors::all();
    assert_eq!(doc.len(), expected.len(), "WIRE.md has a vector for every entry of vectors::all()");
    for (name, v) in expected {
        let (_, bytes) =
            doc.iter().find(|(n, _)| n == name).unwrap_or_else(|| panic!("WIRE.md lacks vector {name}"));
        let (last, body) = bytes.split_last().expect("vector not empty");
        assert_eq!(*last, 0x00, "vector {name} ends with the delimiter");
        let mut body = body.to_vec();
        match &v {
            Vector::Down(e) => {
                let got: Envelope<Downlink> =
                    decode_frame(&mut body).unwrap_or_else(|err| panic!("{name}: {err}"));
                assert_eq!(&got, e, "{name} decodes to its message");
                assert_eq!(&encode(&got), bytes, "{name} re-encodes byte for byte");
            }
            Vector::Up(e) => {
                let got: Envelope<Uplink> =
                    decode_frame(&mut body).unwrap_or_else(|err| panic!("{name}: {err}"));
                assert_eq!(&got, e, "{name} decodes to its message");
                assert_eq!(&encode(&got), bytes, "{name} re-encodes byte for byte");
            }
        }
    }
}

#[test]
fn wire_md_states_the_current_fingerprint_and_limits() {
    let md = include_str!("../WIRE.md");
    assert!(
        md.contains(&format!("{}", SCHEMA_FINGERPRINT)),
        "WIRE.md names fingerprint {SCHEMA_FINGERPRINT}"
    );
    assert!(md.contains(&format!("{MAX_FRAME_LEN} bytes")), "WIRE.md states the maximum frame size");
}

#[test]
fn crc_is_the_standard_crc32() {
    // The check value of CRC-32/ISO-HDLC.
    assert_eq!(frame::crc32(b"123456789"), 0xCBF4_3926);
}

#[test]
fn telemetry_overhead_is_within_mavlink_v2s_twelve_bytes() {
    let env = Envelope { seq: Seq(u32::MAX), msg: Uplink::Telemetry(vectors::telemetry()) };
    let frame = encode(&env);
    let message = postcard::to_allocvec(&vectors::telemetry()).unwrap();
    let overhead = frame.len() - message.len();
    assert!(overhead <= 12, "overhead {overhead} bytes with the longest sequence number");
}

#[test]
fn every_single_bit_flip_of_a_telemetry_frame_is_rejected() {
    let env = Envelope { seq: Seq(77), msg: Uplink::Telemetry(vectors::telemetry()) };
    let frame = encode(&env);
    for bit in 0..frame.len() * 8 {
        let mut bad = frame.clone();
        bad[bit / 8] ^= 1 << (bit % 8);
        for r in deframe_all::<Uplink>(&bad) {
            assert!(r.is_err(), "flip of bit {bit} was accepted as {r:?}");
        }
    }
}

#[test]
fn oversize_frame_is_dropped_without_unbounded_buffering_and_the_next_frame_survives() {
    let good = Envelope { seq: Seq(1), msg: Uplink::Telemetry(vectors::telemetry()) };
    let mut stream = vec![0x55u8; 100_000];
    stream.push(0);
    stream.extend(encode(&good));
    let got = deframe_all::<Uplink>(&stream);
    assert_eq!(got.len(), 2);
    assert!(matches!(got[0], Err(WireError::Oversize { len: 100_001, max: MAX_FRAME_LEN })), "{:?}", got[0]);
    assert_eq!(got[1].as_ref().unwrap(), &good);
}

#[test]
fn a_frame_of_exactly_the_maximum_is_accepted_and_one_more_byte_is_not() {
    // Frames are small in practice; check the boundary on the deframer itself.
    let mut d = Deframer::new();
    let mut max = vec![1u8; MAX_FRAME_LEN - 1];
    max.push(0);
    assert!(matches!(d.feed(&mut max).1, Deframed::Frame(f) if f.len() == MAX_FRAME_LEN - 1));
    let mut over = vec![1u8; MAX_FRAME_LEN];
    over.push(0);
    assert!(matches!(d.feed(&mut over).1, Deframed::Oversize { len } if len == MAX_FRAME_LEN + 1));
    // The same limits when the frame arrives byte by byte (through the internal buffer).
    for (frame, ok) in [(&mut max, true), (&mut over, false)] {
        let last = frame.len() - 1;
        for b in frame[..last].iter_mut() {
            assert!(matches!(d.feed(core::slice::from_mut(b)).1, Deframed::NeedMore));
            assert!(d.pending() < MAX_FRAME_LEN);
        }
        let got = d.feed(&mut frame[last..]).1;
        assert_eq!(matches!(got, Deframed::Frame(_)), ok, "{got:?}");
    }
}

#[test]
fn frames_split_anywhere_decode_the_same() {
    let a = Envelope { seq: Seq(5), msg: Uplink::Telemetry(vectors::telemetry()) };
    let b = Envelope { seq: Seq(6), msg: Uplink::Ack(Ack { id: CommandId(1), status: AckStatus::Done }) };
    let mut stream = encode(&a);
    stream.extend(encode(&b));
    for cut in 0..stream.len() {
        let mut d = Deframer::new();
        let mut bytes = stream.clone();
        let (head, tail) = bytes.split_at_mut(cut);
        let mut got = Vec::new();
        for part in [head, tail] {
            let mut rest = part;
            while !rest.is_empty() {
                let (used, found) = d.feed(rest);
                if let Deframed::Frame(f) = found {
                    got.push(decode_frame::<Uplink>(f).unwrap());
                }
                rest = &mut rest[used..];
            }
        }
        assert_eq!(got, [a.clone(), b.clone()], "cut at {cut}");
    }
}

#[test]
fn encoding_into_a_tight_buffer_gives_the_same_bytes() {
    // A buffer too small for the in-place fast path takes the general one.
    let env = Envelope { seq: Seq(1234), msg: Uplink::Telemetry(vectors::telemetry()) };
    let fast = encode(&env);
    let mut tight = vec![0u8; 200];
    let n = encode_frame(&env, &mut tight).unwrap();
    assert_eq!(&tight[..n], &fast[..]);
    let mut tiny = [0u8; 20];
    assert!(matches!(encode_frame(&env, &mut tiny), Err(WireError::BufferTooSmall { have: 20, .. })));
}

#[test]
fn handshake_mismatch_names_both_sides() {
    let other = Hello { version: PROTOCOL_VERSION + 1, schema: Fingerprint(0xdead_beef) };
    let err = check_hello(&other).unwrap_err();
    let text = err.to_string();
    assert!(text.contains(&format!("station speaks v{}", PROTOCOL_VERSION + 1)), "{text}");
    assert!(text.contains(&format!("robot speaks v{PROTOCOL_VERSION}")), "{text}");
    assert!(text.contains("0x00000000deadbeef") && text.contains(&SCHEMA_FINGERPRINT.to_string()), "{text}");
    assert!(!HelloAck::answer(&other).accepted);

    // Same version, different schema: still refused.
    let ack = HelloAck { version: PROTOCOL_VERSION, schema: Fingerprint(1), accepted: true };
    let err = check_hello_ack(&ack).unwrap_err();
    assert_eq!(err.robot_schema, Fingerprint(1));
    assert_eq!(err.station_schema, SCHEMA_FINGERPRINT);
    assert!(check_hello_ack(&HelloAck::answer(&Hello::ours())).is_ok());
}

#[test]
fn handshake_of_a_future_version_still_decodes() {
    // A v2 station's Hello is variant 0 with the same frozen layout: we can read it to refuse it.
    let future =
        Envelope { seq: Seq(0), msg: Downlink::Hello(Hello { version: 2, schema: Fingerprint(42) }) };
    let mut bytes = encode(&future);
    bytes.pop();
    let got: Envelope<Downlink> = decode_frame(&mut bytes).unwrap();
    assert_eq!(got, future);
}

// ---- property tests ----

/// The reference implementations the fast paths must agree with.
mod oracle {
    pub const CRC: crc::Crc<u32> = crc::Crc::<u32>::new(&crc::CRC_32_ISO_HDLC);
}

fn f32s() -> impl Strategy<Value = f32> {
    any::<f32>()
}

fn failsafes() -> impl Strategy<Value = Failsafes> {
    any::<u16>().prop_map(Failsafes)
}

fn mode() -> impl Strategy<Value = Mode> {
    prop_oneof![Just(Mode::Idle), Just(Mode::Driving), Just(Mode::Stopping), Just(Mode::Failsafe)]
}

fn field() -> impl Strategy<Value = Field> {
    prop_oneof![
        Just(Field::VelocityMS),
        Just(Field::ArmRpm),
        Just(Field::JetPressurePa),
        Just(Field::PreloadCompressionM),
        Just(Field::PreloadNormalForceN),
        Just(Field::ParamValue),
    ]
}

fn command() -> impl Strategy<Value = Command> {
    prop_oneof![
        f32s().prop_map(|v| Command::Drive { velocity_m_s: v }),
        Just(Command::Stop),
        Just(Command::EmergencyStop),
        failsafes().prop_map(|f| Command::ClearFailsafe { failsafes: f }),
        (any::<bool>(), any::<bool>(), f32s()).prop_map(|(front, comp, v)| Command::SetPreload {
            frame: if front { WheelFrame::Front } else { WheelFrame::Rear },
            target: if comp { PreloadTarget::CompressionM(v) } else { PreloadTarget::NormalForceN(v) },
        }),
        f32s().prop_map(|rpm| Command::SetArm { rpm }),
        (any::<bool>(), f32s()).prop_map(|(on, p)| Command::SetJet { on, pressure_pa: p }),
        any::<u16>().prop_map(|id| Command::GetParam { id: ParamId(id) }),
        (any::<u16>(), f32s()).prop_map(|(id, value)| Command::SetParam { id: ParamId(id), value }),
    ]
}

fn downlink() -> impl Strategy<Value = Downlink> {
    prop_oneof![
        (any::<u16>(), any::<u64>())
            .prop_map(|(v, s)| Downlink::Hello(Hello { version: v, schema: Fingerprint(s) })),
        any::<u64>().prop_map(|t| Downlink::Heartbeat(StationHeartbeat { station_time: Micros(t) })),
        (any::<u32>(), any::<u64>())
            .prop_map(|(i, t)| Downlink::Ping(Ping { id: PingId(i), station_time: Micros(t) })),
        (any::<u32>(), command())
            .prop_map(|(i, c)| Downlink::Command(CommandFrame { id: CommandId(i), command: c })),
    ]
}

fn reject() -> impl Strategy<Value = Reject> {
    prop_oneof![
        (field(), f32s(), f32s(), f32s()).prop_map(|(field, value, min, max)| Reject::OutOfRange {
            field,
            value,
            min,
            max
        }),
        failsafes().prop_map(|f| Reject::FailsafeActive { failsafes: f }),
        failsafes().prop_map(|f| Reject::CausePersists { failsafes: f }),
        any::<u16>().prop_map(|i| Reject::UnknownParam { id: ParamId(i) }),
        any::<u16>().prop_map(|i| Reject::ReadOnlyParam { id: ParamId(i) }),
        Just(Reject::Unavailable),
    ]
}

fn wheel() -> impl Strategy<Value = WheelTelemetry> {
    (f32s(), f32s(), f32s(), f32s()).prop_map(|(a, b, c, d)| WheelTelemetry {
        speed_m_s: a,
        torque_nm: b,
        compression_m: c,
        normal_force_n: d,
    })
}

fn telemetry() -> impl Strategy<Value = Telemetry> {
    (
        any::<u64>(),
        prop::array::uniform6(wheel()),
        prop::array::uniform12(f32s()),
        any::<bool>(),
        mode(),
        failsafes(),
    )
        .prop_map(|(t, wheels, f, leak, mode, failsafes)| Telemetry {
            robot_time: Micros(t),
            odometry_m: f[0],
            speed_m_s: f[1],
            wheels,
            roll_rad: f[2],
            pitch_rad: f[3],
            arm_rpm: f[4],
            jet_pressure_pa: f[5],
            supply_voltage_v: f[6],
            supply_power_w: f[7],
            cabin_temp_c: [f[8], f[9]],
            leak,
            mode,
            failsafes,
            slip: f[10],
        })
}

fn event_kind() -> impl Strategy<Value = EventKind> {
    prop_oneof![
        Just(EventKind::Boot),
        failsafes().prop_map(|f| EventKind::FailsafeRaised { failsafes: f }),
        failsafes().prop_map(|f| EventKind::FailsafeCleared { failsafes: f }),
        (mode(), mode()).prop_map(|(from, to)| EventKind::ModeChanged { from, to }),
        any::<u32>().prop_map(|i| EventKind::DuplicateCommand { id: CommandId(i) }),
        Just(EventKind::NotHandshaken),
    ]
}

fn severity() -> impl Strategy<Value = Severity> {
    prop_oneof![
        Just(Severity::Info),
        Just(Severity::Warning),
        Just(Severity::Error),
        Just(Severity::Critical)
    ]
}

fn uplink() -> impl Strategy<Value = Uplink> {
    prop_oneof![
        (any::<u16>(), any::<u64>(), any::<bool>()).prop_map(|(v, s, a)| Uplink::HelloAck(HelloAck {
            version: v,
            schema: Fingerprint(s),
            accepted: a
        })),
        (any::<u64>(), mode(), failsafes()).prop_map(|(t, mode, failsafes)| Uplink::Heartbeat(
            RobotHeartbeat { robot_time: Micros(t), mode, failsafes }
        )),
        (any::<u32>(), any::<u64>(), any::<u64>()).prop_map(|(i, s, r)| Uplink::Pong(Pong {
            id: PingId(i),
            station_time: Micros(s),
            robot_time: Micros(r)
        })),
        (
            any::<u32>(),
            prop_oneof![
                Just(AckStatus::Accepted),
                Just(AckStatus::InProgress),
                Just(AckStatus::Done),
                reject().prop_map(AckStatus::Rejected)
            ]
        )
            .prop_map(|(i, status)| Uplink::Ack(Ack { id: CommandId(i), status })),
        telemetry().prop_map(Uplink::Telemetry),
        (any::<u64>(), severity(), event_kind()).prop_map(|(t, severity, kind)| Uplink::Event(Event {
            robot_time: Micros(t),
            severity,
            kind
        })),
        (any::<u16>(), f32s(), f32s(), f32s(), any::<bool>()).prop_map(|(i, value, min, max, writable)| {
            Uplink::Param(ParamValue { id: ParamId(i), value, min, max, writable })
        }),
    ]
}

/// Round trip by bytes and by Debug text, so NaN payloads (≠ themselves) still compare.
fn round_trips<M>(env: Envelope<M>)
where
    M: serde::Serialize + serde::de::DeserializeOwned + std::fmt::Debug,
{
    let bytes = encode(&env);
    assert!(bytes.len() <= MAX_FRAME_LEN);
    assert_eq!(bytes.iter().filter(|&&b| b == 0).count(), 1, "only the delimiter is zero");
    let mut body = bytes[..bytes.len() - 1].to_vec();
    let back: Envelope<M> = decode_frame(&mut body).expect("decodes");
    assert_eq!(format!("{back:?}"), format!("{env:?}"));
    assert_eq!(encode(&back), bytes);
}

proptest! {
    #[test]
    fn every_downlink_message_round_trips(seq in any::<u32>(), msg in downlink()) {
        round_trips(Envelope { seq: Seq(seq), msg });
    }

    #[test]
    fn every_uplink_message_round_trips(seq in any::<u32>(), msg in uplink()) {
        round_trips(Envelope { seq: Seq(seq), msg });
    }

    #[test]
    fn garbage_costs_at_most_the_frames_it_touches(
        msgs in prop::collection::vec(uplink(), 1..12),
        garbage in prop::collection::vec((any::<usize>(), prop::collection::vec(any::<u8>(), 1..64)), 0..6),
    ) {
        let frames: Vec<Vec<u8>> = msgs.iter().enumerate()
            .map(|(i, m)| encode(&Envelope { seq: Seq(i as u32), msg: m.clone() }))
            .collect();
        // Garbage goes in front of frame `at`: it can spoil that frame and only that one
        // (a 0x00 inside it ends it early: then it spoils nothing but itself).
        let mut touched = vec![false; frames.len()];
        let mut inserts: Vec<Vec<u8>> = vec![Vec::new(); frames.len() + 1];
        for (at, g) in &garbage {
            let at = at % (frames.len() + 1);
            if at < frames.len() { touched[at] = true; }
            inserts[at].extend_from_slice(g);
        }
        let mut stream = Vec::new();
        for (i, f) in frames.iter().enumerate() {
            stream.extend_from_slice(&inserts[i]);
            stream.extend_from_slice(f);
        }
        stream.extend_from_slice(&inserts[frames.len()]);
        stream.push(0); // flush trailing garbage
        let got: Vec<Envelope<Uplink>> = deframe_all::<Uplink>(&stream).into_iter().filter_map(Result::ok).collect();
        for (i, m) in msgs.iter().enumerate() {
            let want = Envelope { seq: Seq(i as u32), msg: m.clone() };
            let seen = got.iter().any(|g| format!("{g:?}") == format!("{want:?}"));
            if !touched[i] {
                prop_assert!(seen, "untouched frame {} lost", i);
            }
        }
        // Nothing was invented: every decoded envelope is one that was sent.
        for g in &got {
            let sent = msgs.iter().enumerate().any(|(i, m)| g.seq == Seq(i as u32) && format!("{:?}", g.msg) == format!("{:?}", m));
            prop_assert!(sent, "invented frame {:?}", g);
        }
    }

    #[test]
    fn crc_agrees_with_the_crc_crate(data in prop::collection::vec(any::<u8>(), 0..1200)) {
        prop_assert_eq!(frame::crc32(&data), oracle::CRC.checksum(&data));
    }

    #[test]
    fn cobs_agrees_with_the_cobs_crate(
        data in prop_oneof![
            prop::collection::vec(any::<u8>(), 0..600),
            // Long zero-free runs exercise the 0xFF blocks.
            prop::collection::vec(1u8..=255, 0..800),
            prop::collection::vec(prop_oneof![Just(0u8), 1u8..=255], 0..600),
        ],
    ) {
        let mut ours = vec![0u8; protocol::cobs::max_encoded_len(data.len())];
        let n = protocol::cobs::encode(&data, &mut ours);
        let reference = ::cobs::encode_vec(&data);
        prop_assert_eq!(&ours[..n], &reference[..]);
        let mut back = reference.clone();
        let m = protocol::cobs::decode_in_place(&mut back).expect("decodes the reference encoding");
        prop_assert_eq!(&back[..m], &data[..]);
    }

    #[test]
    fn cobs_decoder_rejects_what_the_cobs_crate_rejects(
        data in prop::collection::vec(1u8..=255, 1..600),
    ) {
        // Zero-free inputs, as the deframer hands them over.
        let mut ours = data.clone();
        let got = protocol::cobs::decode_in_place(&mut ours);
        let reference = ::cobs::decode_vec(&data);
        match (got, reference) {
            (Some(n), Ok(r)) => prop_assert_eq!(&ours[..n], &r[..]),
            (None, Err(_)) => {}
            (g, r) => prop_assert!(false, "ours {:?} vs cobs crate {:?}", g, r.map(|v| v.len())),
        }
    }

    #[test]
    fn decoder_never_panics_on_arbitrary_bytes(bytes in prop::collection::vec(any::<u8>(), 0..2048)) {
        let _ = deframe_all::<Uplink>(&bytes);
        let _ = deframe_all::<Downlink>(&bytes);
    }
}
