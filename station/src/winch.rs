//! The winch driver: the drive's register map of `robot-stub/WINCH.md` over Modbus TCP or
//! RTU (tokio-modbus), behind [`WinchDriver`] so the control loop never sees Modbus.

use crate::control::{WinchReading, WinchSetpoint};
use clock::Clock;
use domain::winch::{holding, input};
use futures::future::BoxFuture;
use protocol::transport;
use std::fmt;
use std::io;
use std::str::FromStr;
use std::time::Duration;
use tokio::sync::{mpsc, watch};
use tokio_modbus::prelude::*;
use tokio_util::sync::CancellationToken;

/// What the control loop needs of a winch drive.
pub trait WinchDriver: Send {
    /// Read the drive's state (and keep its watchdog alive).
    fn read(&mut self) -> BoxFuture<'_, io::Result<WinchReading>>;
    /// Set the drive's mode and setpoint.
    fn write(&mut self, sp: WinchSetpoint) -> BoxFuture<'_, io::Result<()>>;
    /// Reset the drive's latched faults (WINCH.md: write 1 to `COMMAND`).
    fn reset_faults(&mut self) -> BoxFuture<'_, io::Result<()>>;
}

/// Where the winch drive is: `tcp:HOST:PORT` or `rtu:PATH[@BAUD]`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum WinchAddr {
    /// Modbus TCP.
    Tcp(std::net::SocketAddr),
    /// Modbus RTU on a serial port.
    Rtu {
        /// Device.
        path: std::path::PathBuf,
        /// Bits per second.
        baud: u32,
    },
}

impl FromStr for WinchAddr {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        if let Some(a) = s.strip_prefix("tcp:") {
            a.parse().map(WinchAddr::Tcp).map_err(|_| format!("winch address {s:?}: expected tcp:IP:PORT"))
        } else if let Some(r) = s.strip_prefix("rtu:") {
            let (path, baud) = match r.rsplit_once('@') {
                Some((p, b)) => {
                    (p, b.parse().map_err(|_| format!("winch address {s:?}: baud is not a number"))?)
                }
                None => (r, 19_200),
            };
            Ok(WinchAddr::Rtu { path: path.into(), baud })
        } else {
            Err(format!("winch address {s:?}: expected tcp:IP:PORT or rtu:PATH[@BAUD]"))
        }
    }
}

impl fmt::Display for WinchAddr {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            WinchAddr::Tcp(a) => write!(f, "tcp:{a}"),
            WinchAddr::Rtu { path, baud } => write!(f, "rtu:{}@{baud}", path.display()),
        }
    }
}

pub use domain::winch::{decode_inputs, encode_setpoint};

/// How long one Modbus request may take before the connection is dropped, wall time. A
/// reply that comes later would answer the next request; dropping the connection (TCP) or
/// reopening the port (RTU) makes sure it never does. On a paced clock (`--sim`) the time the
/// station was not seen running does not count ([`Clock::stalled`]): the drive was not late,
/// the station was; a request gives up after 40 times this in any case.
pub const REQUEST_TIMEOUT: Duration = Duration::from_millis(250);
/// On a paced clock (`--sim`), the simulated time a Modbus transaction may take: a drive on a
/// real bus answers in a few milliseconds.
pub const MODBUS_SIM_LATENCY: Duration = Duration::from_millis(50);
/// First reconnect delay after a failure; doubles up to [`RECONNECT_MAX`].
pub const RECONNECT_MIN: Duration = Duration::from_millis(100);
/// Longest reconnect delay.
pub const RECONNECT_MAX: Duration = Duration::from_secs(2);

/// A winch drive on Modbus. After any failed or late request the connection is dropped and
/// opened again (with backoff), so a stale reply is never taken for a fresh one.
pub struct ModbusWinch {
    addr: WinchAddr,
    ctx: Option<tokio_modbus::client::Context>,
    watchdog: u16,
    /// No reconnect before this (backoff), and the current delay.
    retry: (std::time::Instant, Duration),
    /// Connections opened so far.
    connects: u64,
    /// The station's clock: on a paced one, time the station was not scheduled is not held
    /// against the drive.
    clock: Clock,
}

