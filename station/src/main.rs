//! `station`: parse the configuration (flags, environment, `--config` file), set up tracing,
//! run until ctrl-c or SIGTERM; or run one of the subcommands `station --help` lists
//! ([`station::cli::Command`]): `config check FILE`, `sync`, `conformance`.

use station::cli::{Command, ConfigCommand, ConformanceArgs, SyncArgs};
use station::config::LogFormat;
use station::{Config, Station};
use tokio_util::sync::CancellationToken;

#[tokio::main]
async fn main() -> anyhow::Result<()> {
    let args: Vec<std::ffi::OsString> = std::env::args_os().collect();
    let config = match Config::load_from(&args) {
        Ok(c) => c,
        Err(station::config::ConfigError::Args(e)) => e.exit(),
        Err(e) => {
            eprintln!("error: {e}");
            std::process::exit(2);
        }
    };
    match config.command.clone() {
        None => {}
        Some(Command::Config(ConfigCommand::Check { file })) => {
            if let Err(e) = config_check(&file) {
                eprintln!("error: {e}");
                std::process::exit(1);
            }
            return Ok(());
        }
        Some(Command::Sync(a)) => {
            init_tracing(LogFormat::Text);
            std::process::exit(sync_command(a).await);
        }
        Some(Command::Conformance(a)) => std::process::exit(conformance_command(a).await),
    }
    init_tracing(config.log_format);
    // Records and the token are the operator's business only: files 0600, directories 0700.
    // SAFETY: umask only sets the process's file-creation mask.
    unsafe {
        libc::umask(0o077);
    }
    if config.print_openapi {
        serde_json::to_writer_pretty(std::io::stdout(), &station::http::openapi())?;
        println!();
        return Ok(());
    }
    let stop_asked = stop_signals()?;
    let shutdown = CancellationToken::new();
    let station = Station::start(config, shutdown.clone()).await?;
    // The one line scripts and tests read: where to point a browser (nobody reading it is
    // nobody's loss).
    station::logging::say(&format!("station listening on http://{}/", station.http_addr));
    if let Some(t) = &station.sim_token {
        station::logging::say(&format!("console: http://{}/#token={t}", station.http_addr));
    }
    tokio::spawn(async move {
        if stop_asked.await.is_ok() {
            shutdown.cancel();
        }
    });
    if let Err(e) = station.wait().await {
        // A vital task died: the station stopped itself; a supervisor restarts it.
        tracing::error!("station stopped: {e}");
        std::process::exit(70);
    }
    Ok(())
}

/// The stop signals, taken before anything starts: a SIGTERM while the station starts (a
/// service stopped at once, a test that stops it as soon as MQTT tells its birth) would
/// otherwise kill it with records open and the broker told "connection_lost". The first one
/// stops the station cleanly (once it has started: a half-started station is not stopped
/// halfway); a second one, for an operator who will not wait, exits at once.
fn stop_signals() -> std::io::Result<tokio::sync::oneshot::Receiver<()>> {
    use tokio::signal::unix::{SignalKind, signal};
    let mut term = signal(SignalKind::terminate())?;
    let mut int = signal(SignalKind::interrupt())?;
    let (asked, stop_asked) = tokio::sync::oneshot::channel::<()>();
    tokio::spawn(async move {
        tokio::select! {
            _ = int.recv() => {}
            _ = term.recv() => {}
        }
        tracing::info!("shutting down");
        let _ = asked.send(());
        tokio::select! {
            _ = int.recv() => {}
            _ = term.recv() => {}
        }
        tracing::warn!("a second stop signal: exiting now, the records as they are");
        std::process::exit(130);
    });
    Ok(stop_asked)
}

