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

use super::{AuditRow, Backend, EventRow, Store, StoreError, insert_audit, insert_event, upsert_summary};
use crate::ids::{RunId, RunState};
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
    // The id names a directory of the archive: nothing but the rule's characters.
    crate::ids::check_station_id(&station).map_err(|e| format!("the field database's runs: {e}"))?;
    if fleet.station_id() != station {
        return Err(format!("the fleet store is {}'s, the runs are {station}'s", fleet.station_id()));
    }
    if station == super::DEFAULT_STATION {
        return Err(format!(
            "the runs carry the default station id `{station}`, which every station without one shares: give this \
             station its own --station-id (station_id in its configuration) and start it once, then sync"
        ));
    }
    // The fleet database keeps where the files are: a path that means the same from anywhere.
    let archive =
        &std::path::absolute(archive).map_err(|e| format!("the archive {}: {e}", archive.display()))?;
    let db = |e: StoreError| format!("the field database: {e}");
    let mut runs = local.runs().await.map_err(db)?;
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
        let recordings = local.recordings(run.id).await.map_err(db)?;
        let others: i64 =
            sqlx::query_scalar("SELECT COUNT(*) FROM recordings WHERE run_id = $1 AND station_id <> $2")
                .bind(run.id)
                .bind(&station)
                .fetch_one(&local.pool)
                .await
                .map_err(|e| db(e.into()))?;
        if others > 0 {
            done.skipped
                .push(format!("run {}: {others} of its recording rows are another station's", run.id));
            continue;
        }
        if recordings.iter().any(|r| r.state == crate::ids::RecordingState::Open) {
            // Its recording is being finished (the run has just ended): the next sync takes it.
            done.runs_deferred += 1;
            continue;
        }
        // Only regular files directly in the station's recordings folder are read (never a
        // symbolic link, nor a path the database names elsewhere), each checked whole (its
        // summary, its CRCs, its messages against the row) before it is copied.
        let mut opened = Vec::new();
        let mut refused = None;
        for rec in &recordings {
            match open_recording(recordings_dir, &rec.path) {
                Ok(f) => opened.push(f),
                Err(why) => {
                    refused = Some(format!("run {}: its recording {why}", run.id));
                    break;
                }
            }
        }
        if let Some(why) = refused {
            done.skipped.push(why);
            continue;
        }
        let mut archived = Vec::new();
        for (rec, (src, file)) in recordings.iter().zip(opened) {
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
        // The rows, all or none.
        let fleet_err = |e: sqlx::Error| format!("the fleet database: {e}");
        let mut rows = 0u64;
        let mission = match run.mission_id {
            Some(m) => local.mission(m).await.map_err(db)?,
            None => None,
        };
        let pipeline = match mission.as_ref().and_then(|m| m.pipeline_id) {
            Some(p) => local.pipeline(p).await.map_err(db)?,
            None => None,
        };
        let events = id_rows::<EventRow>(
            local,
            "SELECT id, run_id, at_ms, source, kind, phase, severity, reason FROM events \
             WHERE station_id = $1 AND run_id = $2 ORDER BY id",
            run.id.0,
            None,
        )
        .await?;
        // The commands given while it ran (the audit log has no run: by time).
        let audit = id_rows::<AuditRow>(
            local,
            "SELECT id, at_ms, who, action, detail, result FROM audit \
             WHERE station_id = $1 AND at_ms >= $2 AND at_ms <= $3 ORDER BY id",
            run.started_at_ms,
            run.ended_at_ms,
        )
        .await?;
        let history = local.history(run.id).await.map_err(db)?;
        let mut tx = fleet.pool.begin().await.map_err(fleet_err)?;
        if let Some(p) = &pipeline {
            sqlx::query(
                "INSERT INTO pipelines (station_id, id, name, profile_toml, created_at_ms) VALUES ($1, $2, $3, $4, $5) \
                 ON CONFLICT (station_id, id) DO NOTHING",
            )
            .bind(&station)
            .bind(p.id)
            .bind(&p.name)
            .bind(&p.profile_toml)
            .bind(p.created_at_ms)
            .execute(&mut *tx)
            .await
            .map_err(fleet_err)?;
            rows += 1;
        }
        if let Some(m) = &mission {
            sqlx::query(
                "INSERT INTO missions (station_id, id, name, pipeline_id, steps_json, created_at_ms) \
                 VALUES ($1, $2, $3, $4, $5, $6) ON CONFLICT (station_id, id) DO NOTHING",
            )
            .bind(&station)
            .bind(m.id)
            .bind(&m.name)
            .bind(m.pipeline_id)
            .bind(&m.steps_json)
            .bind(m.created_at_ms)
            .execute(&mut *tx)
            .await
            .map_err(fleet_err)?;
            rows += 1;
        }
        sqlx::query(
            "INSERT INTO runs (station_id, id, mission_id, state, started_at_ms, ended_at_ms, updated_at_ms, checkpoint_json) \
             VALUES ($1, $2, $3, $4, $5, $6, $6, $7)",
        )
        .bind(&station)
        .bind(run.id)
        .bind(mission.as_ref().map(|m| m.id))
        .bind(run.state)
        .bind(run.started_at_ms)
        .bind(run.ended_at_ms)
        .bind(&run.checkpoint_json)
        .execute(&mut *tx)
        .await
        .map_err(fleet_err)?;
        rows += 1;
        for (id, e) in &events {
            insert_event(&mut tx, &station, Some(*id), e).await.map_err(fleet_err)?;
        }
        for (id, a) in &audit {
            insert_audit(&mut tx, &station, Some(*id), a).await.map_err(fleet_err)?;
        }
        for s in &history {
            upsert_summary(&mut tx, &station, s).await.map_err(fleet_err)?;
        }
        rows += (events.len() + audit.len() + history.len()) as u64;
        for (rec, dest, state) in &archived {
            sqlx::query(
                "INSERT INTO recordings (station_id, id, run_id, path, started_at_ms, ended_at_ms, bytes, state, \
                 messages, lost_messages) VALUES ($1, $2, $3, $4, $5, $6, $7, $8, $9, $10) \
                 ON CONFLICT (station_id, id) DO NOTHING",
            )
            .bind(&station)
            .bind(rec.id)
            .bind(rec.run_id)
            .bind(dest.to_string_lossy().into_owned())
            .bind(rec.started_at_ms)
            .bind(rec.ended_at_ms)
            .bind(rec.bytes)
            .bind(*state)
            .bind(rec.messages)
            .bind(rec.lost_messages)
            .execute(&mut *tx)
            .await
            .map_err(fleet_err)?;
            rows += 1;
        }
        if fleet.backend == Backend::Postgres {
            // Ids were copied: a row the fleet database makes itself must not take one.
            for t in ["pipelines", "missions", "events", "audit", "recordings"] {
                // (`t` is one of the names above.)
                sqlx::query(sqlx::AssertSqlSafe(format!(
                    "SELECT setval(pg_get_serial_sequence('{t}', 'id'), GREATEST((SELECT MAX(id) FROM {t}), 1))"
                )))
                .execute(&mut *tx)
                .await
                .map_err(fleet_err)?;
            }
        }
        tx.commit().await.map_err(fleet_err)?;
        done.runs_copied += 1;
        done.rows_copied += rows;
        on(Progress::RunCopied { run_id: run.id });
    }
    Ok(())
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