fn modbus_err(e: impl fmt::Display) -> io::Error {
    io::Error::other(format!("modbus: {e}"))
}

async fn open(addr: &WinchAddr) -> io::Result<tokio_modbus::client::Context> {
    Ok(match addr {
        WinchAddr::Tcp(a) => tokio_modbus::client::tcp::connect(*a).await?,
        WinchAddr::Rtu { path, baud } => {
            let port = transport::open_serial(path, *baud)?;
            tokio_modbus::client::rtu::attach_slave(port, Slave(1))
        }
    })
}

impl ModbusWinch {
    /// Connect to a drive.
    pub async fn connect(addr: &WinchAddr) -> io::Result<ModbusWinch> {
        let ctx = tokio::time::timeout(REQUEST_TIMEOUT * 4, open(addr))
            .await
            .map_err(|_| io::Error::new(io::ErrorKind::TimedOut, "connecting timed out"))??;
        Ok(ModbusWinch {
            addr: addr.clone(),
            ctx: Some(ctx),
            watchdog: 0,
            retry: (std::time::Instant::now(), Duration::ZERO),
            connects: 1,
            clock: Clock::wall(),
        })
    }

    /// Time requests on the station's clock: on a paced clock (`--sim`), a request's timeout
    /// leaves out the time the station was not scheduled.
    pub fn on_clock(self, clock: Clock) -> ModbusWinch {
        ModbusWinch { clock, ..self }
    }

    /// Connections opened so far (1 until a failure made it reconnect).
    pub fn connects(&self) -> u64 {
        self.connects
    }

    /// The open context, reconnecting (after the backoff) if the last request failed.
    async fn ctx(&mut self) -> io::Result<&mut tokio_modbus::client::Context> {
        if self.ctx.is_none() {
            let now = std::time::Instant::now();
            if now < self.retry.0 {
                // Waiting out the backoff: not an exchange, not counted as a failure.
                return Err(io::Error::new(io::ErrorKind::WouldBlock, "waiting to reconnect"));
            }
            match tokio::time::timeout(REQUEST_TIMEOUT * 4, open(&self.addr)).await {
                Ok(Ok(ctx)) => {
                    self.ctx = Some(ctx);
                    self.connects += 1;
                    self.retry.1 = Duration::ZERO;
                }
                Ok(Err(e)) => return Err(self.failed(e)),
                Err(_) => {
                    return Err(self.failed(io::Error::new(io::ErrorKind::TimedOut, "connecting timed out")));
                }
            }
        }
        Ok(self.ctx.as_mut().expect("just opened"))
    }

    /// A request failed: drop the connection (a late reply dies with it). The first reconnect
    /// is at once; while it keeps failing the delay doubles from [`RECONNECT_MIN`].
    fn failed(&mut self, e: io::Error) -> io::Error {
        self.ctx = None;
        let delay = self.retry.1;
        self.retry = (std::time::Instant::now() + delay, (delay * 2).clamp(RECONNECT_MIN, RECONNECT_MAX));
        e
    }

