//! The writer thread: the only owner of the open MCAP file (the mcap writer is synchronous);
//! it takes opens, messages and closes from the recorder's queue, flushes a chunk about once
//! a second, rotates by size and counts what it loses.

use super::*;

type FileWriter = mcap::Writer<BufWriter<File>>;

struct Open {
    writer: FileWriter,
    channels: HashMap<Topic, u16>,
    schemas: Vec<(Topic, serde_json::Value)>,
    path: PathBuf,
    /// The file being written (`path`, or its latest part).
    current: PathBuf,
    on_rotate: Option<OnRotate>,
    part: u32,
    seq: u32,
    bytes: u64,
    last_flush: Instant,
    /// This file's counts: written by topic, and the losses counter when it opened.
    file: FileCounts,
}

/// What one file holds and what was lost in its time, for its `recorder` metadata record.
#[derive(Default)]
struct FileCounts {
    written: [u64; TOPICS],
    lost_at_open: [u64; TOPICS],
}

impl FileCounts {
    fn starting(lost_now: [u64; TOPICS]) -> FileCounts {
        FileCounts { written: [0; TOPICS], lost_at_open: lost_now }
    }

    fn lost(&self, lost_now: &[u64; TOPICS]) -> [u64; TOPICS] {
        std::array::from_fn(|i| lost_now[i].saturating_sub(self.lost_at_open[i]))
    }

    /// The `recorder` metadata record: messages written and lost, in all and by topic.
    fn metadata(&self, lost_now: &[u64; TOPICS]) -> mcap::records::Metadata {
        let lost = self.lost(lost_now);
        let mut m = std::collections::BTreeMap::new();
        m.insert("messages".to_string(), self.written.iter().sum::<u64>().to_string());
        m.insert("lost_messages".to_string(), lost.iter().sum::<u64>().to_string());
        for t in Topic::ALL {
            m.insert(format!("messages.{}", t.kind()), self.written[t.index()].to_string());
            m.insert(format!("lost_messages.{}", t.kind()), lost[t.index()].to_string());
        }
        mcap::records::Metadata { name: "recorder".into(), metadata: m }
    }
}

fn create(
    path: &Path,
    schemas: &[(Topic, serde_json::Value)],
) -> mcap::McapResult<(FileWriter, HashMap<Topic, u16>)> {
    let file = File::create(path)?;
    let mut w = mcap::WriteOptions::new()
        .compression(Some(mcap::Compression::Zstd))
        .compression_threads(0)
        .profile("")
        .create(BufWriter::new(file))?;
    let mut channels = HashMap::new();
    for (topic, schema) in schemas {
        let data = serde_json::to_vec(schema).expect("schema JSON");
        let sid = w.add_schema(topic.schema_name(), "jsonschema", &data)?;
        let cid = w.add_channel(sid, topic.name(), "json", &Default::default())?;
        channels.insert(*topic, cid);
    }
    // Raw frames: the protocol's own encoding, no schema (WIRE.md describes it).
    let cid = w.add_channel(0, Topic::RawFrames.name(), "ipcr-tether", &Default::default())?;
    channels.insert(Topic::RawFrames, cid);
    // Close a first (empty) chunk at once, so the schemas are safe on disk even if the
    // process dies before the first flush.
    w.flush()?;
    Ok((w, channels))
}

/// Finish a file: its `recorder` metadata (what it holds, what was lost), summary and footer.
fn finish(o: &mut Open, lost_now: &[u64; TOPICS]) -> mcap::McapResult<()> {
    o.writer.write_metadata(&o.file.metadata(lost_now))?;
    o.writer.finish()?;
    Ok(())
}

fn part_path(base: &Path, part: u32) -> PathBuf {
    if part == 0 {
        base.to_path_buf()
    } else {
        let stem = base.file_stem().and_then(|s| s.to_str()).unwrap_or("run");
        base.with_file_name(format!("{stem}.{part}.mcap"))
    }
}

pub(super) fn writer_thread(
    rx: Receiver<Job>,
    error: Arc<Mutex<Option<String>>>,
    counters: Arc<Counters>,
    queued: Arc<AtomicUsize>,
    cfg: RecorderConfig,
) {
    let mut t = Thread { open: None, expecting: false, error, counters, cfg };
    loop {
        let job = match rx.recv_timeout(t.cfg.flush_every) {
            Ok(j) => {
                if matches!(j, Job::Message { .. } | Job::Telemetry { .. }) {
                    queued.fetch_sub(1, Ordering::Relaxed);
                }
                Some(j)
            }
            Err(std::sync::mpsc::RecvTimeoutError::Timeout) => None,
            Err(std::sync::mpsc::RecvTimeoutError::Disconnected) => break,
        };
        match job {
            Some(Job::Message { topic, log_time_ns, data }) => t.write(topic, log_time_ns, &data),
            Some(Job::Telemetry { log_time_ns, sample }) => {
                let data = serde_json::to_vec(&crate::views::TelemetryJson::from(&*sample)).expect("JSON");
                t.write(Topic::Telemetry, log_time_ns, &data);
            }
            Some(Job::Open { path, schemas, on_rotate }) => t.open_file(path, schemas, on_rotate),
            Some(Job::Close { done }) => t.close(done),
            None => {}
        }
        if let Some(o) = t.open.as_mut()
            && o.last_flush.elapsed() >= t.cfg.flush_every
        {
            o.last_flush = Instant::now();
            if let Err(e) = o.writer.flush() {
                t.fail(&chain(&e));
            }
        }
    }
    if let Some(mut o) = t.open.take() {
        let _ = finish(&mut o, &t.counters.lost_now());
    }
}

