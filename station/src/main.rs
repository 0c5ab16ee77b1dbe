//! `station`: parse the configuration (flags, environment, `--config` file), set up tracing,
//! run until ctrl-c or SIGTERM. `station config check FILE` validates a file and exits.

use station::config::LogFormat;
use station::{Config, Station};
use std::io::{IsTerminal, Write};
use tokio_util::sync::CancellationToken;

#[tokio::main]
async fn main() -> anyhow::Result<()> {
    let args: Vec<std::ffi::OsString> = std::env::args_os().collect();
    if args.get(1).is_some_and(|a| a == "config") {
        if let Err(e) = config_command(&args) {
            // (clap's own messages start with "error:" already.)
            let text = e.to_string();
            eprintln!("{}", if text.starts_with("error:") { text } else { format!("error: {text}") });
            std::process::exit(1);
        }
        return Ok(());
    }
    let config = match Config::load_from(&args) {
        Ok(c) => c,
        Err(station::config::ConfigError::Args(e)) => e.exit(),
        Err(e) => {
            eprintln!("error: {e}");
            std::process::exit(2);
        }
    };
    let filter = tracing_subscriber::EnvFilter::try_from_default_env().unwrap_or_else(|_| "info".into());
    let log = tracing_subscriber::fmt().with_env_filter(filter).with_writer(std::io::stderr);
    match config.log_format {
        // Colour codes only for a person at a terminal, never into a file or the journal.
        LogFormat::Text => log.with_ansi(std::io::stderr().is_terminal()).init(),
        LogFormat::Json => log.json().with_ansi(false).init(),
    }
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
    let shutdown = CancellationToken::new();
    let station = Station::start(config, shutdown.clone()).await?;
    // The one line scripts and tests read: where to point a browser.
    let mut out = std::io::stdout();
    writeln!(out, "station listening on http://{}/", station.http_addr)?;
    if let Some(t) = &station.sim_token {
        writeln!(out, "console: http://{}/#token={t}", station.http_addr)?;
    }
    out.flush()?;
    tokio::spawn(async move {
        let mut term = tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate()).ok();
        tokio::select! {
            _ = tokio::signal::ctrl_c() => {}
            _ = async { match term.as_mut() { Some(t) => { t.recv().await; } None => std::future::pending().await } } => {}
        }
        tracing::info!("shutting down");
        shutdown.cancel();
    });
    station.join().await;
    Ok(())
}

/// `station config check FILE`: the file read as `--config FILE` would read it (with the
/// environment), every value parsed; prints what is wrong, naming the key.
fn config_command(args: &[std::ffi::OsString]) -> anyhow::Result<()> {
    let usage = "usage: station config check FILE";
    match (args.get(2).and_then(|a| a.to_str()), args.get(3)) {
        (Some("check"), Some(file)) if args.len() == 4 => {
            let name = file.to_string_lossy();
            let parse: [std::ffi::OsString; 3] = ["station".into(), "--config".into(), file.clone()];
            let c = Config::load_from(parse).map_err(|e| anyhow::anyhow!("{e}"))?;
            // A file for the embedded simulator or for a robot, not both.
            if c.sim == c.link.is_some() {
                anyhow::bail!("{name}: give exactly one of `sim = true` and `link`");
            }
            if let Some(spec) = c.tokens_spec()? {
                station::http::auth::Tokens::parse(&spec)
                    .map_err(|e| anyhow::anyhow!("{name}: tokens: {e}"))?;
            }
            println!("{name}: ok");
            Ok(())
        }
        _ => anyhow::bail!("{usage}"),
    }
}
