//! The MCAP recorder: one file per run (rotated by size), JSON messages with JSON Schemas
//! generated from the types (schemars, subschemas inlined) so Foxglove plots every numeric
//! field without plugins, and the raw link frames in the protocol's own encoding.
//!
//! The writer is synchronous, so it runs on its own thread fed by a bounded channel: the
//! control loop only ever `try_send`s. Chunks are flushed about once a wall-clock second, so a
//! killed station loses at most that; a file left unfinished is repaired at the next start
//! ([`repair`]). A write error (a full disk) is latched in [`RecorderHealth`] for the control
//! loop to raise as an alarm; control goes on.

mod repair;
mod schemas;
mod thread;

pub use repair::repair;
pub use schemas::*;
use thread::writer_thread;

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
    /// An operator's observations by chainage.
    Observation,
    /// The run's cleaning coverage as it changes, once a second.
    Coverage,
}

/// How many topics there are (the length of the counters).
const TOPICS: usize = Topic::ALL.len();

impl Topic {
    /// Every topic, in the order of their counters.
    pub const ALL: [Topic; 10] = [
        Topic::Telemetry,
        Topic::Winch,
        Topic::Control,
        Topic::Alarm,
        Topic::Command,
        Topic::RobotEvent,
        Topic::RawFrames,
        Topic::Log,
        Topic::Observation,
        Topic::Coverage,
    ];

    pub(crate) fn index(self) -> usize {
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
            Topic::Observation => "observation",
            Topic::Coverage => "coverage",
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
            Topic::Observation => "/observations",
            Topic::Coverage => "/coverage",
        }
    }

    /// The name of its schema: Foxglove's own for the log (its Log panel finds the channel
    /// by it), the topic for the others.
    pub(crate) fn schema_name(self) -> &'static str {
        match self {
            Topic::Log => "foxglove.Log",
            other => other.name(),
        }
    }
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

    /// Queue one message, encoded (JSON for every topic but raw frames; the control task's
    /// `Books::publish` encodes it once for the recording and the live server). Never blocks.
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
