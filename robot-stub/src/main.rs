//! `robot-stub`: serve the simulated robot over a pseudo-terminal, a serial port or TCP.

use anyhow::{Context, bail};
use clap::Parser;
use protocol::transport::{self, BoxedStream, LinkAddr};
use robot_stub::faults::FaultHandle;
use robot_stub::firmware::{Firmware, FirmwareConfig};
use robot_stub::model::Params;
use robot_stub::plant::{Plant, TetherParams};
use robot_stub::profile::Profile;
use robot_stub::winch::WinchDrive;
use robot_stub::{clock::Clock, server};
use std::io::Write;
use std::path::PathBuf;
use tokio::sync::{mpsc, watch};
use tokio_util::sync::CancellationToken;

/// The simulated in-pipe cleaning robot: serves the tether protocol (`--pty`, `--serial`,
/// `--tcp`), or computes the statics (`analyze`).
#[derive(Parser, Debug)]
#[command(version, about, args_conflicts_with_subcommands = true)]
struct Cli {
    #[command(subcommand)]
    cmd: Option<Cmd>,
    #[command(flatten)]
    serve: Args,
}

#[derive(clap::Subcommand, Debug)]
enum Cmd {
    /// Normal forces, traction, tether load, margin and reach (MODEL.md), as text or --json.
    Analyze(robot_stub::analyze::AnalyzeArgs),
}

/// Serving options.
#[derive(clap::Args, Debug)]
struct Args {
    /// Create a pseudo-terminal pair and serve on it; prints `PTY <path>` for the station.
    #[arg(long, conflicts_with_all = ["serial", "tcp"])]
    pty: bool,
    /// With --pty: also create a symlink at this path to the pty (stable across restarts).
    #[arg(long, requires = "pty")]
    pty_link: Option<PathBuf>,
    /// Serve on a serial port: PATH[@BAUD].
    #[arg(long, conflicts_with = "tcp")]
    serial: Option<String>,
    /// Listen on TCP (e.g. 127.0.0.1:7000, port 0 picks one); prints `TCP <addr>`.
    #[arg(long)]
    tcp: Option<String>,
    /// Telemetry rate, Hz.
    #[arg(long, default_value_t = 50.0)]
    telemetry_hz: f64,
    /// Station heartbeat silence that latches the link-loss failsafe, s.
    #[arg(long, default_value_t = 1.5)]
    link_timeout_s: f64,
    /// Simulated time runs this many times faster than wall time.
    #[arg(long, default_value_t = 1.0)]
    speedup: f64,
    /// The pipeline (TOML, see profiles/); default: the level 1500 m main.
    #[arg(long)]
    profile: Option<PathBuf>,
    /// Serve the winch drive's Modbus TCP registers here (WINCH.md); prints `MODBUS <addr>`.
    #[arg(long)]
    modbus: Option<String>,
    /// Fault: probability that a byte on the link gets a bit flipped (0–1).
    #[arg(long, default_value_t = 0.0)]
    corrupt_rate: f64,
    /// Fault: probability that a frame on the link is lost (0–1).
    #[arg(long, default_value_t = 0.0)]
    drop_rate: f64,
    /// Fault: added one-way link latency, ms.
    #[arg(long, default_value_t = 0.0)]
    latency_ms: f64,
    /// Fault: cut the link at this simulated time (s) ...
    #[arg(long, requires = "cut_for_s")]
    cut_at_s: Option<f64>,
    /// ... for this long (s).
    #[arg(long, requires = "cut_at_s")]
    cut_for_s: Option<f64>,
    /// Fault: limit the link to this many bit/s (8N1).
    #[arg(long)]
    baud: Option<u32>,
    /// Fault: this drive motor (wheel 1–6) has failed; repeatable.
    #[arg(long)]
    fail_motor: Vec<u8>,
    /// Fault: a slippery section FROM:TO:MU (m, m, adhesion).
    #[arg(long)]
    slippery: Option<String>,
    /// Fault: the tether snags at CHAINAGE:LOAD (m, N).
    #[arg(long)]
    snag: Option<String>,
    /// Fault: the leak sensor is wet.
    #[arg(long)]
    leak: bool,
    /// The firmware applies at most this telemetry rate, Hz, whatever `SetParam` asks within
    /// the limits (a robot that clamps to its line's budget; its `Param` answer says so).
    #[arg(long)]
    telemetry_cap_hz: Option<f64>,
    /// Break a rule of WIRE.md on purpose, to test `station conformance`: duplicate-exec,
    /// no-final-ack, late-watchdog, lie-fingerprint, drive-in-failsafe, no-supersede,
    /// no-param-echo; repeatable.
    #[arg(long)]
    misbehave: Vec<robot_stub::firmware::Misbehave>,
}

