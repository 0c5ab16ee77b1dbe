//! Repair of a recording a killed station left unfinished.

use super::*;

/// Rewrite an unfinished recording so ordinary readers open it: every message that can be
/// read (up to the last flushed chunk) goes into a new, finished file that replaces it.
/// Returns the number of messages kept.
pub fn repair(path: &Path) -> Result<usize, String> {
    let bytes = std::fs::read(path).map_err(|e| format!("reading {}: {e}", path.display()))?;
    let tmp = path.with_extension("mcap.repair");
    let file = File::create(&tmp).map_err(|e| e.to_string())?;
    let mut w = mcap::WriteOptions::new()
        .compression(Some(mcap::Compression::Zstd))
        .compression_threads(0)
        .create(BufWriter::new(file))
        .map_err(|e| e.to_string())?;
    let mut kept = 0;
    let mut channels: HashMap<u16, u16> = HashMap::new();
    let options = enumset::EnumSet::only(mcap::read::Options::IgnoreEndMagic);
    for m in mcap::MessageStream::new_with_options(&bytes, options).map_err(|e| e.to_string())? {
        // A truncated tail (the chunk that was open at the kill) ends the stream with an
        // error: keep everything before it.
        let Ok(msg) = m else { break };
        let cid = match channels.get(&msg.channel.id) {
            Some(c) => *c,
            None => {
                let sid = match &msg.channel.schema {
                    Some(s) => w.add_schema(&s.name, &s.encoding, &s.data).map_err(|e| e.to_string())?,
                    None => 0,
                };
                let c = w
                    .add_channel(
                        sid,
                        &msg.channel.topic,
                        &msg.channel.message_encoding,
                        &msg.channel.metadata,
                    )
                    .map_err(|e| e.to_string())?;
                channels.insert(msg.channel.id, c);
                c
            }
        };
        let header = mcap::records::MessageHeader {
            channel_id: cid,
            sequence: msg.sequence,
            log_time: msg.log_time,
            publish_time: msg.publish_time,
        };
        w.write_to_known_channel(&header, &msg.data).map_err(|e| e.to_string())?;
        kept += 1;
    }
    w.finish().map_err(|e| e.to_string())?;
    drop(w);
    std::fs::rename(&tmp, path).map_err(|e| e.to_string())?;
    Ok(kept)
}
