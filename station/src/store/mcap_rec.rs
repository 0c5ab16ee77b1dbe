//! The MCAP recorder: one file per run (rotated by size), JSON messages with JSON Schemas
//! generated from the types (schemars, subschemas inlined) so Foxglove plots every numeric
//! field without plugins, and the raw link frames in the protocol's own encoding.
//!
//! The writer is synchronous, so it runs on its own thread fed by a bounded channel: the
//! control loop only ever `try_send`s. Chunks are flushed about once a wall-clock second, so a
//! killed station loses at most that; a file left unfinished is repaired at the next start
//! ([`repair`]). A write error (a full disk) is latched in [`RecorderHealth`] for the control
//! loop to raise as an alarm; control goes on.

use schemars::JsonSchema;
use serde::Serialize;
use std::collections::HashMap;
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, AtomicUsize, Ordering};
use std::sync::mpsc::{Receiver, Sender, channel};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

/// The channels of a recording.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Topic {
    /// Every telemetry sample.
    Telemetry,
    /// Winch readings.
    Winch,
    /// The control core's snapshot.
    Control,
    /// Alarms.
    Alarm,
    /// Commands and their results.
    Command,
    /// Robot events.
    RobotEvent,
    /// Raw link frames, as on the wire.
    RawFrames,
    /// Every event of the event log (robot events, alarms, what the core did on its own), as
    /// `foxglove.Log` lines: Foxglove's Log panel shows them without plugins.
    Log,
}

/// How many topics there are (the length of the counters).
const TOPICS: usize = Topic::ALL.len();

impl Topic {
    /// Every topic, in the order of their counters.
    pub const ALL: [Topic; 8] = [
        Topic::Telemetry,
        Topic::Winch,
        Topic::Control,
        Topic::Alarm,
        Topic::Command,
        Topic::RobotEvent,
        Topic::RawFrames,
        Topic::Log,
    ];

    fn index(self) -> usize {
        self as usize
    }

    /// The topic's snake_case kind (the `topic` label in `/metrics`, the keys of the counts in
    /// an MCAP's `recorder` metadata and in the loss alarm).
    pub fn kind(self) -> &'static str {
        match self {
            Topic::Telemetry => "telemetry",
            Topic::Winch => "winch",
            Topic::Control => "control",
            Topic::Alarm => "alarm",
            Topic::Command => "command",
            Topic::RobotEvent => "robot_event",
            Topic::RawFrames => "raw_frames",
            Topic::Log => "log",
        }
    }

    /// The MCAP topic.
    pub fn name(self) -> &'static str {
        match self {
            Topic::Telemetry => "/robot/telemetry",
            Topic::Winch => "/winch",
            Topic::Control => "/station/control",
            Topic::Alarm => "/station/alarm",
            Topic::Command => "/station/command",
            Topic::RobotEvent => "/robot/event",
            Topic::RawFrames => "/link/frames",
            Topic::Log => "/log",
        }
    }

    /// The name of its schema: Foxglove's own for the log (its Log panel finds the channel
    /// by it), the topic for the others.
    fn schema_name(self) -> &'static str {
        match self {
            Topic::Log => "foxglove.Log",
            other => other.name(),
        }
    }
}

/// One line of the `/log` channel: Foxglove's `foxglove.Log` message, in JSON.
#[derive(Debug, Clone, Serialize)]
pub struct FoxgloveLog {
    /// When, as Foxglove's time: seconds and nanoseconds of the UNIX epoch.
    pub timestamp: FoxgloveTime,
    /// Foxglove's log level: 2 info, 3 warning, 4 error, 5 fatal (a critical event: the
    /// robot stopped until an operator clears it).
    pub level: u8,
    /// `kind phase: reason`, in the event log's words.
    pub message: String,
    /// Who told it: `robot`, `station` or `winch`.
    pub name: String,
    /// Foxglove's source file and line: none here.
    pub file: String,
    /// (See `file`.)
    pub line: u32,
}