impl Args {
    /// The faults given on the command line, as the runtime commands would set them.
    fn faults(&self) -> anyhow::Result<FaultHandle> {
        let h = FaultHandle::default();
        let mut cmds = vec![
            format!("corrupt {}", self.corrupt_rate),
            format!("drop {}", self.drop_rate),
            format!("latency-ms {}", self.latency_ms),
        ];
        if let Some(b) = self.baud {
            cmds.push(format!("baud {b}"));
        }
        for m in &self.fail_motor {
            cmds.push(format!("motor {m}"));
        }
        if let Some(s) = &self.slippery {
            cmds.push(format!("slippery {}", s.replace(':', " ")));
        }
        if let Some(s) = &self.snag {
            cmds.push(format!("snag {}", s.replace(':', " ")));
        }
        if self.leak {
            cmds.push("leak on".into());
        }
        for c in cmds {
            h.apply(&c, 0.0).map_err(|e| anyhow::anyhow!("fault flag: {e}"))?;
        }
        if let (Some(at), Some(dur)) = (self.cut_at_s, self.cut_for_s) {
            h.update(|f| f.link.cut = Some((at, dur)));
        }
        Ok(h)
    }
}

fn main() -> anyhow::Result<()> {
    let cli = Cli::parse();
    match cli.cmd {
        Some(Cmd::Analyze(a)) => {
            let r = match robot_stub::analyze::report(&a) {
                Ok(r) => r,
                Err(e) => {
                    eprintln!("robot-stub analyze: {e:#}");
                    std::process::exit(2);
                }
            };
            if a.json {
                println!("{}", serde_json::to_string_pretty(&r)?);
            } else {
                print!("{}", robot_stub::analyze::text(&a, &r));
            }
            Ok(())
        }
        None => tokio::runtime::Runtime::new()?.block_on(serve(cli.serve)),
    }
}