    /// Run one exchange with the per-request timeout; any failure drops the connection.
    async fn exchange<T>(
        &mut self,
        f: impl for<'c> FnOnce(&'c mut tokio_modbus::client::Context) -> BoxFuture<'c, io::Result<T>>,
    ) -> io::Result<T> {
        let clock = self.clock;
        let ctx = self.ctx().await?;
        let answer = {
            let mut request = f(ctx);
            let (asked, stalled_before) = (tokio::time::Instant::now(), clock.stalled());
            let mut wait = REQUEST_TIMEOUT;
            loop {
                match tokio::time::timeout(wait, &mut request).await {
                    Ok(answer) => break Some(answer),
                    Err(_) => {
                        // The wait, less the time the station was not scheduled (none on the
                        // wall clock), up to a bound for a station that is never scheduled.
                        let waited = asked.elapsed();
                        let awake = waited.saturating_sub(clock.stalled().saturating_sub(stalled_before));
                        if awake >= REQUEST_TIMEOUT || waited >= REQUEST_TIMEOUT * 40 {
                            break None;
                        }
                        wait = (REQUEST_TIMEOUT - awake).max(Duration::from_millis(1));
                    }
                }
            }
        };
        match answer {
            Some(Ok(v)) => Ok(v),
            Some(Err(e)) => Err(self.failed(e)),
            None => Err(self.failed(io::Error::new(
                io::ErrorKind::TimedOut,
                format!("winch drive did not answer within {} ms", REQUEST_TIMEOUT.as_millis()),
            ))),
        }
    }

    async fn do_read(&mut self) -> io::Result<WinchReading> {
        self.watchdog = self.watchdog.wrapping_add(1);
        let wd = self.watchdog;
        self.exchange(move |ctx| {
            Box::pin(async move {
                ctx.write_single_register(holding::WATCHDOG, wd)
                    .await
                    .map_err(modbus_err)?
                    .map_err(modbus_err)?;
                let r = ctx
                    .read_input_registers(0, input::COUNT)
                    .await
                    .map_err(modbus_err)?
                    .map_err(modbus_err)?;
                decode_inputs(&r).ok_or_else(|| modbus_err("short read"))
            })
        })
        .await
    }

    async fn do_write(&mut self, sp: WinchSetpoint) -> io::Result<()> {
        self.exchange(move |ctx| {
            Box::pin(async move {
                ctx.write_multiple_registers(holding::MODE, &encode_setpoint(sp))
                    .await
                    .map_err(modbus_err)?
                    .map_err(modbus_err)
            })
        })
        .await
    }
}

impl WinchDriver for ModbusWinch {
    fn read(&mut self) -> BoxFuture<'_, io::Result<WinchReading>> {
        Box::pin(self.do_read())
    }
    fn write(&mut self, sp: WinchSetpoint) -> BoxFuture<'_, io::Result<()>> {
        Box::pin(self.do_write(sp))
    }
    fn reset_faults(&mut self) -> BoxFuture<'_, io::Result<()>> {
        Box::pin(self.exchange(|ctx| {
            Box::pin(async move {
                ctx.write_single_register(holding::COMMAND, 1).await.map_err(modbus_err)?.map_err(modbus_err)
            })
        }))
    }
}

/// The drive's fault bits (WINCH.md), by name.
pub use crate::control::winch_fault_names as fault_names;

/// The winch link's counters, for `/status` and `/metrics`.
#[derive(Debug, Default)]
pub struct WinchStats {
    /// Readings taken.
    pub reads: std::sync::atomic::AtomicU64,
    /// Setpoints written.
    pub writes: std::sync::atomic::AtomicU64,
    /// Failed or late exchanges (each drops the connection).
    pub errors: std::sync::atomic::AtomicU64,
}

/// The winch task as the control task sees it: the latest setpoint goes in, readings come out.
pub struct WinchHandle {
    /// The setpoint the drive should have (latest wins; written when it changes, and again
    /// after a failed write).
    pub setpoint: watch::Sender<Option<WinchSetpoint>>,
    /// Readings, one per period while the drive answers.
    pub readings: mpsc::Receiver<WinchReading>,
    /// The last setpoint the drive acknowledged.
    pub written: watch::Receiver<Option<WinchSetpoint>>,
    /// Counters.
    pub stats: std::sync::Arc<WinchStats>,
    /// Ask the task to reset the drive's latched faults.
    pub reset: mpsc::Sender<()>,
}

