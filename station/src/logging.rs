//! The station's log sink: standard error, written so that a sink that fails (a closed pipe, a
//! log shipper that died, a full disk behind a redirect) never stops the task that logged.
//!
//! tracing's `fmt` writer reports a failed write with `eprintln!`, which panics on a broken
//! pipe and so kills whichever task logged next (the link, the winch, the signal handler). Here
//! a failed write is swallowed and counted ([`lost_lines`], in `/metrics` as
//! `station_log_lines_lost_total`), and the layer's own error reports are off.

use std::io::Write;
use std::sync::atomic::{AtomicU64, Ordering};

static LOST: AtomicU64 = AtomicU64::new(0);

/// Log lines (events) that could not be written since the station started.
pub fn lost_lines() -> u64 {
    LOST.load(Ordering::Relaxed)
}

/// Standard error that never fails: a write that cannot be done is counted as a lost line.
#[derive(Clone, Copy, Default)]
pub struct Sink;

/// One event's writer.
pub struct SinkWriter;

impl Write for SinkWriter {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        // tracing's fmt layer writes one event in one call: one failed write is one lost line.
        if std::io::stderr().lock().write_all(buf).is_err() {
            LOST.fetch_add(1, Ordering::Relaxed);
        }
        Ok(buf.len())
    }
    fn flush(&mut self) -> std::io::Result<()> {
        let _ = std::io::stderr().flush();
        Ok(())
    }
}

impl<'a> tracing_subscriber::fmt::MakeWriter<'a> for Sink {
    type Writer = SinkWriter;
    fn make_writer(&'a self) -> SinkWriter {
        SinkWriter
    }
}

/// Text for a person (colour only at a terminal) or JSON lines.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Format {
    /// Human-readable lines.
    Text,
    /// One JSON object per line.
    Json,
}

/// Install the global subscriber: `RUST_LOG` or `info,sqlx=warn`, to [`Sink`].
pub fn init(format: Format) {
    use std::io::IsTerminal;
    // (sqlx tells of every migration it finds applied at info.)
    let filter =
        tracing_subscriber::EnvFilter::try_from_default_env().unwrap_or_else(|_| "info,sqlx=warn".into());
    let log = tracing_subscriber::fmt().with_env_filter(filter).with_writer(Sink).log_internal_errors(false);
    let _ = match format {
        // Colour codes only for a person at a terminal, never into a file or the journal.
        Format::Text => log.with_ansi(std::io::stderr().is_terminal()).try_init(),
        Format::Json => log.json().with_ansi(false).try_init(),
    };
}

/// Print a line on standard output for whoever reads it (a script, a person); a closed output
/// is nobody's loss and never a panic.
pub fn say(line: &str) {
    let mut out = std::io::stdout().lock();
    let _ = writeln!(out, "{line}");
    let _ = out.flush();
}