/// Foxglove's time: seconds and nanoseconds.
#[derive(Debug, Clone, Copy, Serialize)]
pub struct FoxgloveTime {
    /// Seconds.
    pub sec: u64,
    /// Nanoseconds, 0–999 999 999.
    pub nsec: u32,
}

impl FoxgloveLog {
    /// An event log row as a log line at `log_time_ns` (UNIX ns). A cleared alarm is news,
    /// not trouble: info.
    pub fn event(
        log_time_ns: u64,
        source: &str,
        kind: &str,
        phase: &str,
        severity: &str,
        reason: &str,
    ) -> Self {
        let level = match (phase, severity) {
            ("cleared", _) | (_, "info") => 2,
            (_, "warning") => 3,
            (_, "error") => 4,
            (_, "critical") => 5,
            _ => 0,
        };
        let message =
            if phase == "info" { format!("{kind}: {reason}") } else { format!("{kind} {phase}: {reason}") };
        FoxgloveLog {
            timestamp: FoxgloveTime {
                sec: log_time_ns / 1_000_000_000,
                nsec: (log_time_ns % 1_000_000_000) as u32,
            },
            level,
            message,
            name: source.to_owned(),
            file: String::new(),
            line: 0,
        }
    }
}

/// The JSON Schema Foxglove publishes for `foxglove.Log` (its schemas repository), as Foxglove
/// reads it natively.
pub fn foxglove_log_schema() -> serde_json::Value {
    serde_json::json!({
        "title": "foxglove.Log",
        "description": "A log message",
        "type": "object",
        "properties": {
            "timestamp": {
                "type": "object",
                "title": "time",
                "properties": {
                    "sec": { "type": "integer", "minimum": 0 },
                    "nsec": { "type": "integer", "minimum": 0, "maximum": 999_999_999 }
                },
                "description": "Timestamp of log message"
            },
            "level": {
                "title": "foxglove.LogLevel",
                "description": "Log level",
                "oneOf": [
                    { "title": "UNKNOWN", "const": 0 },
                    { "title": "DEBUG", "const": 1 },
                    { "title": "INFO", "const": 2 },
                    { "title": "WARNING", "const": 3 },
                    { "title": "ERROR", "const": 4 },
                    { "title": "FATAL", "const": 5 }
                ]
            },
            "message": { "type": "string", "description": "Log message" },
            "name": { "type": "string", "description": "Process or node name" },
            "file": { "type": "string", "description": "Filename" },
            "line": { "type": "integer", "minimum": 0, "description": "Line number in the file" }
        },
        "required": ["timestamp", "level", "message", "name", "file", "line"]
    })
}

/// A JSON Schema for `T` with every subschema inlined (Foxglove needs no `$ref`s).
pub fn json_schema<T: JsonSchema>() -> serde_json::Value {
    let settings = schemars::generate::SchemaSettings::draft07().with(|s| s.inline_subschemas = true);
    serde_json::to_value(settings.into_generator().into_root_schema_for::<T>()).expect("schema serialises")
}

/// A file of a recording finished because it reached the rotation size, and the next one
/// opened in its place: the caller registers both (every part is listed, downloadable and
/// repaired like the first).
#[derive(Debug, Clone)]
pub struct Rotated {
    /// The finished file.
    pub finished: PathBuf,
    /// Its size, bytes.
    pub bytes: u64,
    /// Whether it was finished cleanly (summary and footer written).
    pub clean: bool,
    /// The file the recording goes on in.
    pub next: PathBuf,
    /// The log time of the message that filled it (UNIX ns).
    pub at_ns: u64,
    /// Messages written to it.
    pub messages: u64,
    /// Messages of its time that were lost.
    pub lost_messages: u64,
}

/// Told of every rotation, on the writer thread (must not block).
pub type OnRotate = Box<dyn Fn(Rotated) + Send>;

enum Job {
    Open {
        path: PathBuf,
        schemas: Vec<(Topic, serde_json::Value)>,
        on_rotate: Option<OnRotate>,
    },
    Message {
        topic: Topic,
        log_time_ns: u64,
        data: Vec<u8>,
    },
    /// A telemetry sample, turned into JSON on the writer's thread (not on the link's).
    Telemetry {
        log_time_ns: u64,
        sample: Box<protocol::Telemetry>,
    },
    Close {
        done: Option<std::sync::mpsc::Sender<Result<Closed, String>>>,
    },
}

