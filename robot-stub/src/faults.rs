//! Fault injection: what a 1600 m tether and a robot in a water main do to a station.
//!
//! Link faults act on the byte stream between the robot's codec and the transport, as the
//! tether would: [`impair`] puts two pumps (one per direction) between them that drop whole
//! frames, flip bits, delay, cut the line for a while and limit the byte rate. Plant faults
//! (a failed motor, a slippery section, a snagged tether, a leak) are applied to the plant
//! every tick. All of them live in one [`FaultHandle`], set from the command line at start
//! and changeable while running (`robot-stub` reads `fault …` lines on its standard input).

use crate::clock::Clock;
use crate::plant::PlantFaults;
use protocol::Micros;
use protocol::transport::BoxedStream;
use std::sync::{Arc, Mutex};
use std::time::Duration;
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::sync::mpsc;
use tokio_util::sync::CancellationToken;

/// Faults on the link.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct LinkFaults {
    /// Probability that a byte gets one bit flipped.
    pub corrupt_rate: f64,
    /// Probability that a whole frame is lost.
    pub drop_rate: f64,
    /// Added one-way delay (simulated time).
    pub latency: Duration,
    /// The line is cut from this simulated time (s) for this long (s).
    pub cut: Option<(f64, f64)>,
    /// Line rate limit, bit/s (8N1: 10 bits a byte).
    pub baud: Option<u32>,
    /// A flood of extra telemetry frames (a robot gone wrong, or a load test).
    pub flood: Option<Flood>,
}

/// Extra telemetry frames, each a copy of the current sample with its own sequence number,
/// sent in bursts: `burst` frames back to back whenever `frames_per_s` has earned them, until
/// `until_s` (simulated time). The robot prints `FLOODED <n>` when it ends.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Flood {
    /// Offered rate, frames/s.
    pub frames_per_s: f64,
    /// Frames per burst.
    pub burst: u32,
    /// Ends at this simulated time, s.
    pub until_s: f64,
}

/// Every injectable fault.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Faults {
    /// On the link.
    pub link: LinkFaults,
    /// In the plant.
    pub plant: PlantFaults,
}

/// Shared, settable faults.
#[derive(Debug, Clone, Default)]
pub struct FaultHandle(Arc<Mutex<Faults>>);

impl FaultHandle {
    /// A handle holding `f`.
    pub fn new(f: Faults) -> FaultHandle {
        FaultHandle(Arc::new(Mutex::new(f)))
    }
    /// A copy of the current faults.
    pub fn get(&self) -> Faults {
        self.0.lock().expect("faults").clone()
    }
    /// Change the faults.
    pub fn update(&self, f: impl FnOnce(&mut Faults)) {
        f(&mut self.0.lock().expect("faults"));
    }