/// A recording the database names, as sync may read it: the file of that name directly in
/// `recordings_dir`, a regular file, opened without following a symbolic link. A stored path
/// that names another folder (one that exists), or climbs with `..`, is refused, as is a link
/// or anything but a regular file: the message names the file and why.
fn open_recording(recordings_dir: &Path, stored: &str) -> Result<(PathBuf, std::fs::File), String> {
    use std::os::unix::fs::OpenOptionsExt;
    let path = Path::new(stored);
    if path.components().any(|c| matches!(c, std::path::Component::ParentDir)) {
        return Err(format!("{stored} climbs out of its folder (`..`); not archived"));
    }
    let name = path.file_name().ok_or_else(|| format!("{stored} has no file name; not archived"))?;
    // The recordings folder itself, not a link to another (which would make any file there
    // the station's).
    if std::fs::symlink_metadata(recordings_dir).is_ok_and(|m| m.file_type().is_symlink()) {
        return Err(format!(
            "{stored}: the recordings folder {} is a symbolic link; not archived",
            recordings_dir.display()
        ));
    }
    let dir = std::fs::canonicalize(recordings_dir)
        .map_err(|e| format!("{stored}: the recordings folder {}: {e}", recordings_dir.display()))?;
    if path.is_absolute()
        && let Some(parent) = path.parent()
        && let Ok(parent) = std::fs::canonicalize(parent)
        && parent != dir
    {
        return Err(format!(
            "{stored} is outside the recordings folder {}; not archived",
            recordings_dir.display()
        ));
    }
    let src = dir.join(name);
    let file = match std::fs::OpenOptions::new().read(true).custom_flags(libc::O_NOFOLLOW).open(&src) {
        Ok(f) => f,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Err(format!("{stored} is missing")),
        Err(e) if e.raw_os_error() == Some(libc::ELOOP) => {
            return Err(format!("{} is a symbolic link; not archived", src.display()));
        }
        Err(e) => return Err(format!("{}: {e}", src.display())),
    };
    let meta = file.metadata().map_err(|e| format!("{}: {e}", src.display()))?;
    if !meta.is_file() {
        return Err(format!("{} is not a regular file; not archived", src.display()));
    }
    // A recording the station wrote has one name; another name is another file's.
    if std::os::unix::fs::MetadataExt::nlink(&meta) > 1 {
        return Err(format!("{} has other hard links; not archived", src.display()));
    }
    Ok((src, file))
}

