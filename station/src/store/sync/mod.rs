//! `station sync`: a field station's finished runs (completed or aborted), their rows and
//! their MCAP files, copied to a fleet database and an archive directory (a mounted share).
//!
//! One run at a time, oldest first: its files are copied into `ARCHIVE/STATION_ID/` (each to a
//! `.part` file, synced, then renamed: a file there is whole), then its rows go into the fleet
//! database in one transaction, the run's row with them. A run whose row is in the fleet
//! database is done, and is passed over: a second sync copies nothing. A sync cut anywhere
//! (the database away, the share gone, the process killed) leaves whole runs or none in the
//! database and whole files or `.part` files in the archive; the next sync goes on from there
//! (a file already archived whole is not copied again).

mod copy;
mod files;
mod verify;

pub use verify::verify;

use super::{
    AuditRow, Backend, EventRow, ObservationRow, Store, StoreError, insert_audit, insert_event,
    insert_observation, upsert_coverage, upsert_summary,
};
use crate::ids::{RunId, RunState};
use files::{archive_bytes, open_recording, read_whole};
use sqlx::Row;
use std::path::{Path, PathBuf};

/// What a sync did.
#[derive(Debug, Default, Clone, PartialEq, Eq)]
pub struct SyncReport {
    /// Finished runs copied now.
    pub runs_copied: u64,
    /// Finished runs the fleet database had already.
    pub runs_present: u64,
    /// Rows copied (runs, events, history, recordings, audit, missions, pipelines).
    pub rows_copied: u64,
    /// Recording files copied into the archive.
    pub files_copied: u64,
    /// Recording files the archive had already, whole.
    pub files_present: u64,
    /// Bytes copied into the archive.
    pub bytes_copied: u64,
    /// Finished runs left for a later sync: a recording still being finished.
    pub runs_deferred: u64,
    /// Runs that cannot be copied, and why (a recording file missing, a file refused: a
    /// symbolic link, not a regular file, a path outside the recordings folder).
    pub skipped: Vec<String>,
    /// Recordings found damaged (copied as `….damaged`, recorded `damaged`), and why.
    pub damaged: Vec<String>,
}

impl std::fmt::Display for SyncReport {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "{} runs copied ({} rows), {} already in the fleet database; {} files archived ({} bytes), {} already there",
            self.runs_copied,
            self.rows_copied,
            self.runs_present,
            self.files_copied,
            self.bytes_copied,
            self.files_present
        )?;
        if self.runs_deferred > 0 {
            write!(f, "; {} runs left for later (a recording still being finished)", self.runs_deferred)?;
        }
        for why in &self.skipped {
            write!(f, "; not copied: {why}")?;
        }
        for why in &self.damaged {
            write!(f, "; damaged: {why}")?;
        }
        Ok(())
    }
}

/// A step done, for a caller that shows progress (or, in a test, cuts the connection).
#[derive(Debug)]
pub enum Progress<'a> {
    /// A recording file is whole in the archive.
    FileArchived {
        /// Its run.
        run_id: RunId,
        /// Where it is now.
        path: &'a Path,
    },
    /// A run's rows are committed in the fleet database.
    RunCopied {
        /// The run.
        run_id: RunId,
    },
}

/// Why a sync stopped (what it did until then is in `done`).
#[derive(Debug, thiserror::Error)]
#[error("{what} ({done} before it stopped)")]
pub struct SyncError {
    /// What failed.
    pub what: String,
    /// What was done.
    pub done: SyncReport,
}