    /// Apply one runtime command, e.g. `corrupt 0.01`, `drop 0.05`, `latency-ms 200`,
    /// `cut 3` (now, for 3 s), `baud 9600`, `baud off`, `flood 100000 2000 10` (frames/s,
    /// frames a burst, seconds), `flood off`, `motor 3` (wheel 3 fails),
    /// `motor-ok 3`, `slippery 100 200 0.2`, `snag 300 2500`, `leak on|off`, `clear`.
    /// `now_s` is simulated time. Returns what was set, or why the command is wrong.
    pub fn apply(&self, line: &str, now_s: f64) -> Result<String, String> {
        let words: Vec<&str> = line.split_whitespace().collect();
        let num = |i: usize, name: &str| -> Result<f64, String> {
            words
                .get(i)
                .ok_or_else(|| format!("{name} is missing"))?
                .parse::<f64>()
                .ok()
                .filter(|v| v.is_finite())
                .ok_or_else(|| format!("{name} must be a number, got {:?}", words[i]))
        };
        let prob = |i: usize, name: &str| -> Result<f64, String> {
            let v = num(i, name)?;
            if (0.0..=1.0).contains(&v) {
                Ok(v)
            } else {
                Err(format!("{name} must be within 0–1, got {v}"))
            }
        };
        let wheel = |i: usize| -> Result<usize, String> {
            let v = num(i, "wheel")?;
            if (1.0..=6.0).contains(&v) && v.fract() == 0.0 {
                Ok(v as usize - 1)
            } else {
                Err(format!("wheel must be 1–6, got {v}"))
            }
        };
        let mut f = self.get();
        match words.first().copied() {
            Some("corrupt") => f.link.corrupt_rate = prob(1, "corrupt rate")?,
            Some("drop") => f.link.drop_rate = prob(1, "drop rate")?,
            Some("latency-ms") => {
                f.link.latency = Duration::from_secs_f64(num(1, "latency")?.clamp(0.0, 60_000.0) / 1e3)
            }
            Some("cut") => f.link.cut = Some((now_s, num(1, "cut duration")?.max(0.0))),
            Some("baud") if words.get(1) == Some(&"off") => f.link.baud = None,
            Some("baud") => {
                let b = num(1, "baud")?;
                if !(300.0..=10_000_000.0).contains(&b) {
                    return Err(format!("baud must be within 300–10000000, got {b}"));
                }
                f.link.baud = Some(b as u32);
            }
            Some("flood") if words.get(1) == Some(&"off") => f.link.flood = None,
            Some("flood") => {
                let frames_per_s = num(1, "flood rate")?;
                let burst = num(2, "flood burst")?;
                let for_s = num(3, "flood duration")?;
                if !(1.0..=1_000_000.0).contains(&frames_per_s) {
                    return Err(format!("flood rate must be within 1–1000000 frames/s, got {frames_per_s}"));
                }
                if !(1.0..=100_000.0).contains(&burst) || burst.fract() != 0.0 {
                    return Err(format!("flood burst must be a whole 1–100000 frames, got {burst}"));
                }
                f.link.flood =
                    Some(Flood { frames_per_s, burst: burst as u32, until_s: now_s + for_s.max(0.0) });
            }
            Some("motor") => f.plant.failed_motors[wheel(1)?] = true,
            Some("motor-ok") => f.plant.failed_motors[wheel(1)?] = false,
            Some("slippery") => f.plant.slippery = Some((num(1, "from")?, num(2, "to")?, prob(3, "mu")?)),
            Some("slippery-off") => f.plant.slippery = None,
            Some("snag") => f.plant.snag = Some((num(1, "chainage")?, num(2, "load")?.max(0.0))),
            Some("snag-off") => f.plant.snag = None,
            Some("leak") => {
                f.plant.leak = match words.get(1).copied() {
                    Some("on") => true,
                    Some("off") => false,
                    other => return Err(format!("leak takes on or off, got {other:?}")),
                }
            }
            Some("clear") => f = Faults::default(),
            Some(other) => return Err(format!("unknown fault {other:?}")),
            None => return Err("empty fault command".into()),
        }
        let summary = format!("{f:?}");
        self.update(|x| *x = f);
        Ok(summary)
    }
}

/// Bytes buffered between the codec and the impairment pumps.
const PIPE: usize = 16 * 1024;

/// Put the link faults of `faults` between a codec and `line`. Returns the stream the codec
/// should use. The pumps stop when either side closes or `stop` is cancelled.
pub fn impair(line: BoxedStream, faults: FaultHandle, clock: Clock, stop: CancellationToken) -> BoxedStream {
    // On a paced clock (the station's `--sim`) the bytes in this pipe, and the frames queued
    // between the two halves of each direction, hold the clock until they are passed on.
    let (codec_side, inner) = clock::paced_pipe::pair(clock, PIPE);
    let (inner_r, inner_w) = tokio::io::split(inner);
    let (line_r, line_w) = tokio::io::split(line);
    let seed = 0x1234_5678;
    // Robot to station: telemetry is bulk, everything else an answer that goes first (WIRE.md
    // O1). Station to robot: one queue.
    tokio::spawn(direction(inner_r, line_w, faults.clone(), clock, stop.clone(), seed, true));
    tokio::spawn(direction(line_r, inner_w, faults, clock, stop, seed ^ 0xffff, false));
    Box::new(codec_side)
}

