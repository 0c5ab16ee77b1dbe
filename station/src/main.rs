//! `station`: parse the configuration, set up tracing, run until ctrl-c or SIGTERM.

use clap::Parser;
use station::{Config, Station};
use std::io::Write;
use tokio_util::sync::CancellationToken;

#[tokio::main]
async fn main() -> anyhow::Result<()> {
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env().unwrap_or_else(|_| "info".into()),
        )
        .with_writer(std::io::stderr)
        .init();
    // Records and the token are the operator's business only: files 0600, directories 0700.
    // SAFETY: umask only sets the process's file-creation mask.
    unsafe {
        libc::umask(0o077);
    }
    let config = Config::parse();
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