/// The last file of a recording, finished.
#[derive(Debug, Clone)]
pub struct Closed {
    /// Its path (the first file's, or the last part's after rotations).
    pub path: PathBuf,
    /// Its size, bytes.
    pub bytes: u64,
    /// Messages written to it.
    pub messages: u64,
    /// Messages of its time that were lost (the writer behind, a write that failed).
    pub lost_messages: u64,
}

/// Health of the recorder, read by the control loop and `/metrics`.
#[derive(Debug, Clone, Default)]
pub struct RecorderHealth {
    /// The first write error since the last open, if any.
    pub error: Option<String>,
    /// Messages lost since the station started: queued beyond the bound (the writer behind),
    /// or not written (a write that failed, a file that could not be opened).
    pub lost: u64,
    /// Messages written since the station started.
    pub written: u64,
    /// Losses by topic ([`Topic::kind`]), every topic listed.
    pub lost_by_topic: Vec<(&'static str, u64)>,
}

impl RecorderHealth {
    /// The losses in words, by topic (those with none left out): `telemetry 12, raw_frames 40`.
    pub fn describe_lost(&self) -> String {
        let parts: Vec<String> =
            self.lost_by_topic.iter().filter(|(_, n)| *n > 0).map(|(t, n)| format!("{t} {n}")).collect();
        if parts.is_empty() { "none".into() } else { parts.join(", ") }
    }
}

/// Settings.
#[derive(Debug, Clone)]
pub struct RecorderConfig {
    /// Start a new file beyond this size, bytes.
    pub rotate_bytes: u64,
    /// Flush (end the open chunk) this often.
    pub flush_every: Duration,
    /// Messages queued at most.
    pub queue: usize,
}

/// Messages queued at most by default: about 20 s of a 100 000 frames/s flood's bursts, some
/// 60 MB at the most (a queued message holds its frame or sample, not its JSON).
pub const QUEUE_DEFAULT: usize = 262_144;

impl Default for RecorderConfig {
    fn default() -> Self {
        RecorderConfig {
            rotate_bytes: 256 * 1024 * 1024,
            flush_every: Duration::from_secs(1),
            queue: QUEUE_DEFAULT,
        }
    }
}

/// The recorder's counters, by topic: shared by the senders (losses at the queue) and the
/// writer (messages written, and lost to write errors).
#[derive(Default)]
struct Counters {
    written: [AtomicU64; TOPICS],
    lost: [AtomicU64; TOPICS],
}

impl Counters {
    fn lose(&self, topic: Topic) {
        self.lost[topic.index()].fetch_add(1, Ordering::Relaxed);
    }

    fn lost_total(&self) -> u64 {
        self.lost.iter().map(|c| c.load(Ordering::Relaxed)).sum()
    }

    /// The losses by topic now: read once where one file ends and the next begins, so that
    /// every loss is charged to exactly one file.
    fn lost_now(&self) -> [u64; TOPICS] {
        std::array::from_fn(|i| self.lost[i].load(Ordering::Relaxed))
    }

    fn written_total(&self) -> u64 {
        self.written.iter().map(|c| c.load(Ordering::Relaxed)).sum()
    }
}

/// A handle to the recorder thread.
#[derive(Clone)]
pub struct Recorder {
    /// One queue for everything, so an open or a close is never stuck behind a full queue
    /// and nothing the control loop sends can block it.
    tx: Sender<Job>,
    /// Messages queued and not yet taken by the writer: beyond the configured bound a message
    /// is dropped and counted instead of queued.
    queued: Arc<AtomicUsize>,
    /// The bound.
    queue: usize,
    counters: Arc<Counters>,
    error: Arc<Mutex<Option<String>>>,
}

impl Recorder {
    /// Start the writer thread.
    pub fn start(cfg: RecorderConfig) -> Recorder {
        let (tx, rx) = channel();
        let error = Arc::new(Mutex::new(None));
        let counters = Arc::new(Counters::default());
        let queued = Arc::new(AtomicUsize::new(0));
        let (e, c, q, queue) = (error.clone(), counters.clone(), queued.clone(), cfg.queue);
        std::thread::Builder::new()
            .name("mcap-writer".into())
            .spawn(move || writer_thread(rx, e, c, q, cfg))
            .expect("spawn the MCAP writer");
        Recorder { tx, queued, queue, counters, error }
    }