/// A robot's frame, decoded (a frame with its delimiter).
fn uplink(frame: &[u8]) -> Option<protocol::Envelope<protocol::Uplink>> {
    let mut copy = frame.to_vec();
    if copy.last() == Some(&0) {
        copy.pop();
    }
    protocol::decode_frame::<protocol::Uplink>(&mut copy).ok()
}

/// A robot's frame that is telemetry (a frame that does not decode is not).
fn is_telemetry(frame: &[u8]) -> bool {
    matches!(uplink(frame), Some(protocol::Envelope { msg: protocol::Uplink::Telemetry(_), .. }))
}

/// The robot's frame numbered `seq`: a firmware with two send queues numbers a frame when it
/// puts it on the line, so answers that overtake telemetry and telemetry dropped for want of
/// line leave no gap and no jump in the numbering (WIRE.md Q1).
fn renumbered(frame: Vec<u8>, seq: u32) -> Vec<u8> {
    let Some(mut env) = uplink(&frame) else { return frame };
    env.seq = protocol::Seq(seq);
    let mut buf = [0u8; protocol::MAX_FRAME_LEN];
    match protocol::encode_frame(&env, &mut buf) {
        Ok(n) => buf[..n].to_vec(),
        Err(_) => frame,
    }
}

/// What the tether does to a frame: lose it (`None`) or flip its bits.
fn tether(mut frame: Vec<u8>, f: &LinkFaults, rng: &mut fastrand::Rng) -> Option<Vec<u8>> {
    if rng.f64() < f.drop_rate {
        return None;
    }
    if f.corrupt_rate > 0.0 {
        for byte in frame.iter_mut() {
            if rng.f64() < f.corrupt_rate {
                *byte ^= 1 << rng.u8(0..8);
            }
        }
    }
    Some(frame)
}

/// Telemetry frames waiting for the line at most; older ones are dropped (a robot drops
/// telemetry it cannot send, never answers).
const BULK_QUEUE: usize = 4;

/// The line's send queues while a baud rate is set: answers before bulk, each in order.
#[derive(Default)]
struct LineQueue {
    /// Frames with the (simulated) time they were queued.
    answers: std::collections::VecDeque<(Vec<u8>, f64)>,
    bulk: std::collections::VecDeque<(Vec<u8>, f64)>,
    /// Bulk frames dropped for want of line.
    dropped: u64,
}