/// Copy `local`'s finished runs to `fleet` and `archive`. `recordings_dir` is where the
/// station's recordings are, for paths stored relative to a station's working directory.
pub async fn sync(
    local: &Store,
    fleet: &Store,
    archive: &Path,
    recordings_dir: &Path,
    on: &mut (dyn FnMut(Progress<'_>) + Send),
) -> Result<SyncReport, SyncError> {
    let mut done = SyncReport::default();
    match sync_runs(local, fleet, archive, recordings_dir, on, &mut done).await {
        Ok(()) => Ok(done),
        Err(what) => Err(SyncError { what, done }),
    }
}

async fn sync_runs(
    local: &Store,
    fleet: &Store,
    archive: &Path,
    recordings_dir: &Path,
    on: &mut (dyn FnMut(Progress<'_>) + Send),
    done: &mut SyncReport,
) -> Result<(), String> {
    let station = local.station_id().to_owned();
    check_station(&station, fleet)?;
    // The fleet database keeps where the files are: a path that means the same from anywhere.
    let archive =
        &std::path::absolute(archive).map_err(|e| format!("the archive {}: {e}", archive.display()))?;
    let mut runs = local.runs().await.map_err(field_db)?;
    runs.retain(|r| matches!(r.state, RunState::Completed | RunState::Aborted) && r.ended_at_ms.is_some());
    runs.sort_by_key(|r| r.id);
    let dir = archive.join(&station);
    for run in runs {
        if let Some(there) = fleet.run(run.id).await.map_err(|e| format!("the fleet database: {e}"))? {
            // The same run, or another that took its number: never passed over unseen.
            if there.started_at_ms != run.started_at_ms {
                return Err(format!(
                    "run {} in the fleet database is another run (started at {} ms; this one at {} ms): a \
                     station database made anew, or two stations with one id",
                    run.id, there.started_at_ms, run.started_at_ms
                ));
            }
            done.runs_present += 1;
            continue;
        }
        // The files first: a run's rows in the fleet database mean its files are archived.
        let Some(archived) = archive_run(local, &run, recordings_dir, &dir, on, done).await? else {
            continue;
        };
        let rows = copy::run_rows(local, fleet, &run, &archived).await?;
        done.runs_copied += 1;
        done.rows_copied += rows;
        on(Progress::RunCopied { run_id: run.id });
    }
    Ok(())
}

fn field_db(e: StoreError) -> String {
    format!("the field database: {e}")
}

/// The runs' station id names a directory of the archive (nothing but the rule's characters)
/// and is the fleet store's; the default id, which every station without one shares, is
/// refused.
fn check_station(station: &str, fleet: &Store) -> Result<(), String> {
    crate::ids::check_station_id(station).map_err(|e| format!("the field database's runs: {e}"))?;
    if fleet.station_id() != station {
        return Err(format!("the fleet store is {}'s, the runs are {station}'s", fleet.station_id()));
    }
    if station == super::DEFAULT_STATION {
        return Err(format!(
            "the runs carry the default station id `{station}`, which every station without one shares: give this \
             station its own --station-id (station_id in its configuration) and start it once, then sync"
        ));
    }
    Ok(())
}

/// A recording as archived: its row, where it went, and its state there (`damaged` if it
/// failed its check).
pub(super) type Archived = (super::RecordingRow, PathBuf, crate::ids::RecordingState);

/// A run's recordings into the archive, each checked first: none (the run passed over for
/// now, said in `done`) when one is another station's, still open, or not a file sync reads.
async fn archive_run(
    local: &Store,
    run: &super::RunRow,
    recordings_dir: &Path,
    dir: &Path,
    on: &mut (dyn FnMut(Progress<'_>) + Send),
    done: &mut SyncReport,
) -> Result<Option<Vec<Archived>>, String> {
    let recordings = local.recordings(run.id).await.map_err(field_db)?;
    let others: i64 =
        sqlx::query_scalar("SELECT COUNT(*) FROM recordings WHERE run_id = $1 AND station_id <> $2")
            .bind(run.id)
            .bind(local.station_id())
            .fetch_one(&local.pool)
            .await
            .map_err(|e| field_db(e.into()))?;
    if others > 0 {
        done.skipped.push(format!("run {}: {others} of its recording rows are another station's", run.id));
        return Ok(None);
    }
    if recordings.iter().any(|r| r.state == crate::ids::RecordingState::Open) {
        // Its recording is being finished (the run has just ended): the next sync takes it.
        done.runs_deferred += 1;
        return Ok(None);
    }
    // Only regular files directly in the station's recordings folder are read (never a
    // symbolic link, nor a path the database names elsewhere), each checked whole (its
    // summary, its CRCs, its messages against the row) before it is copied.
    let mut opened = Vec::new();
    for rec in &recordings {
        match open_recording(recordings_dir, &rec.path) {
            Ok(f) => opened.push(f),
            Err(why) => {
                done.skipped.push(format!("run {}: its recording {why}", run.id));
                return Ok(None);
            }
        }
    }
    let mut archived = Vec::new();
    for (rec, (src, file)) in recordings.into_iter().zip(opened) {
        let name = src.file_name().ok_or_else(|| format!("recording {} has no file name", rec.path))?;
        let mut dest = dir.join(name);
        let bytes = read_whole(file).await.map_err(|e| format!("reading {}: {e}", src.display()))?;
        // (A reader that panics on a hostile file is a damaged file, not a dead sync.)
        let verdict = std::panic::catch_unwind(|| verify(&bytes, rec.messages))
            .unwrap_or_else(|_| Err("it cannot be read (the reader failed on it)".into()));
        let mut state = rec.state;
        if let Err(why) = &verdict {
            let mut d = dest.into_os_string();
            d.push(".damaged");
            dest = PathBuf::from(d);
            state = crate::ids::RecordingState::Damaged;
            done.damaged.push(format!("run {}: {}: {why}", run.id, src.display()));
        }
        let (copied, n) = archive_bytes(bytes, &dest)
            .await
            .map_err(|e| format!("archiving {} to {}: {e}", src.display(), dest.display()))?;
        if copied {
            done.files_copied += 1;
            done.bytes_copied += n;
        } else {
            done.files_present += 1;
        }
        on(Progress::FileArchived { run_id: run.id, path: &dest });
        archived.push((rec, dest, state));
    }
    Ok(Some(archived))
}

/// Rows with their ids, for copies that keep them (a row copied twice is one row).
async fn id_rows<T: for<'r> sqlx::FromRow<'r, sqlx::any::AnyRow>>(
    local: &Store,
    sql: &'static str,
    a: i64,
    b: Option<i64>,
) -> Result<Vec<(i64, T)>, String> {
    let q = sqlx::query(sql).bind(local.station_id()).bind(a);
    let q = match b {
        Some(b) => q.bind(b),
        None => q,
    };
    let rows = q.fetch_all(&local.pool).await.map_err(|e| format!("the field database: {e}"))?;
    rows.iter()
        .map(|r| Ok((r.try_get::<i64, _>("id")?, T::from_row(r)?)))
        .collect::<Result<_, sqlx::Error>>()
        .map_err(|e| format!("the field database: {e}"))
}

#[cfg(test)]
mod tests;