async fn read_whole(mut file: std::fs::File) -> std::io::Result<Vec<u8>> {
    tokio::task::spawn_blocking(move || {
        let mut bytes = Vec::new();
        std::io::Read::read_to_end(&mut file, &mut bytes)?;
        Ok(bytes)
    })
    .await
    .map_err(std::io::Error::other)?
}

/// A chunk unpacks to at most this many times its packed size (zstd on telemetry does some
/// 10) ...
const MAX_CHUNK_RATIO: u64 = 1000;
/// ... and at most this (the recorder's chunks are a few MiB).
const MAX_CHUNK_BYTES: u64 = 1 << 30;

/// A recording checked whole: its summary read, every chunk's CRC, every message decoded, and
/// their count against the summary's and the row's (`expected`). Returns the count.
pub fn verify(bytes: &[u8], expected: Option<i64>) -> Result<u64, String> {
    // First the records as they lie, nothing unpacked: a chunk that claims more than it can
    // hold (a flipped bit in its header) would have the reader ask for terabytes, which ends
    // the process rather than failing.
    for (i, r) in
        mcap::read::LinearReader::new(bytes).map_err(|e| format!("it cannot be read ({e})"))?.enumerate()
    {
        if let mcap::records::Record::Chunk { header, data } =
            r.map_err(|e| format!("record {} cannot be read ({e})", i + 1))?
        {
            let most = (data.len() as u64).saturating_mul(MAX_CHUNK_RATIO).clamp(1 << 20, MAX_CHUNK_BYTES);
            if header.compressed_size != data.len() as u64 || header.uncompressed_size > most {
                return Err(format!(
                    "record {}: a chunk of {} bytes that says it unpacks to {} (at most {most})",
                    i + 1,
                    data.len(),
                    header.uncompressed_size
                ));
            }
        }
    }
    let summary = mcap::Summary::read(bytes)
        .map_err(|e| format!("its summary cannot be read ({e})"))?
        .ok_or("it has no summary (never finished)")?;
    let n = count_messages(bytes)?;
    if let Some(stats) = &summary.stats
        && stats.message_count != n
    {
        return Err(format!("it holds {n} messages; its summary says {}", stats.message_count));
    }
    // The index as a reader that seeks uses it: each chunk where its index says, its messages
    // within the chunk's times and as many as its message index lists; together, all of them.
    let mut indexed = 0u64;
    let within = |at: u64, len: u64| at.checked_add(len).is_some_and(|end| end <= bytes.len() as u64);
    for (i, idx) in summary.chunk_indexes.iter().enumerate() {
        let what = |e: mcap::McapError| format!("chunk {} (of its index) cannot be read ({e})", i + 1);
        if !within(idx.chunk_start_offset, idx.chunk_length)
            || idx.message_index_offsets.values().any(|o| !within(*o, idx.message_index_length))
        {
            return Err(format!("chunk {}: its index points outside the file", i + 1));
        }
        let mut in_chunk = 0u64;
        for m in summary.stream_chunk(bytes, idx).map_err(what)? {
            let m = m.map_err(what)?;
            if m.log_time < idx.message_start_time || m.log_time > idx.message_end_time {
                return Err(format!(
                    "chunk {}: a message at {} ns outside its index's times",
                    i + 1,
                    m.log_time
                ));
            }
            in_chunk += 1;
        }
        if !idx.message_index_offsets.is_empty() {
            let listed: usize =
                summary.read_message_indexes(bytes, idx).map_err(what)?.values().map(Vec::len).sum();
            if listed as u64 != in_chunk {
                return Err(format!(
                    "chunk {}: its message index lists {listed} of its {in_chunk} messages",
                    i + 1
                ));
            }
        }
        indexed += in_chunk;
    }
    if !summary.chunk_indexes.is_empty() && indexed != n {
        return Err(format!("its chunk index reaches {indexed} of its {n} messages"));
    }
    check_data_crc(bytes)?;
    if let Some(e) = expected
        && u64::try_from(e).ok() != Some(n)
    {
        return Err(format!("it holds {n} messages; the station recorded {e}"));
    }
    Ok(n)
}

