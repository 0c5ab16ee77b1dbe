//! The control task: owns the sans-IO [`Core`] and does its I/O. Every 100 ms of the
//! station's clock it asks the link for a heartbeat (so a stalled controller looks like a lost
//! link to the robot), polls the winch driver and ticks the core; telemetry, link changes and
//! operator commands are fed as they come. Outputs go to the link's command table, the winch
//! driver, the log and the checkpoint store.

use crate::commands::CommandResult;
use crate::control::mission::Checkpoint;
use crate::control::{Alarm, Core, Input, Operator, Output, Snapshot};
use crate::link::{LinkHandle, LinkState};
use crate::winch::WinchDriver;
use robot_stub::clock::Clock;
use std::path::PathBuf;
use std::time::Duration;
use tokio::sync::{mpsc, watch};
use tokio_util::sync::CancellationToken;

/// The control period.
pub const PERIOD: Duration = Duration::from_millis(100);

/// Where mission checkpoints go. The SQLite store (store issue) implements it too.
pub trait CheckpointStore: Send {
    /// Persist the latest checkpoint.
    fn save(&mut self, cp: &Checkpoint) -> std::io::Result<()>;
    /// The checkpoint saved last, if any.
    fn load(&self) -> std::io::Result<Option<Checkpoint>>;
}

/// Checkpoints as one JSON file, replaced atomically (write, fsync, rename).
pub struct FileCheckpoints {
    /// The file.
    pub path: PathBuf,
}

impl CheckpointStore for FileCheckpoints {
    fn save(&mut self, cp: &Checkpoint) -> std::io::Result<()> {
        use std::io::Write;
        let tmp = self.path.with_extension("json.tmp");
        let mut f = std::fs::File::create(&tmp)?;
        f.write_all(&serde_json::to_vec_pretty(cp)?)?;
        f.sync_all()?;
        std::fs::rename(&tmp, &self.path)
    }
    fn load(&self) -> std::io::Result<Option<Checkpoint>> {
        match std::fs::read(&self.path) {
            Ok(b) => Ok(Some(serde_json::from_slice(&b)?)),
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(None),
            Err(e) => Err(e),
        }
    }
}

/// The control task as the rest of the station sees it.
#[derive(Clone)]
pub struct ControlHandle {
    /// The core's latest snapshot.
    pub snapshot: watch::Receiver<Snapshot>,
    /// Operator commands.
    ops: mpsc::Sender<Operator>,
    /// Recent alarm events (newest last, bounded).
    pub alarms: watch::Receiver<Vec<Alarm>>,
}

impl ControlHandle {
    /// Send an operator command.
    pub async fn operator(&self, op: Operator) {
        let _ = self.ops.send(op).await;
    }
}

/// Alarm events kept for the status document.
const RECENT_ALARMS: usize = 50;

/// Start the control task; returns its handle and its future (spawn it).
pub fn start(
    mut core: Core,
    link: LinkHandle,
    mut winch: Option<Box<dyn WinchDriver>>,
    mut store: Box<dyn CheckpointStore>,
    clock: Clock,
    shutdown: CancellationToken,
) -> (ControlHandle, impl std::future::Future<Output = ()> + Send) {
    match store.load() {
        Ok(Some(cp)) => {
            tracing::info!("resuming mission from its checkpoint (step {}, {:?})", cp.step, cp.state);
            core.restore(cp);
        }
        Ok(None) => {}
        Err(e) => tracing::error!("cannot read the mission checkpoint: {e}"),
    }
    let (snap_tx, snapshot) = watch::channel(core.snapshot());
    let (alarms_tx, alarms) = watch::channel(Vec::new());
    let (ops, mut ops_rx) = mpsc::channel(32);
    let task = async move {
        let mut telemetry = link.telemetry.clone();
        let mut status = link.status.clone();
        let mut was_up = false;
        let mut tick = clock.interval(PERIOD);
        loop {
            let input = tokio::select! {
                _ = shutdown.cancelled() => return,
                _ = tick.tick() => {
                    link.heartbeat();
                    if let Some(w) = winch.as_mut() {
                        match tokio::time::timeout(clock.wall_duration(PERIOD * 5), w.read()).await {
                            Ok(Ok(r)) => {
                                let outs = core.step(clock.now().as_secs_f64(), Input::Winch(r));
                                carry_out(outs, &link, &mut winch, &mut store, &alarms_tx, clock).await;
                            }
                            Ok(Err(e)) => tracing::warn!("winch read failed: {e}"),
                            Err(_) => tracing::warn!("winch read timed out"),
                        }
                    }
                    Input::Tick
                }
                Ok(()) = telemetry.changed() => match *telemetry.borrow_and_update() {
                    Some(s) => Input::Telemetry(s.telemetry),
                    None => continue,
                },
                Ok(()) = status.changed() => {
                    let up = status.borrow_and_update().state == LinkState::Up;
                    if up == was_up {
                        continue;
                    }
                    was_up = up;
                    if up { Input::LinkUp } else { Input::LinkDown }
                }
                Some(op) = ops_rx.recv() => Input::Operator(op),
            };
            let outs = core.step(clock.now().as_secs_f64(), input);
            carry_out(outs, &link, &mut winch, &mut store, &alarms_tx, clock).await;
            snap_tx.send_replace(core.snapshot());
        }
    };
    (ControlHandle { snapshot, ops, alarms }, task)
}

async fn carry_out(
    outs: Vec<Output>,
    link: &LinkHandle,
    winch: &mut Option<Box<dyn WinchDriver>>,
    store: &mut Box<dyn CheckpointStore>,
    alarms: &watch::Sender<Vec<Alarm>>,
    clock: Clock,
) {
    for o in outs {
        match o {
            Output::Robot(cmd) => {
                // Results come back asynchronously; the core reads their effect in telemetry.
                let link = link.clone();
                tokio::spawn(async move {
                    match link.command(cmd).await {
                        CommandResult::Done => tracing::debug!("{cmd:?}: done"),
                        other => tracing::warn!("{cmd:?}: {other:?}"),
                    }
                });
            }
            Output::Winch(sp) => {
                if let Some(w) = winch.as_mut() {
                    match tokio::time::timeout(clock.wall_duration(PERIOD * 5), w.write(sp)).await {
                        Ok(Ok(())) => {}
                        Ok(Err(e)) => tracing::warn!("winch setpoint {sp:?} failed: {e}"),
                        Err(_) => tracing::warn!("winch setpoint {sp:?} timed out"),
                    }
                }
            }
            Output::Alarm(a) => {
                match a.severity {
                    crate::control::Severity::Critical => {
                        tracing::error!("alarm {:?} {:?}: {}", a.kind, a.phase, a.reason)
                    }
                    crate::control::Severity::Warning => {
                        tracing::warn!("alarm {:?} {:?}: {}", a.kind, a.phase, a.reason)
                    }
                }
                alarms.send_modify(|v| {
                    v.push(a);
                    if v.len() > RECENT_ALARMS {
                        v.remove(0);
                    }
                });
            }
            Output::Checkpoint(cp) => {
                if let Err(e) = store.save(&cp) {
                    tracing::error!("cannot save the mission checkpoint: {e}");
                }
            }
        }
    }
}