    /// Current health.
    pub fn health(&self) -> RecorderHealth {
        RecorderHealth {
            error: self.error.lock().expect("recorder error").clone(),
            lost: self.counters.lost_total(),
            written: self.counters.written_total(),
            lost_by_topic: Topic::ALL
                .iter()
                .map(|t| (t.kind(), self.counters.lost[t.index()].load(Ordering::Relaxed)))
                .collect(),
        }
    }

    /// The first write error since the last open (cheap: for a check every control period).
    pub fn error(&self) -> Option<String> {
        self.error.lock().expect("recorder error").clone()
    }

    /// Messages lost since the station started (cheap: for a check every control period).
    pub fn lost_total(&self) -> u64 {
        self.counters.lost_total()
    }

    /// Open a recording at `path` with the standard channels. Never blocks.
    pub fn open(&self, path: PathBuf) {
        let schemas = standard_schemas();
        let _ = self.tx.send(Job::Open { path, schemas, on_rotate: None });
    }

    /// [`Recorder::open`], telling `on_rotate` of every file finished by rotation.
    pub fn open_notifying(&self, path: PathBuf, on_rotate: OnRotate) {
        let schemas = standard_schemas();
        let _ = self.tx.send(Job::Open { path, schemas, on_rotate: Some(on_rotate) });
    }

    /// Queue one message (JSON for every topic but raw frames). Never blocks.
    pub fn message<T: Serialize>(&self, topic: Topic, log_time_ns: u64, value: &T) {
        let data = serde_json::to_vec(value).expect("JSON");
        self.raw(topic, log_time_ns, data);
    }

    /// Queue pre-encoded bytes. Never blocks.
    pub fn raw(&self, topic: Topic, log_time_ns: u64, data: Vec<u8>) {
        self.queue_job(topic, Job::Message { topic, log_time_ns, data });
    }

    /// Queue a telemetry sample (`/robot/telemetry`, as [`crate::views::TelemetryJson`]); the
    /// JSON is made on the writer's thread. Never blocks.
    pub fn telemetry(&self, log_time_ns: u64, sample: &protocol::Telemetry) {
        self.queue_job(Topic::Telemetry, Job::Telemetry { log_time_ns, sample: Box::new(*sample) });
    }

    fn queue_job(&self, topic: Topic, job: Job) {
        if self.queued.fetch_add(1, Ordering::Relaxed) >= self.queue || self.tx.send(job).is_err() {
            self.queued.fetch_sub(1, Ordering::Relaxed);
            self.counters.lose(topic);
        }
    }

    /// Queue the open file's finish now (in order with every open and message queued before
    /// and after it); the answer comes on the returned channel. Never blocks.
    pub fn close(&self) -> std::sync::mpsc::Receiver<Result<Closed, String>> {
        let (done, rx) = std::sync::mpsc::channel();
        // (A stopped writer drops `done`: the receiver then reads an error.)
        let _ = self.tx.send(Job::Close { done: Some(done) });
        rx
    }

