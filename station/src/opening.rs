//! The records at the start: the database opened (with a shared one, the lease on the station
//! id taken and kept), the runs a dead station left marked interrupted, their recordings
//! repaired, the next run's id, the recorder started.
//!
//! A shared database that does not answer at the start does not stop the station: it starts
//! and drives on its spool (DATA_DIR/spool.db), its writes held and the `database` alarm
//! raised at once, the next run numbered from what the data directory knows
//! ([`store::last_run`]); the lease is taken, and the spool written in order, once the
//! database answers.

use crate::{Config, control, control_task, ids, recorder, store};
use anyhow::Context;
use clock::Clock;
use domain::profile::Profile;
use std::time::Duration;
use tokio_util::sync::CancellationToken;
use tokio_util::task::TaskTracker;

/// A lease not renewed for this long is free for another station, ms.
const LEASE_TTL_MS: i64 = 30_000;
/// The lease is renewed (or, while it is not this station's, tried) this often.
const LEASE_RENEW: Duration = Duration::from_secs(5);

fn now_ms() -> i64 {
    std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map_or(0, |d| d.as_millis() as i64)
}

/// Open the records (see the module's text). `planned` is the planned profile, stored as a
/// pipeline once the database takes writes (at once when it answers at the start).
pub(crate) async fn open_records(
    config: &Config,
    planned: &Profile,
    clock: Clock,
    tracker: &TaskTracker,
    shutdown: &CancellationToken,
) -> anyhow::Result<(control_task::Recording, Option<ids::PipelineId>)> {
    let (store, writer) = open_store(config).await?;
    let (timeline, ahead_ms) = timeline_after_the_records(&store, clock).await;
    let epoch_ms = timeline.epoch_ms;
    let offline = config.database_url.is_some() && !store.reached();
    // (What the data directory and the spool know of this station's runs.)
    let known = store::last_run::last(&config.data_dir).max(store.spool_last_run());
    let offline_next = if offline { Some(numbered_alone(config, known)?) } else { None };
    let taken = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    let holder = match config.database_url {
        None => None,
        Some(_) => {
            let lease = Lease {
                holder: lease_holder(&config.data_dir),
                taken: taken.clone(),
                data_dir: config.data_dir.clone(),
            };
            let holder = lease.holder.clone();
            match offline_next {
                Some(below) => start_on_the_spool(&store, &config.data_dir, below, epoch_ms).await,
                None => take_the_lease(&store, &lease).await?,
            }
            let pending = offline.then(|| Pending { planned: planned.clone(), epoch_ms });
            keep_lease(&store, lease, pending, tracker, shutdown);
            Some(holder)
        }
    };
    // The lease is given back once the last record is written (the writer ends after the
    // control task's final records), not before.
    let (pool, id) = (store.pool.clone(), store.station_id().to_owned());
    tracker.spawn(async move {
        let _ = writer.await;
        if let Some(h) = holder
            && taken.load(std::sync::atomic::Ordering::SeqCst)
            && let Err(e) = store::release_lease_on(&pool, &id, &h).await
        {
            tracing::warn!("the lease on station id {id} not given back: {e}");
        }
    });
    let dir = config.data_dir.join("recordings");
    std::fs::create_dir_all(&dir).with_context(|| format!("creating {}", dir.display()))?;
    let (next_run, resumed, pipeline) = match offline_next {
        Some(next) => {
            tracing::warn!(
                "starting without the database: the next run is run {next}; the runs a dead station left \
                 are marked interrupted once the database takes the spool; their recordings are repaired, \
                 and a stopped run offered for resuming, at the next start that reaches it"
            );
            (next, None, None)
        }
        None => {
            note_time_away(&store, epoch_ms, ahead_ms.is_some()).await?;
            let resumed = recover(&store, epoch_ms).await?;
            // (A shared database may not yet hold runs still in the spool; the station's own
            // file is the whole truth.)
            let mut next = store.next_run_id().await?;
            if config.database_url.is_some() {
                next = next.max(known.map_or(ids::RunId(1), |r| ids::RunId(r.0 + 1)));
            }
            store::last_run::note(&config.data_dir, ids::RunId(next.0 - 1));
            (next, resumed, Some(seed_pipeline(&store, planned, epoch_ms).await?))
        }
    };
    Ok((recording(config, store, dir, timeline, next_run, resumed).await, pipeline))
}