/// Every record read in order, chunks unpacked, with every CRC the file carries checked (each
/// chunk's, the data section's, the summary's) and no record longer than the file allowed (a
/// garbled length would otherwise have the reader ask for terabytes); the messages counted.
fn count_messages(bytes: &[u8]) -> Result<u64, String> {
    use mcap::sans_io::{LinearReadEvent, LinearReader, LinearReaderOptions};
    let opts = LinearReaderOptions::default()
        .with_validate_chunk_crcs(true)
        .with_validate_data_section_crc(true)
        .with_validate_summary_section_crc(true)
        .with_record_length_limit(bytes.len().max(16 << 20));
    let mut reader = LinearReader::new_with_options(opts);
    let (mut fed, mut n, mut records) = (0usize, 0u64, 0u64);
    while let Some(event) = reader.next_event() {
        let need = match event.map_err(|e| format!("record {} cannot be read ({e})", records + 1))? {
            LinearReadEvent::ReadRequest(need) => need,
            LinearReadEvent::Record { opcode, .. } => {
                records += 1;
                if opcode == mcap::records::op::MESSAGE {
                    n += 1;
                }
                continue;
            }
        };
        let take = need.min(bytes.len() - fed);
        if take == 0 {
            return Err(format!("it ends inside record {}", records + 1));
        }
        reader.insert(take).copy_from_slice(&bytes[fed..fed + take]);
        reader.notify_read(take);
        fed += take;
    }
    Ok(n)
}

/// The data section's CRC (in its DataEnd record, just before the summary) against the bytes,
/// when the writer recorded one.
fn check_data_crc(bytes: &[u8]) -> Result<(), String> {
    // The footer: opcode, length, summary start, summary offset start, summary CRC; then magic.
    const FOOTER: usize = 1 + 8 + 8 + 8 + 4;
    let n = bytes.len();
    if n < FOOTER + 8 {
        return Err("it is too short for a footer".into());
    }
    let footer = &bytes[n - 8 - FOOTER..n - 8];
    let summary_start = u64::from_le_bytes(footer[9..17].try_into().expect("8 bytes")) as usize;
    if summary_start == 0 {
        return Ok(());
    }
    // DataEnd: opcode 0x0F, length 4, the CRC.
    let Some(at) = summary_start.checked_sub(1 + 8 + 4) else {
        return Err("its footer's summary offset is wrong".into());
    };
    if bytes.get(at) != Some(&0x0F) {
        return Err("its footer's summary offset does not follow the data's end".into());
    }
    let Some(data_end) = bytes.get(at..at + 13) else {
        return Err("its footer's summary offset is wrong".into());
    };
    let crc = u32::from_le_bytes(data_end[9..13].try_into().expect("4 bytes"));
    if crc != 0 && crc32fast::hash(&bytes[..at]) != crc {
        return Err("its data section's CRC does not match".into());
    }
    Ok(())
}