/// Start the winch task: it owns the driver, reads the drive every `period` of the station's
/// clock (keeping the drive's watchdog alive) and writes setpoints, so the control loop never
/// waits on Modbus. When `shutdown` is cancelled it writes LOCK (the
/// control task sets LOCK before it lets the rest stop; LOCK is written whatever it last set,
/// so a control task that died leaves the winch braked too) and ends.
pub fn start(
    mut driver: Box<dyn WinchDriver>,
    clock: Clock,
    period: Duration,
    shutdown: CancellationToken,
) -> (WinchHandle, impl std::future::Future<Output = ()> + Send) {
    let (setpoint, mut wanted) = watch::channel(None);
    let (readings_tx, readings) = mpsc::channel(8);
    let (written_tx, written_rx) = watch::channel(None);
    let (reset, mut reset_rx) = mpsc::channel(4);
    let stats = std::sync::Arc::new(WinchStats::default());
    let counters = stats.clone();
    let task = async move {
        use std::sync::atomic::Ordering::Relaxed;
        let mut tick = clock.interval(period);
        // On a paced clock (`--sim`), time waits for the drive's next reading.
        let keeper = clock.keeper();
        keeper.owe_next(period);
        let mut written: Option<WinchSetpoint> = None;
        let mut failing = false;
        loop {
            tokio::select! {
                _ = shutdown.cancelled() => break,
                _ = tick.tick() => {}
            }
            // The drive answers within milliseconds: time waits for it (at 100x a loopback
            // round trip would otherwise be a tenth of a simulated second, and the payout would
            // trail the robot near the entrance, where the short tether is stiffest).
            keeper.owe_within(MODBUS_SIM_LATENCY);
            if reset_rx.try_recv().is_ok() {
                match driver.reset_faults().await {
                    Ok(()) => tracing::info!("winch drive: latched faults reset"),
                    Err(e) => tracing::warn!("winch drive: fault reset failed: {e}"),
                }
            }
            let want = *wanted.borrow_and_update();
            let wrote = match want {
                Some(sp) if want != written => driver.write(sp).await.map(|()| {
                    counters.writes.fetch_add(1, Relaxed);
                    written = want;
                    written_tx.send_replace(want);
                }),
                _ => Ok(()),
            };
            let result = match wrote {
                Ok(()) => driver.read().await,
                Err(e) => Err(e),
            };
            keeper.owe_next(period);
            failing = passed_on(result, &counters, failing, &readings_tx);
        }
        // The station leaves the winch braked, whatever the control task last asked (it asks
        // LOCK itself when it stops as asked; when it died, it asked nothing more).
        if written != Some(WinchSetpoint::Lock)
            && let Err(e) = driver.write(WinchSetpoint::Lock).await
        {
            tracing::error!("shutting down: the winch was not locked: {e}");
        }
    };
    (WinchHandle { setpoint, readings, written: written_rx, stats, reset }, task)
}