/// The records' handles for the control task: the recorder started, a run to resume with
/// what it carries.
async fn recording(
    config: &Config,
    store: store::Store,
    dir: std::path::PathBuf,
    timeline: ids::Timeline,
    next_run: ids::RunId,
    resumed: Option<(ids::RunId, control::mission::Checkpoint)>,
) -> control_task::Recording {
    let carried = carried(&store, resumed.as_ref().map(|r| r.0)).await;
    control_task::Recording {
        store,
        recorder: recorder::Recorder::start(recorder::RecorderConfig {
            rotate_bytes: config.recording_rotate_bytes,
            ..Default::default()
        }),
        dir,
        timeline,
        next_run,
        resumed,
        carried,
        jet: config.jet.head().unwrap_or_default(), // checked at the start
        live: None,
    }
}

/// What a run to resume brings with it: its pipeline's profile, the coverage it stored. What
/// cannot be read is said, and the run resumes without it.
async fn carried(store: &store::Store, id: Option<ids::RunId>) -> control_task::Carried {
    let Some(id) = id else { return control_task::Carried::default() };
    let profile = async {
        let mission = store.run(id).await.ok()??.mission_id?;
        let pipeline = store.mission(mission).await.ok()??.pipeline_id?;
        let text = store.pipeline(pipeline).await.ok()??.profile_toml;
        toml::from_str::<Profile>(&text)
            .map_err(|e| tracing::error!("run {id}: its pipeline's profile cannot be read: {e}"))
            .ok()
    };
    let profile = profile.await;
    let coverage = store.coverage_rows(id).await.unwrap_or_else(|e| {
        tracing::error!("run {id}: its coverage cannot be read ({e}); it goes on from nothing");
        Vec::new()
    });
    control_task::Carried { profile, coverage }
}

/// Without the database, the next run's id from what the data directory knows (the runs of
/// this station are numbered by it alone while it holds the lease); a directory that knows
/// nothing (a first start, or another directory) is refused.
fn numbered_alone(config: &Config, known: Option<ids::RunId>) -> anyhow::Result<ids::RunId> {
    match known {
        Some(r) => Ok(ids::RunId(r.0 + 1)),
        None => anyhow::bail!(
            "--database-url: the database is unreachable, and data directory {} has no record of station \
             {}'s runs (a first start, or another directory): a station starts without its shared database \
             only where it has run with it",
            config.data_dir.display(),
            config.station_id
        ),
    }
}

/// The station's own SQLite file, or the shared database of `--database-url` with its spool.
async fn open_store(config: &Config) -> anyhow::Result<(store::Store, tokio::task::JoinHandle<()>)> {
    Ok(match &config.database_url {
        None => {
            let db = config.data_dir.join("station.db");
            store::Store::open_sqlite(&db, &config.station_id)
                .await
                .with_context(|| format!("opening the database {}", db.display()))?
        }
        Some(url) => {
            store::Store::connect_spooled(url, &config.station_id, Some(&config.data_dir.join("spool.db")))
                .await
                // (The URL may hold a password: not in the message.)
                .context("opening the database of --database-url")?
        }
    })
}

