/// A small finished recording: two channels, messages over several chunks.
fn recording() -> (Vec<u8>, u64) {
    let mut out = std::io::Cursor::new(Vec::new());
    let mut w = mcap::WriteOptions::new()
        .compression(Some(mcap::Compression::Zstd))
        .chunk_size(Some(512))
        .create(&mut out)
        .unwrap();
    let schema = w.add_schema("t", "jsonschema", br#"{"type":"object"}"#).unwrap();
    let a = w.add_channel(schema, "/a", "json", &Default::default()).unwrap();
    let b = w.add_channel(schema, "/b", "json", &Default::default()).unwrap();
    let mut n = 0;
    for i in 0..60u64 {
        for ch in [a, b] {
            let header = mcap::records::MessageHeader {
                channel_id: ch,
                sequence: i as u32,
                log_time: i * 1000,
                publish_time: i * 1000,
            };
            w.write_to_known_channel(&header, format!("{{\"i\":{i}}}").as_bytes()).unwrap();
            n += 1;
        }
    }
    w.finish().unwrap();
    drop(w);
    (out.into_inner(), n)
}

#[test]
fn a_whole_recording_passes_and_its_count_is_checked() {
    let (bytes, n) = recording();
    assert_eq!(super::verify(&bytes, Some(n as i64)), Ok(n));
    assert!(super::verify(&bytes, Some(n as i64 - 1)).unwrap_err().contains("the station recorded"));
}

/// Found in the suite: a flipped bit in a chunk's header made the reader ask for 2^48
/// bytes, which ends the process (no panic to catch). Every single flipped byte of a
/// recording is an answer here, never an abort, and most are refused.
#[test]
fn every_flipped_byte_is_an_answer_never_an_abort() {
    let (bytes, n) = recording();
    let mut refused = 0;
    for at in 0..bytes.len() {
        let mut b = bytes.clone();
        b[at] ^= 0xff;
        let r = std::panic::catch_unwind(|| super::verify(&b, Some(n as i64)));
        match r {
            Ok(Err(_)) | Err(_) => refused += 1,
            Ok(Ok(_)) => {}
        }
    }
    eprintln!("{refused} of {} flipped bytes refused", bytes.len());
    assert!(refused * 10 >= bytes.len() * 9, "{refused} of {}", bytes.len());
}