/// `station config check FILE`: the file read as `--config FILE` would read it (with the
/// environment), every value parsed; what is wrong names the key.
fn config_check(file: &std::path::Path) -> anyhow::Result<()> {
    let name = file.display();
    let parse: [std::ffi::OsString; 3] = ["station".into(), "--config".into(), file.into()];
    let c = Config::load_from(parse).map_err(|e| anyhow::anyhow!("{e}"))?;
    // A file for the embedded simulator or for a robot, not both.
    if c.sim == c.link.is_some() {
        anyhow::bail!("{name}: give exactly one of `sim = true` and `link`");
    }
    c.mqtt_secrets().map_err(|e| anyhow::anyhow!("{name}: {e}"))?;
    c.check_database_url().map_err(|e| anyhow::anyhow!("{name}: {e}"))?;
    if let Some(spec) = c.tokens_spec()? {
        station::http::auth::Tokens::parse(&spec).map_err(|e| anyhow::anyhow!("{name}: tokens: {e}"))?;
    }
    println!("{name}: ok");
    Ok(())
}

fn init_tracing(format: LogFormat) {
    station::logging::init(match format {
        LogFormat::Text => station::logging::Format::Text,
        LogFormat::Json => station::logging::Format::Json,
    });
}

/// Copies the finished runs (completed or aborted) and their recordings; the station's id is
/// the one its rows carry. Exit 0 when everything is copied, 1 when a sync stopped (run it
/// again to go on), 2 for bad arguments.
async fn sync_command(a: SyncArgs) -> i32 {
    if !(a.to.starts_with("postgres://") || a.to.starts_with("postgresql://")) {
        eprintln!("error: --to: give the fleet database as postgres://…");
        return 2;
    }
    let db = a.data_dir.join("station.db");
    if !db.exists() {
        eprintln!("error: no station database at {}", db.display());
        return 2;
    }
    let run = async {
        let url = format!("sqlite://{}?mode=rw", db.display());
        let (local, _w) = station::store::Store::connect(&url, station::store::DEFAULT_STATION).await?;
        let stations = local.stations().await?;
        let id = match stations.as_slice() {
            [] => {
                println!("synced: no runs in {}", db.display());
                return Ok(0);
            }
            [one] => one.clone(),
            many => {
                anyhow::bail!("{} holds the runs of several stations ({})", db.display(), many.join(", "))
            }
        };
        // (The id names a folder of the archive: checked before anything is read or written.)
        station::ids::check_station_id(&id)
            .map_err(|e| anyhow::anyhow!("the runs in {}: {e}", db.display()))?;
        let local = local.reading(&id);
        let (fleet, _w) = station::store::Store::connect(&a.to, &id)
            .await
            .map_err(|e| anyhow::anyhow!("the fleet database of --to: {e}"))?;
        let recordings = a.data_dir.join("recordings");
        let mut show = |p: station::store::sync::Progress<'_>| match p {
            station::store::sync::Progress::FileArchived { run_id, path } => {
                println!("run {run_id}: archived {}", path.display())
            }
            station::store::sync::Progress::RunCopied { run_id } => println!("run {run_id}: copied"),
        };
        match station::store::sync::sync(&local, &fleet, &a.archive, &recordings, &mut show).await {
            Ok(report) => {
                println!("synced station {id}: {report}");
                // A run that cannot be copied is not done: a timer running this sees it.
                Ok(if report.skipped.is_empty() && report.damaged.is_empty() { 0 } else { 1 })
            }
            Err(e) => {
                eprintln!("error: sync stopped: {e}; run it again to go on");
                Ok(1)
            }
        }
    };
    match run.await {
        Ok(code) => code,
        Err(e) => {
            eprintln!("error: {e}");
            1
        }
    }
}

/// `station conformance`: a robot's firmware against WIRE.md's rules.
async fn conformance_command(a: ConformanceArgs) -> i32 {
    match station::conformance::run(&a.link).await {
        Ok(report) => {
            if a.json {
                println!("{}", serde_json::to_string_pretty(&report).unwrap_or_default());
            } else {
                print!("{}", station::conformance::table(&report));
            }
            if report.failed == 0 { 0 } else { 1 }
        }
        Err(e) => {
            eprintln!("error: cannot open {}: {e}", a.link);
            2
        }
    }
}