/// The shared database unreachable at the start: the writes held (they go to the spool, the
/// alarm says so at once), the runs numbered from `below` noted as numbered alone, and
/// recovery's marking spooled in order after what an earlier start spooled.
async fn start_on_the_spool(
    store: &store::Store,
    data_dir: &std::path::Path,
    below: ids::RunId,
    epoch_ms: i64,
) {
    store::last_run::note_alone(data_dir, below);
    store.hold_writes(Some(format!(
        "the database of --database-url has been unreachable since the start: records wait in the spool {} and \
         are written when it answers",
        data_dir.join("spool.db").display()
    )));
    store.record(store::Record::RunsInterrupted { below, at_ms: epoch_ms });
    store.start_writing(Duration::ZERO).await;
}

/// The shared database answers at the start: the lease taken (refused, naming the holder,
/// while another live station has the id), then the spool of an earlier outage written
/// before anything is read, unless the database holds runs this station numbered alone.
async fn take_the_lease(store: &store::Store, lease: &Lease) -> anyhow::Result<()> {
    store.take_lease(&lease.holder, now_ms(), LEASE_TTL_MS).await?;
    lease.taken.store(true, std::sync::atomic::Ordering::SeqCst);
    tracing::info!("lease on station id {} taken ({})", store.station_id(), lease.holder);
    if let Some(why) = alone_runs_known(store, &lease.data_dir).await? {
        tracing::error!("{why}");
        store.hold_writes(Some(why));
        store.start_writing(Duration::ZERO).await;
    } else if !store.start_writing(Duration::from_secs(60)).await {
        tracing::warn!("the spool is not yet written to the database; starting with it still waiting");
    }
    Ok(())
}

/// The records' time never goes back across a restart: a sped-up simulation's clock ran ahead
/// of the wall clock (or the wall clock was stepped back), so this start's records begin just
/// after the last ones, and a run's start stays before its end. The last record's time when
/// it was ahead.
async fn timeline_after_the_records(store: &store::Store, clock: Clock) -> (ids::Timeline, Option<i64>) {
    let mut timeline = ids::Timeline::starting_now(clock);
    let ahead_ms = match store.reached() {
        true => store.last_heard_ms().await.ok().flatten().filter(|last| *last >= timeline.epoch_ms),
        false => None,
    };
    if let Some(last) = ahead_ms {
        tracing::warn!(
            "the records end {:.1} s after the wall clock's now (a sped-up clock, or one stepped back): \
             this start's records continue from just after them",
            (last - timeline.epoch_ms) as f64 / 1e3
        );
        timeline.epoch_ms = last + 1000;
    }
    (timeline, ahead_ms)
}

/// Mark the runs a dead station left as interrupted and repair their recordings; the run to
/// resume, with its checkpoint, if there is one.
/// The event log says how long the station may have been away: from its last record before
/// this start (an event, an audit row, a run's 1 Hz summary; outside a run the last record can
/// be well before the station died, so this is the most it was away) to this start.
async fn note_time_away(store: &store::Store, epoch_ms: i64, ahead: bool) -> anyhow::Result<()> {
    let Some(last) = store.last_heard_ms().await? else { return Ok(()) };
    let away_s = (epoch_ms - last) as f64 / 1e3;
    let at = |ms: i64| {
        let t = std::time::UNIX_EPOCH + std::time::Duration::from_millis(ms.max(0) as u64);
        humantime::format_rfc3339_seconds(t).to_string()
    };
    let reason = if ahead {
        format!(
            "the station started again; its last record before was at {} on the records' clock, which ran \
             ahead of the wall clock (a sped-up simulation, or a clock stepped back): this start's records \
             continue from {}, and how long it was not running is not known",
            at(last),
            at(epoch_ms)
        )
    } else {
        format!(
            "the station started at {}; its last record before was at {} ({away_s:.1} s earlier): it was \
             not running for at most that long, and nothing was recorded meanwhile",
            at(epoch_ms),
            at(last)
        )
    };
    tracing::warn!("{reason}");
    store.record(store::Record::Event(store::EventRow {
        run_id: None,
        at_ms: epoch_ms,
        source: "station".into(),
        kind: "station_restarted".into(),
        phase: "info".into(),
        severity: "warning".into(),
        reason,
    }));
    Ok(())
}