/// A reading passed to the control loop (it takes every one; if it is behind, the newest
/// wins), or a failure counted and said once until the drive answers again; whether the drive
/// is failing now.
fn passed_on(
    result: io::Result<WinchReading>,
    counters: &WinchStats,
    failing: bool,
    readings: &mpsc::Sender<WinchReading>,
) -> bool {
    use std::sync::atomic::Ordering::Relaxed;
    match result {
        Ok(r) => {
            counters.reads.fetch_add(1, Relaxed);
            if failing {
                tracing::info!("winch drive answering again");
            }
            let _ = readings.try_send(r);
            false
        }
        Err(e) if e.kind() == io::ErrorKind::WouldBlock => failing,
        Err(e) => {
            counters.errors.fetch_add(1, Relaxed);
            if failing {
                tracing::debug!("winch drive: {e}");
            } else {
                tracing::warn!("winch drive: {e}");
            }
            true
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::io::{Read, Write};
    use std::net::{SocketAddr, TcpListener};

    /// A fake Modbus TCP drive (the simulator's drive, `robot_stub::winch`, answers at once
    /// and runs on the runtime under test): on its own thread, it holds its first reply back
    /// for `first_late`; every other reply goes at once. Input registers read as zeros.
    fn drive(first_late: Duration) -> SocketAddr {
        let listener = TcpListener::bind("127.0.0.1:0").unwrap();
        let addr = listener.local_addr().unwrap();
        std::thread::spawn(move || {
            let mut late = Some(first_late);
            while let Ok((mut s, _)) = listener.accept() {
                loop {
                    let mut head = [0u8; 7];
                    if s.read_exact(&mut head).is_err() {
                        break;
                    }
                    let mut pdu = vec![0u8; usize::from(u16::from_be_bytes([head[4], head[5]])) - 1];
                    if s.read_exact(&mut pdu).is_err() {
                        break;
                    }
                    let reply_pdu = match pdu[0] {
                        0x04 => {
                            let n = u16::from_be_bytes([pdu[3], pdu[4]]);
                            let mut r = vec![0x04, (2 * n) as u8];
                            r.resize(2 + 2 * usize::from(n), 0);
                            r
                        }
                        _ => pdu.clone(), // 0x06 and 0x10 echo (0x10: the first five bytes)
                    };
                    let reply_pdu = if pdu[0] == 0x10 { reply_pdu[..5].to_vec() } else { reply_pdu };
                    let len = (reply_pdu.len() + 1) as u16;
                    let mut reply = head[..4].to_vec();
                    reply.extend_from_slice(&len.to_be_bytes());
                    reply.push(head[6]);
                    reply.extend_from_slice(&reply_pdu);
                    if let Some(d) = late.take() {
                        std::thread::sleep(d);
                    }
                    if s.write_all(&reply).is_err() {
                        break;
                    }
                }
            }
        });
        addr
    }

    /// The station's pulse (as `Station::start` spawns it).
    fn loops_reading(clock: Clock) -> tokio::task::JoinHandle<()> {
        tokio::spawn(clock.pulse())
    }

    /// One read with the runtime blocked for the first 500 ms of it (the station not
    /// scheduled) and the drive answering after 600 ms.
    async fn read_across_a_stall(clock: Clock) -> io::Result<WinchReading> {
        let addr = drive(Duration::from_millis(600));
        let mut w = ModbusWinch::connect(&WinchAddr::Tcp(addr)).await.unwrap().on_clock(clock);
        let loops = loops_reading(clock);
        tokio::task::yield_now().await;
        // Runs as soon as the read waits for its answer, and holds the (one) thread.
        tokio::spawn(async { std::thread::sleep(Duration::from_millis(500)) });
        let r = w.read().await;
        loops.abort();
        r
    }

    #[tokio::test]
    async fn on_a_paced_clock_the_time_the_station_was_not_scheduled_is_not_held_against_the_drive() {
        let clock = Clock::paced(100.0);
        let r = read_across_a_stall(clock).await;
        assert!(r.is_ok(), "the drive answered 150 ms into the station's time: {r:?}");
        assert!(clock.stalled() >= Duration::from_millis(300), "{:?}", clock.stalled());
    }

    #[tokio::test]
    async fn on_the_wall_clock_a_reply_later_than_the_timeout_fails_the_request() {
        let r = read_across_a_stall(Clock::wall()).await;
        let e = r.expect_err("the drive answered after 600 ms of wall time");
        assert_eq!(e.kind(), io::ErrorKind::TimedOut, "{e}");
        assert!(e.to_string().contains("within 250 ms"), "{e}");
    }

    #[tokio::test]
    async fn on_a_paced_clock_a_drive_late_while_the_station_runs_still_times_out() {
        let clock = Clock::paced(100.0);
        let addr = drive(Duration::from_secs(2));
        let mut w = ModbusWinch::connect(&WinchAddr::Tcp(addr)).await.unwrap().on_clock(clock);
        let loops = loops_reading(clock);
        let asked = std::time::Instant::now();
        let e = w.read().await.expect_err("the drive answers after 2 s");
        loops.abort();
        assert_eq!(e.kind(), io::ErrorKind::TimedOut, "{e}");
        assert!(asked.elapsed() < Duration::from_secs(2), "waited {:?}", asked.elapsed());
        assert_eq!(w.connects(), 1, "the connection is dropped, and opened again on the next request");
    }
}