/// mcap's errors hide their cause (the OS's "No space left on device") in `source()`.
fn chain(e: &mcap::McapError) -> String {
    let mut text = e.to_string();
    let mut cause = std::error::Error::source(e);
    while let Some(c) = cause {
        text = format!("{text}: {c}");
        cause = c.source();
    }
    text
}

/// The writer thread's state.
struct Thread {
    open: Option<Open>,
    /// A recording was opened and not closed: a message with no file to go to is lost.
    expecting: bool,
    error: Arc<Mutex<Option<String>>>,
    counters: Arc<Counters>,
    cfg: RecorderConfig,
}

impl Thread {
    /// The first failure is latched (for the control loop's alarm) and logged once.
    fn fail(&self, e: &dyn std::fmt::Display) {
        let mut h = self.error.lock().expect("recorder error");
        if h.is_none() {
            tracing::error!("MCAP recording failed: {e}");
            *h = Some(e.to_string());
        }
    }

    fn open_file(
        &mut self,
        path: PathBuf,
        schemas: Vec<(Topic, serde_json::Value)>,
        on_rotate: Option<OnRotate>,
    ) {
        let lost_now = self.counters.lost_now();
        if let Some(mut o) = self.open.take() {
            let _ = finish(&mut o, &lost_now);
        }
        self.expecting = true;
        *self.error.lock().expect("recorder error") = None;
        match create(&path, &schemas) {
            Ok((writer, channels)) => {
                self.open = Some(Open {
                    writer,
                    channels,
                    schemas,
                    current: path.clone(),
                    path,
                    on_rotate,
                    part: 0,
                    seq: 0,
                    bytes: 0,
                    last_flush: Instant::now(),
                    file: FileCounts::starting(lost_now),
                })
            }
            Err(e) => self.fail(&chain(&e)),
        }
    }

    fn close(&mut self, done: Option<std::sync::mpsc::Sender<Result<Closed, String>>>) {
        self.expecting = false;
        let result = match self.open.take() {
            Some(mut o) => {
                let lost_now = self.counters.lost_now();
                let lost = o.file.lost(&lost_now).iter().sum();
                let messages = o.file.written.iter().sum();
                let r = finish(&mut o, &lost_now).map_err(|e| chain(&e));
                drop(o.writer);
                r.and_then(|()| std::fs::metadata(&o.current).map(|m| m.len()).map_err(|e| e.to_string()))
                    .map(|bytes| Closed { path: o.current.clone(), bytes, messages, lost_messages: lost })
            }
            None => Ok(Closed { path: PathBuf::new(), bytes: 0, messages: 0, lost_messages: 0 }),
        };
        if let Err(e) = &result {
            self.fail(e);
        }
        if let Some(d) = done {
            let _ = d.send(result);
        }
    }

    fn write(&mut self, topic: Topic, log_time_ns: u64, data: &[u8]) {
        let Some(o) = self.open.as_mut() else {
            // Between recordings (a frame tapped as the run closed): nobody's record. Else the
            // file could not be opened, or was lost at a rotation.
            if self.expecting {
                self.counters.lose(topic);
            }
            return;
        };
        let header = mcap::records::MessageHeader {
            channel_id: o.channels[&topic],
            sequence: o.seq,
            log_time: log_time_ns,
            publish_time: log_time_ns,
        };
        o.seq = o.seq.wrapping_add(1);
        o.bytes += data.len() as u64 + 32;
        let written = o.writer.write_to_known_channel(&header, data);
        let rotate = o.bytes > self.cfg.rotate_bytes;
        match written {
            Ok(()) => {
                o.file.written[topic.index()] += 1;
                self.counters.written[topic.index()].fetch_add(1, Ordering::Relaxed);
            }
            Err(e) => {
                self.counters.lose(topic);
                self.fail(&chain(&e));
            }
        }
        if rotate {
            self.rotate(log_time_ns);
        }
    }

    /// Finish this file, continue in the next part, and say so.
    fn rotate(&mut self, at_ns: u64) {
        let Some(o) = self.open.as_mut() else { return };
        let messages = o.file.written.iter().sum();
        let lost_now = self.counters.lost_now();
        let lost_messages = o.file.lost(&lost_now).iter().sum();
        let finished_ok = finish(o, &lost_now);
        o.part += 1;
        let next = part_path(&o.path, o.part);
        let created = create(&next, &o.schemas);
        let clean = match finished_ok {
            Ok(()) => true,
            Err(e) => {
                self.fail(&chain(&e));
                false
            }
        };
        let o = self.open.as_mut().expect("open");
        match created {
            Ok((w, c)) => {
                o.writer = w;
                o.channels = c;
                o.bytes = 0;
                o.file = FileCounts::starting(lost_now);
                let finished = std::mem::replace(&mut o.current, next.clone());
                if let Some(tell) = &o.on_rotate {
                    let bytes = std::fs::metadata(&finished).map_or(0, |m| m.len());
                    tell(Rotated { finished, bytes, clean, next, at_ns, messages, lost_messages });
                }
            }
            Err(e) => {
                self.fail(&chain(&e));
                self.open = None;
            }
        }
    }
}