async fn recover(
    store: &store::Store,
    epoch_ms: i64,
) -> anyhow::Result<Option<(ids::RunId, control::mission::Checkpoint)>> {
    let interrupted = store.recover(epoch_ms).await?;
    for r in &interrupted {
        if r.state == ids::RunState::Stopped {
            tracing::info!("run {} was stopped with the station; its mission comes back paused", r.id);
        } else {
            tracing::warn!("run {} was left unfinished by a station that died; marked interrupted", r.id);
        }
    }
    for rec in store.open_recordings().await? {
        let path = std::path::PathBuf::from(&rec.path);
        let p2 = path.clone();
        match tokio::task::spawn_blocking(move || recorder::repair(&p2)).await? {
            Ok(n) => {
                let bytes = std::fs::metadata(&path).map(|m| m.len() as i64).unwrap_or(0);
                tracing::info!("repaired {} ({n} messages)", path.display());
                store.record(store::Record::RecordingClosed {
                    path: rec.path.clone(),
                    at_ms: epoch_ms,
                    bytes,
                    state: ids::RecordingState::Repaired,
                    // What the file kept; what the crash cost is not known.
                    messages: Some(n as i64),
                    lost_messages: None,
                });
            }
            Err(e) => tracing::error!("cannot repair {}: {e}", path.display()),
        }
    }
    Ok(interrupted.iter().find_map(|r| {
        let cp = store::stored::checkpoint_from_json(r.checkpoint_json.as_deref()?)
            .map_err(|e| tracing::error!("run {}: its checkpoint cannot be read: {e}", r.id))
            .ok()?;
        Some((r.id, cp))
    }))
}

/// The planned profile as a stored pipeline (found by name and content, else stored), so
/// missions can be made on it at once; returns its id.
async fn seed_pipeline(
    store: &store::Store,
    planned: &Profile,
    epoch_ms: i64,
) -> anyhow::Result<ids::PipelineId> {
    let text = toml::to_string(planned)?;
    let found =
        store.pipelines().await?.into_iter().find(|p| p.name == planned.name && p.profile_toml == text);
    Ok(match found {
        Some(p) => p.id,
        None => store.create_pipeline(&planned.name, &text, epoch_ms).await?,
    })
}

/// The lease's holder: this host and data directory (the same station restarted takes it
/// back at once).
fn lease_holder(data_dir: &std::path::Path) -> String {
    let host = std::fs::read_to_string("/proc/sys/kernel/hostname")
        .map_or_else(|_| "?".into(), |h| h.trim().to_owned());
    let dir = std::fs::canonicalize(data_dir).unwrap_or_else(|_| data_dir.to_owned());
    format!("{host}:{}", dir.display())
}

/// What a station that started without its database does once it answers.
struct Pending {
    planned: Profile,
    epoch_ms: i64,
}

/// The lease this station keeps.
struct Lease {
    holder: String,
    /// Taken at least once (given back at the end only then).
    taken: std::sync::Arc<std::sync::atomic::AtomicBool>,
    data_dir: std::path::PathBuf,
}