    /// Finish the open file; waits for the writer and returns the file's size.
    pub fn close_and_wait(&self) -> Result<Closed, String> {
        self.close().recv().map_err(|_| "recorder stopped".to_string())?
    }
}

/// The schemas of the standard channels.
pub fn standard_schemas() -> Vec<(Topic, serde_json::Value)> {
    vec![
        (Topic::Telemetry, json_schema::<crate::views::TelemetryJson>()),
        (Topic::Winch, json_schema::<crate::control::WinchReading>()),
        (Topic::Control, json_schema::<crate::views::ControlJson>()),
        (Topic::Alarm, json_schema::<crate::views::AlarmJson>()),
        (Topic::Command, json_schema::<CommandRecord>()),
        (Topic::RobotEvent, json_schema::<RobotEventRecord>()),
        (Topic::Log, foxglove_log_schema()),
    ]
}

/// A command as recorded.
#[derive(Debug, Clone, Serialize, JsonSchema)]
pub struct CommandRecord {
    /// The command, as the protocol names it (snake_case: `drive`, `set_preload`, …).
    pub command: String,
    /// Its fields, in SI units as sent.
    pub args: serde_json::Value,
    /// How it ended: `done`, `rejected`, `no_answer`, `unfinished`, `link_lost`.
    pub result: String,
    /// The result in plain words (the robot's reason for a refusal).
    pub reason: String,
    /// Station clock when it ended, s.
    pub at_s: f64,
}

/// A robot event as recorded.
#[derive(Debug, Clone, Serialize, JsonSchema)]
pub struct RobotEventRecord {
    /// Robot clock, s.
    pub robot_time_s: f64,
    /// Severity.
    pub severity: String,
    /// What happened (snake_case kind).
    pub kind: String,
    /// What happened, in plain words.
    pub text: String,
}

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

fn writer_thread(
    rx: Receiver<Job>,
    error: Arc<Mutex<Option<String>>>,
    counters: Arc<Counters>,
    queued: Arc<AtomicUsize>,
    cfg: RecorderConfig,
) {
    let mut open: Option<Open> = None;
    // A recording was opened and not closed: a message with no file to go to is lost.
    let mut expecting = false;
    let fail = |e: &dyn std::fmt::Display| {
        let mut h = error.lock().expect("recorder error");
        if h.is_none() {
            tracing::error!("MCAP recording failed: {e}");
            *h = Some(e.to_string());
        }
    };
    // mcap's errors hide their cause (the OS's "No space left on device") in `source()`.
    let chain = |e: &mcap::McapError| {
        let mut text = e.to_string();
        let mut cause = std::error::Error::source(e);
        while let Some(c) = cause {
            text = format!("{text}: {c}");
            cause = c.source();
        }
        text
    };
    loop {
        let job = match rx.recv_timeout(cfg.flush_every) {
            Ok(j) => {
                if matches!(j, Job::Message { .. } | Job::Telemetry { .. }) {
                    queued.fetch_sub(1, Ordering::Relaxed);
                }
                Some(j)
            }
            Err(std::sync::mpsc::RecvTimeoutError::Timeout) => None,
            Err(std::sync::mpsc::RecvTimeoutError::Disconnected) => break,
        };
        let message = match job {
            Some(Job::Message { topic, log_time_ns, data }) => Some((topic, log_time_ns, data)),
            Some(Job::Telemetry { log_time_ns, sample }) => Some((
                Topic::Telemetry,
                log_time_ns,
                serde_json::to_vec(&crate::views::TelemetryJson::from(&*sample)).expect("JSON"),
            )),
            Some(Job::Open { path, schemas, on_rotate }) => {
                let lost_now = counters.lost_now();
                if let Some(mut o) = open.take() {
                    let _ = finish(&mut o, &lost_now);
                }
                expecting = true;
                *error.lock().expect("recorder error") = None;
                match create(&path, &schemas) {
                    Ok((writer, channels)) => {
                        open = Some(Open {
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
                    Err(e) => fail(&chain(&e)),
                }
                None
            }
            Some(Job::Close { done }) => {
                expecting = false;
                let result = match open.take() {
                    Some(mut o) => {
                        let lost_now = counters.lost_now();
                        let lost = o.file.lost(&lost_now).iter().sum();
                        let messages = o.file.written.iter().sum();
                        let r = finish(&mut o, &lost_now).map_err(|e| chain(&e));
                        drop(o.writer);
                        r.and_then(|()| {
                            std::fs::metadata(&o.current).map(|m| m.len()).map_err(|e| e.to_string())
                        })
                        .map(|bytes| Closed {
                            path: o.current.clone(),
                            bytes,
                            messages,
                            lost_messages: lost,
                        })
                    }
                    None => Ok(Closed { path: PathBuf::new(), bytes: 0, messages: 0, lost_messages: 0 }),
                };
                if let Err(e) = &result {
                    fail(e);
                }
                if let Some(d) = done {
                    let _ = d.send(result);
                }
                None
            }
            None => None,
        };
        if let Some((topic, log_time_ns, data)) = message {
            match open.as_mut() {
                // Between recordings (a frame tapped as the run closed): nobody's record.
                None if !expecting => {}
                // The file could not be opened, or was lost at a rotation.
                None => counters.lose(topic),
                Some(o) => {
                    let header = mcap::records::MessageHeader {
                        channel_id: o.channels[&topic],
                        sequence: o.seq,
                        log_time: log_time_ns,
                        publish_time: log_time_ns,
                    };
                    o.seq = o.seq.wrapping_add(1);
                    o.bytes += data.len() as u64 + 32;
                    match o.writer.write_to_known_channel(&header, &data) {
                        Ok(()) => {
                            o.file.written[topic.index()] += 1;
                            counters.written[topic.index()].fetch_add(1, Ordering::Relaxed);
                        }
                        Err(e) => {
                            counters.lose(topic);
                            fail(&chain(&e));
                        }
                    }
                    if o.bytes > cfg.rotate_bytes {
                        // Rotate: finish this file, continue in the next part, and say so.
                        let messages = o.file.written.iter().sum();
                        let lost_now = counters.lost_now();
                        let lost_messages = o.file.lost(&lost_now).iter().sum();
                        let clean = match finish(o, &lost_now) {
                            Ok(()) => true,
                            Err(e) => {
                                fail(&chain(&e));
                                false
                            }
                        };
                        o.part += 1;
                        let next = part_path(&o.path, o.part);
                        match create(&next, &o.schemas) {
                            Ok((w, c)) => {
                                o.writer = w;
                                o.channels = c;
                                o.bytes = 0;
                                o.file = FileCounts::starting(lost_now);
                                let finished = std::mem::replace(&mut o.current, next.clone());
                                if let Some(tell) = &o.on_rotate {
                                    let bytes = std::fs::metadata(&finished).map_or(0, |m| m.len());
                                    tell(Rotated {
                                        finished,
                                        bytes,
                                        clean,
                                        next,
                                        at_ns: log_time_ns,
                                        messages,
                                        lost_messages,
                                    });
                                }
                            }
                            Err(e) => {
                                fail(&chain(&e));
                                open = None;
                            }
                        }
                    }
                }
            }
        }
        if let Some(o) = open.as_mut()
            && o.last_flush.elapsed() >= cfg.flush_every
        {
            o.last_flush = Instant::now();
            if let Err(e) = o.writer.flush() {
                fail(&chain(&e));
            }
        }
    }
    if let Some(mut o) = open.take() {
        let _ = finish(&mut o, &counters.lost_now());
    }
}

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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_event_log_row_is_a_foxglove_log_line_at_its_level() {
        let t = 1_797_000_000_123_456_789;
        let raised = FoxgloveLog::event(t, "station", "over_tension", "raised", "critical", "tension 9100 N");
        assert_eq!((raised.timestamp.sec, raised.timestamp.nsec), (1_797_000_000, 123_456_789));
        assert_eq!(raised.level, 5);
        assert_eq!(raised.message, "over_tension raised: tension 9100 N");
        assert_eq!(raised.name, "station");
        // A cleared alarm is news, not trouble; an info row has no phase in its line.
        assert_eq!(FoxgloveLog::event(t, "station", "over_tension", "cleared", "critical", "ok").level, 2);
        let info = FoxgloveLog::event(t, "robot", "firmware_started", "info", "info", "started");
        assert_eq!((info.level, info.message.as_str()), (2, "firmware_started: started"));
        assert_eq!(FoxgloveLog::event(t, "winch", "winch_fault", "raised", "warning", "x").level, 3);
        assert_eq!(FoxgloveLog::event(t, "robot", "motor_fault", "info", "error", "x").level, 4);
        // (Every line is validated against the schema in `tests/it/recording.rs`.)
    }
}