async fn serve(args: Args) -> anyhow::Result<()> {
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env().unwrap_or_else(|_| "info".into()),
        )
        .with_writer(std::io::stderr)
        .init();
    // Signals first: a SIGTERM that comes as soon as the address is printed is a clean stop,
    // not the default action's kill.
    let mut term = tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate())?;
    let mut int = tokio::signal::unix::signal(tokio::signal::unix::SignalKind::interrupt())?;
    if !(args.speedup > 0.0 && args.speedup.is_finite()) {
        bail!("--speedup must be a positive number, got {}", args.speedup);
    }
    if !(1.0..=100.0).contains(&args.telemetry_hz) {
        bail!("--telemetry-hz must be within 1..=100, got {}", args.telemetry_hz);
    }
    if !(0.2..=30.0).contains(&args.link_timeout_s) {
        bail!("--link-timeout-s must be within 0.2..=30, got {}", args.link_timeout_s);
    }
    let cfg = FirmwareConfig {
        telemetry_rate_hz: args.telemetry_hz,
        link_timeout_s: args.link_timeout_s,
        telemetry_rate_cap_hz: args.telemetry_cap_hz,
        misbehave: args.misbehave.clone(),
        ..Default::default()
    };
    let profile = match &args.profile {
        Some(p) => Profile::load(p)?,
        None => Profile::level(),
    };
    let fw = Firmware::with_plant(cfg, Plant::new(Params::default(), TetherParams::default(), profile));
    let winch = WinchDrive::new();
    let faults = args.faults()?;
    let shutdown = CancellationToken::new();
    let (links_tx, links_rx) = mpsc::channel::<BoxedStream>(4);
    let mut stdout = std::io::stdout();

    // Kept alive for the whole run: the pty's slave end (so the master never hangs up).
    let mut _keep = None;
    if args.pty {
        let (master, slave, path) = transport::pty_pair().context("creating a pseudo-terminal")?;
        if let Some(link) = &args.pty_link {
            let _ = std::fs::remove_file(link);
            std::os::unix::fs::symlink(&path, link).with_context(|| format!("linking {}", link.display()))?;
        }
        writeln!(stdout, "PTY {}", path.display())?;
        links_tx.send(Box::new(master)).await.map_err(|_| anyhow::anyhow!("robot task gone"))?;
        _keep = Some(slave);
    } else if let Some(s) = &args.serial {
        let addr: LinkAddr = format!("serial:{s}").parse()?;
        let LinkAddr::Serial { path, baud } = addr else { unreachable!("parsed as serial") };
        let port =
            transport::open_serial(&path, baud).with_context(|| format!("opening {}", path.display()))?;
        writeln!(stdout, "SERIAL {}", path.display())?;
        links_tx.send(Box::new(port)).await.map_err(|_| anyhow::anyhow!("robot task gone"))?;
    } else if let Some(a) = &args.tcp {
        let listener = tokio::net::TcpListener::bind(a).await.with_context(|| format!("binding {a}"))?;
        writeln!(stdout, "TCP {}", listener.local_addr()?)?;
        tokio::spawn(server::accept_tcp(listener, links_tx.clone(), shutdown.clone()));
    } else {
        bail!("choose a link: --pty, --serial PATH[@BAUD] or --tcp ADDR");
    }
    if let Some(a) = &args.modbus {
        let listener =
            tokio::net::TcpListener::bind(a).await.with_context(|| format!("binding Modbus on {a}"))?;
        writeln!(stdout, "MODBUS {}", listener.local_addr()?)?;
        tokio::spawn(winch.clone().serve(listener, shutdown.clone().cancelled_owned()));
    }
    stdout.flush()?;

    let (view, _) = watch::channel(Default::default());
    let clock = Clock::new(args.speedup);
    // Faults can be changed while running: one `fault …` command per line on stdin. Read on a
    // plain thread, not tokio's blocking pool: the runtime waits for its blocking threads at
    // exit, and a read of an open stdin never ends, so SIGTERM would not end the process.
    let stdin_faults = faults.clone();
    let (lines_tx, mut lines) = tokio::sync::mpsc::unbounded_channel::<String>();
    std::thread::spawn(move || {
        use std::io::BufRead;
        for line in std::io::stdin().lock().lines() {
            let Ok(line) = line else { break };
            if lines_tx.send(line).is_err() {
                break;
            }
        }
    });
    tokio::spawn(async move {
        while let Some(line) = lines.recv().await {
            let Some(cmd) = line.trim().strip_prefix("fault ") else { continue };
            match stdin_faults.apply(cmd, clock.now().as_secs_f64()) {
                Ok(now) => tracing::info!("faults now {now}"),
                Err(e) => tracing::warn!("fault command {cmd:?} refused: {e}"),
            }
        }
    });
    let robot = tokio::spawn(server::run(
        server::Robot { firmware: fw, winch, faults },
        clock,
        links_rx,
        view,
        shutdown.clone(),
    ));
    tokio::select! {
        _ = int.recv() => {}
        _ = term.recv() => {}
    }
    shutdown.cancel();
    robot.await?;
    if let Some(link) = &args.pty_link {
        let _ = std::fs::remove_file(link);
    }
    drop(links_tx);
    Ok(())
}