/// Write `bytes` to `dest` whole (a `.part` file, synced, renamed); `(false, 0)` when `dest`
/// is already there with the same contents.
async fn archive_bytes(bytes: Vec<u8>, dest: &Path) -> std::io::Result<(bool, u64)> {
    let dest = dest.to_owned();
    tokio::task::spawn_blocking(move || {
        let len = bytes.len() as u64;
        if std::fs::symlink_metadata(&dest).is_ok_and(|m| m.is_file() && m.len() == len)
            && same_contents(&bytes, &dest)?
        {
            return Ok((false, 0));
        }
        use std::os::unix::fs::OpenOptionsExt;
        let parent = dest.parent().expect("an archive directory");
        std::fs::create_dir_all(parent)?;
        // The station's folder in the archive is a folder, not a link to elsewhere.
        if std::fs::symlink_metadata(parent)?.file_type().is_symlink() {
            return Err(std::io::Error::other(format!(
                "{} is a symbolic link; nothing written",
                parent.display()
            )));
        }
        let mut part = dest.clone().into_os_string();
        part.push(".part");
        let part = PathBuf::from(part);
        // A `.part` left behind (or a link planted there) is removed, not written through.
        match std::fs::remove_file(&part) {
            Ok(()) => {}
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => {}
            Err(e) => return Err(e),
        }
        let mut f = std::fs::OpenOptions::new()
            .write(true)
            .create_new(true)
            .mode(0o640)
            .custom_flags(libc::O_NOFOLLOW)
            .open(&part)?;
        std::io::Write::write_all(&mut f, &bytes)?;
        f.sync_all()?;
        drop(f);
        std::fs::rename(&part, &dest)?;
        // The rename itself, on the directory.
        std::fs::File::open(parent)?.sync_all()?;
        Ok((true, len))
    })
    .await
    .map_err(std::io::Error::other)?
}

fn same_contents(a: &[u8], b: &Path) -> std::io::Result<bool> {
    use sha2::Digest;
    let mut h = sha2::Sha256::new();
    std::io::copy(&mut std::fs::File::open(b)?, &mut h)?;
    Ok(sha2::Sha256::digest(a).to_vec() == h.finalize().to_vec())
}

#[cfg(test)]
mod tests {
    /// A small finished recording: two channels, messages over several chunks.
    fn recording() -> (Vec<u8>, u64) {
        let mut out = std::io::Cursor::new(Vec::new());
        let mut w = mcap::WriteOptions::new()
            .compression(Some(mcap::Compression::Zstd))
            .chunk_size(Some(512))
            .create(&mut out)
            .unwrap();
        let schema = w.add_schema("t", "jsonschema", br#"{"type":"object"}"#).unwrap();
        let a = w.add_channel(schema, "/a", "json", &Default::default()).unwrap();
        let b = w.add_channel(schema, "/b", "json", &Default::default()).unwrap();
        let mut n = 0;
        for i in 0..60u64 {
            for ch in [a, b] {
                let header = mcap::records::MessageHeader {
                    channel_id: ch,
                    sequence: i as u32,
                    log_time: i * 1000,
                    publish_time: i * 1000,
                };
                w.write_to_known_channel(&header, format!("{{\"i\":{i}}}").as_bytes()).unwrap();
                n += 1;
            }
        }
        w.finish().unwrap();
        drop(w);
        (out.into_inner(), n)
    }

    #[test]
    fn a_whole_recording_passes_and_its_count_is_checked() {
        let (bytes, n) = recording();
        assert_eq!(super::verify(&bytes, Some(n as i64)), Ok(n));
        assert!(super::verify(&bytes, Some(n as i64 - 1)).unwrap_err().contains("the station recorded"));
    }

    /// Found in the suite: a flipped bit in a chunk's header made the reader ask for 2^48
    /// bytes, which ends the process (no panic to catch). Every single flipped byte of a
    /// recording is an answer here, never an abort, and most are refused.
    #[test]
    fn every_flipped_byte_is_an_answer_never_an_abort() {
        let (bytes, n) = recording();
        let mut refused = 0;
        for at in 0..bytes.len() {
            let mut b = bytes.clone();
            b[at] ^= 0xff;
            let r = std::panic::catch_unwind(|| super::verify(&b, Some(n as i64)));
            match r {
                Ok(Err(_)) | Err(_) => refused += 1,
                Ok(Ok(_)) => {}
            }
        }
        eprintln!("{refused} of {} flipped bytes refused", bytes.len());
        assert!(refused * 10 >= bytes.len() * 9, "{refused} of {}", bytes.len());
    }
}