/// Keep the lease on the station id in a shared database: renewed every 5 s (given back once
/// the writer ends). While it is not this station's (the database unreachable since the start,
/// `pending`; or taken by another live station with this id while this one was away) the
/// writes are held (they wait in the spool, the `database` alarm says why) and it is tried
/// every 5 s; once taken, the writes go on, unless the database holds runs this station
/// numbered alone ([`alone_runs_known`]): then they stay held.
fn keep_lease(
    store: &store::Store,
    lease: Lease,
    mut pending: Option<Pending>,
    tracker: &TaskTracker,
    shutdown: &CancellationToken,
) {
    let (store, stop) = (store.clone(), shutdown.clone());
    let Lease { holder, taken, data_dir } = lease;
    tracker.spawn(async move {
        let mut lost = pending.is_some();
        loop {
            tokio::select! {
                _ = stop.cancelled() => break,
                _ = tokio::time::sleep(LEASE_RENEW) => {}
            }
            if lost {
                if let Err(e) = store.reach().await {
                    tracing::debug!("the database is still unreachable: {e}");
                    continue;
                }
                // Taken once the other has let it go (stopped, or not renewed for 30 s).
                match store.take_lease(&holder, now_ms(), LEASE_TTL_MS).await {
                    Ok(()) => taken.store(true, std::sync::atomic::Ordering::SeqCst),
                    Err(store::StoreError::LeaseHeld { holder: other, .. }) => {
                        store.hold_writes(Some(taken_by(&store, &other)));
                        continue;
                    }
                    Err(e) => {
                        tracing::debug!("the lease not taken: {e}");
                        continue;
                    }
                }
                match alone_runs_known(&store, &data_dir).await {
                    Err(e) => {
                        tracing::debug!("the runs numbered alone not checked: {e}");
                        continue;
                    }
                    Ok(Some(why)) => {
                        // Held for good (and at every start, while the note is kept).
                        tracing::error!("{why}");
                        store.hold_writes(Some(why));
                        (lost, pending) = (false, None);
                        continue;
                    }
                    Ok(None) => {}
                }
                tracing::info!("the lease on station id {} is this station's", store.station_id());
                store.hold_writes(None);
                lost = false;
                if let Some(p) = pending.take() {
                    match seed_pipeline(&store, &p.planned, p.epoch_ms).await {
                        Ok(id) => tracing::info!("the planned profile is stored as pipeline {id}"),
                        Err(e) => tracing::warn!("the planned profile is not stored: {e}"),
                    }
                }
                continue;
            }
            match store.renew_lease(&holder, now_ms()).await {
                Ok(true) => {}
                Ok(false) => {
                    // This station was away past the lease (stopped, not scheduled) and another
                    // with its id took it: their records must not merge. Ours wait in the spool.
                    let other = match store.take_lease(&holder, now_ms(), LEASE_TTL_MS).await {
                        Err(store::StoreError::LeaseHeld { holder, .. }) => holder,
                        Ok(()) => continue,
                        Err(_) => "another station".into(),
                    };
                    let why = taken_by(&store, &other);
                    tracing::error!("{why}");
                    store.hold_writes(Some(why));
                    lost = true;
                }
                Err(e) => tracing::warn!("the lease on station id {} not renewed: {e}", store.station_id()),
            }
        }
    });
}

fn taken_by(store: &store::Store, other: &str) -> String {
    format!(
        "station id {} is held by another live station ({other}): this station's records wait in its spool; \
         stop one of the two",
        store.station_id()
    )
}

/// With the lease taken: whether the database already holds runs this station numbered
/// without it (`DATA_DIR/first_run_alone`; its data directory older than the database). Then
/// the reason its writes stay held (the spool would merge into those runs); else the note is
/// cleared and the spool may be written.
async fn alone_runs_known(
    store: &store::Store,
    data_dir: &std::path::Path,
) -> Result<Option<String>, store::StoreError> {
    let Some(first) = store::last_run::alone(data_dir) else { return Ok(None) };
    let next = store.next_run_id().await?;
    if next.0 > first.0 {
        return Ok(Some(format!(
            "the database already holds station {}'s runs up to run {} while this station, started without \
             it, numbered its runs from run {first} (its data directory is older than the database): its \
             records stay in the spool {}, not merged into those runs (move it and {} aside to start \
             afresh)",
            store.station_id(),
            next.0 - 1,
            data_dir.join("spool.db").display(),
            data_dir.join("first_run_alone").display()
        )));
    }
    store::last_run::clear_alone(data_dir);
    Ok(None)
}
