//! A recording checked before it is copied: its summary, every CRC, the chunk and message
//! indexes, the messages counted against the summary's and the station's rows.

/// A chunk unpacks to at most this many times its packed size (zstd on telemetry does some
/// 10) ...
pub(super) const MAX_CHUNK_RATIO: u64 = 1000;
/// ... and at most this (the recorder's chunks are a few MiB).
pub(super) const MAX_CHUNK_BYTES: u64 = 1 << 30;

/// A recording checked whole: its summary read, every chunk's CRC, every message decoded, and
/// their count against the summary's and the row's (`expected`). Returns the count.
pub fn verify(bytes: &[u8], expected: Option<i64>) -> Result<u64, String> {
    // First the records as they lie, nothing unpacked: a chunk that claims more than it can
    // hold (a flipped bit in its header) would have the reader ask for terabytes, which ends
    // the process rather than failing.
    for (i, r) in
        mcap::read::LinearReader::new(bytes).map_err(|e| format!("it cannot be read ({e})"))?.enumerate()
    {
        if let mcap::records::Record::Chunk { header, data } =
            r.map_err(|e| format!("record {} cannot be read ({e})", i + 1))?
        {
            let most = (data.len() as u64).saturating_mul(MAX_CHUNK_RATIO).clamp(1 << 20, MAX_CHUNK_BYTES);
            if header.compressed_size != data.len() as u64 || header.uncompressed_size > most {
                return Err(format!(
                    "record {}: a chunk of {} bytes that says it unpacks to {} (at most {most})",
                    i + 1,
                    data.len(),
                    header.uncompressed_size
                ));
            }
        }
    }
    let summary = mcap::Summary::read(bytes)
        .map_err(|e| format!("its summary cannot be read ({e})"))?
        .ok_or("it has no summary (never finished)")?;
    let n = count_messages(bytes)?;
    if let Some(stats) = &summary.stats
        && stats.message_count != n
    {
        return Err(format!("it holds {n} messages; its summary says {}", stats.message_count));
    }
    // The index as a reader that seeks uses it: each chunk where its index says, its messages
    // within the chunk's times and as many as its message index lists; together, all of them.
    let mut indexed = 0u64;
    let within = |at: u64, len: u64| at.checked_add(len).is_some_and(|end| end <= bytes.len() as u64);
    for (i, idx) in summary.chunk_indexes.iter().enumerate() {
        let what = |e: mcap::McapError| format!("chunk {} (of its index) cannot be read ({e})", i + 1);
        if !within(idx.chunk_start_offset, idx.chunk_length)
            || idx.message_index_offsets.values().any(|o| !within(*o, idx.message_index_length))
        {
            return Err(format!("chunk {}: its index points outside the file", i + 1));
        }
        let mut in_chunk = 0u64;
        for m in summary.stream_chunk(bytes, idx).map_err(what)? {
            let m = m.map_err(what)?;
            if m.log_time < idx.message_start_time || m.log_time > idx.message_end_time {
                return Err(format!(
                    "chunk {}: a message at {} ns outside its index's times",
                    i + 1,
                    m.log_time
                ));
            }
            in_chunk += 1;
        }
        if !idx.message_index_offsets.is_empty() {
            let listed: usize =
                summary.read_message_indexes(bytes, idx).map_err(what)?.values().map(Vec::len).sum();
            if listed as u64 != in_chunk {
                return Err(format!(
                    "chunk {}: its message index lists {listed} of its {in_chunk} messages",
                    i + 1
                ));
            }
        }
        indexed += in_chunk;
    }
    if !summary.chunk_indexes.is_empty() && indexed != n {
        return Err(format!("its chunk index reaches {indexed} of its {n} messages"));
    }
    check_data_crc(bytes)?;
    if let Some(e) = expected
        && u64::try_from(e).ok() != Some(n)
    {
        return Err(format!("it holds {n} messages; the station recorded {e}"));
    }
    Ok(n)
}

/// Every record read in order, chunks unpacked, with every CRC the file carries checked (each
/// chunk's, the data section's, the summary's) and no record longer than the file allowed (a
/// garbled length would otherwise have the reader ask for terabytes); the messages counted.
pub(super) fn count_messages(bytes: &[u8]) -> Result<u64, String> {
    use mcap::sans_io::{LinearReadEvent, LinearReader, LinearReaderOptions};
    let opts = LinearReaderOptions::default()
        .with_validate_chunk_crcs(true)
        .with_validate_data_section_crc(true)
        .with_validate_summary_section_crc(true)
        .with_record_length_limit(bytes.len().max(16 << 20));
    let mut reader = LinearReader::new_with_options(opts);
    let (mut fed, mut n, mut records) = (0usize, 0u64, 0u64);
    while let Some(event) = reader.next_event() {
        let need = match event.map_err(|e| format!("record {} cannot be read ({e})", records + 1))? {
            LinearReadEvent::ReadRequest(need) => need,
            LinearReadEvent::Record { opcode, .. } => {
                records += 1;
                if opcode == mcap::records::op::MESSAGE {
                    n += 1;
                }
                continue;
            }
        };
        let take = need.min(bytes.len() - fed);
        if take == 0 {
            return Err(format!("it ends inside record {}", records + 1));
        }
        reader.insert(take).copy_from_slice(&bytes[fed..fed + take]);
        reader.notify_read(take);
        fed += take;
    }
    Ok(n)
}

/// The data section's CRC (in its DataEnd record, just before the summary) against the bytes,
/// when the writer recorded one.
pub(super) fn check_data_crc(bytes: &[u8]) -> Result<(), String> {
    // The footer: opcode, length, summary start, summary offset start, summary CRC; then magic.
    const FOOTER: usize = 1 + 8 + 8 + 8 + 4;
    let n = bytes.len();
    if n < FOOTER + 8 {
        return Err("it is too short for a footer".into());
    }
    let footer = &bytes[n - 8 - FOOTER..n - 8];
    let summary_start = u64::from_le_bytes(footer[9..17].try_into().expect("8 bytes")) as usize;
    if summary_start == 0 {
        return Ok(());
    }
    // DataEnd: opcode 0x0F, length 4, the CRC.
    let Some(at) = summary_start.checked_sub(1 + 8 + 4) else {
        return Err("its footer's summary offset is wrong".into());
    };
    if bytes.get(at) != Some(&0x0F) {
        return Err("its footer's summary offset does not follow the data's end".into());
    }
    let Some(data_end) = bytes.get(at..at + 13) else {
        return Err("its footer's summary offset is wrong".into());
    };
    let crc = u32::from_le_bytes(data_end[9..13].try_into().expect("4 bytes"));
    if crc != 0 && crc32fast::hash(&bytes[..at]) != crc {
        return Err("its data section's CRC does not match".into());
    }
    Ok(())
}