/// One direction: split into frames at 0x00, then drop, corrupt, delay and pace them.
async fn direction<R, W>(
    mut from: R,
    mut to: W,
    faults: FaultHandle,
    clock: Clock,
    stop: CancellationToken,
    seed: u64,
    robot_to_station: bool,
) where
    R: tokio::io::AsyncRead + Unpin + Send + 'static,
    W: tokio::io::AsyncWrite + Unpin + Send + 'static,
{
    let (tx, mut rx) = mpsc::channel::<(Vec<u8>, f64)>(1024);
    // The due times of the frames queued between the two halves, oldest first.
    let queued = Arc::new(Mutex::new((clock.keeper(), std::collections::VecDeque::new())));
    let reader_queued = queued.clone();
    let reader_stop = stop.clone();
    let reader_faults = faults.clone();
    // With a baud rate set, frames wait in two queues for the line: the scheduler puts one on
    // the line at a time, an answer before any bulk frame waiting (a frame already on the line
    // is finished first), and hands it on when its last bit is through.
    let line = Arc::new(Mutex::new(LineQueue::default()));
    let line_ready = Arc::new(tokio::sync::Notify::new());
    let scheduler = {
        let (line, line_ready, faults, stop, tx, queued) =
            (line.clone(), line_ready.clone(), faults.clone(), stop.clone(), tx.clone(), queued.clone());
        tokio::spawn(async move {
            let keeper = clock.keeper();
            let mut rng = fastrand::Rng::with_seed(seed ^ 0x5eed);
            // The robot's numbering as frames go on the line.
            let mut seq = 0u32;
            // When the line is next free (simulated s); latency shifts frames without limiting
            // throughput.
            let mut line_free = 0.0f64;
            loop {
                let next = {
                    let mut l = line.lock().unwrap_or_else(|e| e.into_inner());
                    l.answers.pop_front().or_else(|| l.bulk.pop_front())
                };
                let Some((bytes, queued_s)) = next else {
                    keeper.owe(None);
                    tokio::select! {
                        _ = stop.cancelled() => return,
                        _ = line_ready.notified() => continue,
                    }
                };
                let f = faults.get().link;
                let bytes = if robot_to_station {
                    seq = seq.wrapping_add(1);
                    renumbered(bytes, seq - 1)
                } else {
                    bytes
                };
                let now = clock.now().as_secs_f64();
                // A frame that waited starts the moment the one before it ends, as on a UART,
                // however late this task woke (timer resolution is not line time).
                let start = line_free.max(queued_s.min(now));
                line_free = start + f.baud.map_or(0.0, |b| bytes.len() as f64 * 10.0 / f64::from(b));
                keeper.owe(Some(Micros::from_secs_f64(line_free)));
                if line_free > now {
                    tokio::select! {
                        _ = stop.cancelled() => return,
                        _ = clock.sleep(Duration::from_secs_f64(line_free - now)) => {}
                    }
                }
                let send = line_free + f.latency.as_secs_f64();
                // The line's time is spent whether or not the tether delivers the frame.
                let Some(bytes) = tether(bytes, &f, &mut rng) else { continue };
                {
                    let mut q = queued.lock().unwrap_or_else(|e| e.into_inner());
                    let due = Micros::from_secs_f64(send);
                    if q.1.is_empty() {
                        q.0.owe(Some(due));
                    }
                    q.1.push_back(due);
                }
                if tx.send((bytes, send)).await.is_err() {
                    return;
                }
            }
        })
    };
    let reader = tokio::spawn(async move {
        let mut rng = fastrand::Rng::with_seed(seed);
        let mut buf = vec![0u8; 4096];
        let mut frame = Vec::with_capacity(512);
        loop {
            let n = tokio::select! {
                _ = reader_stop.cancelled() => return,
                r = from.read(&mut buf) => match r { Ok(0) | Err(_) => return, Ok(n) => n },
            };
            let f = reader_faults.get().link;
            let now = clock.now().as_secs_f64();
            if f.cut.is_some_and(|(at, dur)| now >= at && now < at + dur) {
                frame.clear();
                continue; // the tether is severed: the bytes go nowhere
            }
            for &b in &buf[..n] {
                frame.push(b);
                if b != 0 {
                    continue;
                }
                let out = std::mem::take(&mut frame);
                if f.baud.is_some() {
                    {
                        let mut l = line.lock().unwrap_or_else(|e| e.into_inner());
                        let at = now;
                        if robot_to_station && is_telemetry(&out) {
                            l.bulk.push_back((out, at));
                            if l.bulk.len() > BULK_QUEUE {
                                l.bulk.pop_front();
                                l.dropped += 1;
                            }
                        } else {
                            l.answers.push_back((out, at));
                        }
                    }
                    line_ready.notify_one();
                    continue;
                }
                let Some(out) = tether(out, &f, &mut rng) else { continue };
                let send = now + f.latency.as_secs_f64();
                {
                    let mut q = reader_queued.lock().unwrap_or_else(|e| e.into_inner());
                    let due = Micros::from_secs_f64(send);
                    if q.1.is_empty() {
                        q.0.owe(Some(due));
                    }
                    q.1.push_back(due);
                }
                if tx.send((out, send)).await.is_err() {
                    return;
                }
            }
        }
    });
    while let Some((bytes, due)) = rx.recv().await {
        let wait = due - clock.now().as_secs_f64();
        if wait > 0.0 {
            tokio::select! {
                _ = stop.cancelled() => break,
                _ = clock.sleep(Duration::from_secs_f64(wait)) => {}
            }
        }
        if to.write_all(&bytes).await.is_err() || to.flush().await.is_err() {
            break;
        }
        let mut q = queued.lock().unwrap_or_else(|e| e.into_inner());
        q.1.pop_front();
        let next = q.1.front().copied();
        q.0.owe(next);
    }
    reader.abort();
    scheduler.abort();
    queued.lock().unwrap_or_else(|e| e.into_inner()).0.owe(None);
}
