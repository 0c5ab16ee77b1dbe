//! The store: SQLite (a field station's file) or PostgreSQL (a fleet database, or a station
//! given `--database-url postgres://…`) through sqlx's `Any` driver, one set of queries for
//! both; the schemas in `migrations/` and `migrations/postgres/`, kept in step file for file,
//! applied at start. Every row carries its station's id (`--station-id`), and every query
//! names it, so a fleet database holds many stations side by side.
//!
//! One writer task takes [`Record`]s from a channel and writes them in batches, one
//! transaction per batch; reads go through the pool. Durability, chosen deliberately:
//! WAL journal with `synchronous = NORMAL`. A `kill -9` of the station loses nothing that was
//! committed (the WAL is in the file system); a power cut may lose the transactions of the
//! last moments since the WAL was last synced (at most the last batch or two, about 100 ms of
//! events), never corrupts the database. Records still queued in the channel when the process
//! dies are lost: the writer commits every 50 ms.
//!
//! Times are milliseconds since the UNIX epoch on the station's clock (`*_at_ms`): the wall
//! clock at start plus the injected clock's time, so a speeded-up simulation keeps a
//! consistent, monotonic timeline.

pub mod mcap_rec;
pub mod writer;

pub use writer::StoreHealth;

use crate::ids::{MissionId, PipelineId, RecordingId, RecordingState, RunId, RunState};
use serde::Serialize;
use sqlx::AnyPool;
use sqlx::any::AnyPoolOptions;
use sqlx::{Executor, FromRow, Row};
use std::path::Path;
use tokio::sync::{mpsc, oneshot};

pub mod last_run;
pub mod spool;
pub mod sync;

/// The embedded migrations (SQLite).
pub static MIGRATOR: sqlx::migrate::Migrator = sqlx::migrate!("../migrations");
/// The embedded migrations (PostgreSQL), in step with [`MIGRATOR`].
pub static PG_MIGRATOR: sqlx::migrate::Migrator = sqlx::migrate!("../migrations/postgres");

/// Which database a store runs on.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Backend {
    /// A file, for one station.
    Sqlite,
    /// A server, for one station or a fleet.
    Postgres,
}

/// Give `station`'s lease back, if `holder` holds it (through a pool, after its store's
/// writer has ended).
pub async fn release_lease_on(pool: &AnyPool, station: &str, holder: &str) -> Result<(), StoreError> {
    sqlx::query("DELETE FROM station_leases WHERE station_id = $1 AND holder = $2")
        .bind(station)
        .bind(holder)
        .execute(pool)
        .await?;
    Ok(())
}

/// The tables every station's rows are in, parents first.
pub const TABLES: [&str; 8] =
    ["pipelines", "missions", "runs", "events", "audit", "telemetry_1hz", "recordings", "station_leases"];

/// Store errors.
#[derive(Debug, thiserror::Error)]
pub enum StoreError {
    /// The database failed.
    #[error("database: {0}")]
    Db(#[from] sqlx::Error),
    /// A migration failed (or an applied one was edited).
    #[error("migration: {0}")]
    Migrate(#[from] sqlx::migrate::MigrateError),
    /// The writer task has stopped.
    #[error("the store's writer has stopped")]
    Closed,
    /// Writes fail for now (the records are kept and written when they can be).
    #[error("the database cannot be written now: {0}")]
    Write(String),
    /// Another live station holds the lease on this station id in a shared database.
    #[error(
        "station id `{station}` is in use by another live station ({holder}, renewed {age_s:.0} s ago): give this \
         station its own --station-id, or stop the other"
    )]
    LeaseHeld {
        /// The id.
        station: String,
        /// Who holds it (host and data directory).
        holder: String,
        /// Since its last renewal, s.
        age_s: f64,
    },
    /// A station id that breaks the rule ([`crate::ids::check_station_id`]).
    #[error("{0}")]
    BadStationId(String),
    /// A station's file opened with another station's id.
    #[error(
        "{path} holds the records of station {}, not of --station-id `{given}`: give that id, or another data directory",
        held.iter().map(|h| format!("`{h}`")).collect::<Vec<_>>().join(" and ")
    )]
    OtherStation {
        /// The file.
        path: String,
        /// The ids its rows carry.
        held: Vec<String>,
        /// The id given.
        given: String,
    },
}

/// One thing to write.
#[derive(Debug, Serialize, serde::Deserialize)]
#[serde(tag = "record", rename_all = "snake_case")]
pub enum Record {
    /// A run starts, with the id the control task gave it (see [`Store::next_run_id`]).
    RunStarted {
        /// The run's id.
        id: RunId,
        /// The stored mission it runs; `None` for an ad-hoc one (a mission row is made).
        mission_id: Option<MissionId>,
        /// The mission's steps, as JSON.
        steps_json: String,
        /// When.
        at_ms: i64,
    },
    /// A run's state and checkpoint.
    RunState {
        /// Which run.
        run_id: RunId,
        /// Its state.
        state: RunState,
        /// The executor's checkpoint.
        checkpoint_json: String,
        /// When.
        at_ms: i64,
        /// Whether the run has ended.
        ended: bool,
    },
    /// Runs before `below` left running or paused (by a station that died) are interrupted:
    /// [`Store::recover`]'s marking, written in order with the records before it when the
    /// station started without its database.
    RunsInterrupted {
        /// The first run of the station that writes this.
        below: RunId,
        /// When.
        at_ms: i64,
    },
    /// An alarm or a robot event.
    Event(EventRow),
    /// A command and its outcome.
    Audit(AuditRow),
    /// One second of telemetry, summarised.
    Summary(SummaryRow),
    /// A recording file was opened.
    RecordingOpened {
        /// Its run.
        run_id: RunId,
        /// Its path.
        path: String,
        /// When.
        at_ms: i64,
    },
    /// A recording file was closed or repaired.
    RecordingClosed {
        /// Its path.
        path: String,
        /// When.
        at_ms: i64,
        /// Its size.
        bytes: i64,
        /// `closed` or `repaired`.
        state: RecordingState,
        /// Messages the file holds.
        messages: Option<i64>,
        /// Messages lost in its time (unknown for a repaired file).
        lost_messages: Option<i64>,
    },
    /// Answer once everything before this is committed (or at once with why it cannot be).
    #[serde(skip)]
    Flush(oneshot::Sender<Result<(), String>>),
}

impl Record {
    /// The record as the spool keeps it (JSON); none for a flush.
    pub(crate) fn to_spool(&self) -> Option<String> {
        if matches!(self, Record::Flush(_)) {
            return None;
        }
        serde_json::to_string(self).ok()
    }

    /// A record from the spool.
    pub(crate) fn from_spool(text: &str) -> Option<Record> {
        serde_json::from_str(text).ok()
    }
}

/// An event row.
#[derive(Debug, Clone, Serialize, serde::Deserialize, FromRow, PartialEq, utoipa::ToSchema)]
pub struct EventRow {
    /// Its run, if one was in progress.
    pub run_id: Option<RunId>,
    /// When.
    pub at_ms: i64,
    /// `station`, `robot` or `winch`.
    pub source: String,
    /// Kind of event.
    pub kind: String,
    /// `raised`, `repeated`, `cleared` or `info`.
    pub phase: String,
    /// `info`, `warning`, `error` or `critical`.
    pub severity: String,
    /// Why, with the numbers.
    pub reason: String,
}

/// An audit row: who did what, and what came of it.
#[derive(Debug, Clone, Serialize, serde::Deserialize, FromRow, PartialEq, utoipa::ToSchema)]
pub struct AuditRow {
    /// When.
    pub at_ms: i64,
    /// Who (token name; `control` for the control loop itself).
    pub who: String,
    /// What.
    pub action: String,
    /// Its parameters.
    pub detail: String,
    /// How it ended.
    pub result: String,
}

/// One row of the 1 Hz summary.
#[derive(Debug, Clone, Serialize, serde::Deserialize, FromRow, PartialEq, utoipa::ToSchema)]
pub struct SummaryRow {
    /// The run.
    pub run_id: RunId,
    /// When.
    pub at_ms: i64,
    /// Chainage, m.
    pub chainage_m: f64,
    /// Speed, m/min.
    pub speed_m_min: f64,
    /// Winch tension, N.
    pub tension_n: Option<f64>,
    /// Payout, m.
    pub payout_m: Option<f64>,
    /// Traction available, N.
    pub traction_n: Option<f64>,
    /// Modelled load, N.
    pub load_n: Option<f64>,
    /// Margin, N.
    pub margin_n: Option<f64>,
    /// Slip, 0–1.
    pub slip_ratio: f64,
    /// Pitch, degrees.
    pub pitch_deg: f64,
    /// Roll, degrees.
    pub roll_deg: f64,
    /// The robot's supply voltage, V (`null` in rows older than migration 0005).
    pub supply_voltage_v: Option<f64>,
    /// The robot's power draw, W.
    pub supply_power_w: Option<f64>,
    /// Cleaning arm, rpm.
    pub arm_rpm: Option<f64>,
    /// Jet pressure, bar.
    pub jet_pressure_bar: Option<f64>,
}

/// A run as listed.
#[derive(Debug, Clone, Serialize, FromRow, PartialEq, utoipa::ToSchema)]
pub struct RunRow {
    /// Id.
    pub id: RunId,
    /// The mission it runs.
    pub mission_id: Option<MissionId>,
    /// State.
    pub state: RunState,
    /// Started.
    pub started_at_ms: i64,
    /// Ended.
    pub ended_at_ms: Option<i64>,
    /// The executor's checkpoint.
    pub checkpoint_json: Option<String>,
}

/// A stored pipeline.
#[derive(Debug, Clone, FromRow, PartialEq)]
pub struct PipelineRow {
    /// Id.
    pub id: PipelineId,
    /// Name.
    pub name: String,
    /// Its profile, in the TOML of `robot-stub --profile`.
    pub profile_toml: String,
    /// Created.
    pub created_at_ms: i64,
}

/// A stored mission.
#[derive(Debug, Clone, FromRow, PartialEq)]
pub struct MissionRow {
    /// Id.
    pub id: MissionId,
    /// Name.
    pub name: String,
    /// Its pipeline (none for an ad-hoc mission).
    pub pipeline_id: Option<PipelineId>,
    /// Its steps, as the API spells them.
    pub steps_json: String,
    /// Created.
    pub created_at_ms: i64,
}

/// A recording as listed.
#[derive(Debug, Clone, Serialize, FromRow, PartialEq, utoipa::ToSchema)]
pub struct RecordingRow {
    /// Id.
    pub id: RecordingId,
    /// Its run.
    pub run_id: RunId,
    /// File.
    pub path: String,
    /// Opened.
    pub started_at_ms: i64,
    /// Closed.
    pub ended_at_ms: Option<i64>,
    /// Size.
    pub bytes: Option<i64>,
    /// Its state.
    pub state: RecordingState,
    /// Messages the file holds (set when it is closed or repaired).
    pub messages: Option<i64>,
    /// Messages lost in its time: the recorder's queue full or a write that failed (set when
    /// it is closed; unknown for a file repaired after a crash).
    pub lost_messages: Option<i64>,
}

/// The store: a pool for reads, a channel to the writer.
#[derive(Clone)]
pub struct Store {
    /// Reads.
    pub pool: AnyPool,
    /// The database it runs on.
    pub backend: Backend,
    /// Whose rows it reads and writes.
    station_id: std::sync::Arc<str>,
    writer: mpsc::Sender<Record>,
    health: writer::Health,
    /// With a spool: the writer starts when this is sent ([`Store::start_writing`]).
    go: std::sync::Arc<std::sync::Mutex<Option<oneshot::Sender<()>>>>,
    /// The database has answered and is migrated (false for a shared database that was
    /// unreachable at the start, until [`Store::reach`] succeeds).
    reached: std::sync::Arc<std::sync::atomic::AtomicBool>,
    /// What cannot be written waits in a spool file (a shared database's station).
    spooling: bool,
    /// The highest run id the spool held at the start.
    spool_last_run: Option<RunId>,
}

/// How long the start waits for a shared database before starting without it (on its spool).
pub const START_PROBE: std::time::Duration = std::time::Duration::from_secs(5);

/// Whether a failure to reach a database is the server away (the network, a refused or reset
/// connection, no answer), not something said by the server or wrong in the URL.
fn unreachable(e: &sqlx::Error) -> bool {
    !matches!(e, sqlx::Error::Database(_) | sqlx::Error::Configuration(_))
}

/// Apply the migrations. A database a newer station migrated further is still this one's:
/// migrations are additive (a column or a table more, a CHECK that allows more), so an older
/// station runs against it, saying so, rather than refusing to start.
async fn migrate(pool: &AnyPool, backend: Backend) -> Result<(), StoreError> {
    let (known, migrator) = match backend {
        Backend::Sqlite => {
            (&MIGRATOR, sqlx::migrate::Migrator { ignore_missing: true, ..sqlx::migrate!("../migrations") })
        }
        Backend::Postgres => (
            &PG_MIGRATOR,
            sqlx::migrate::Migrator { ignore_missing: true, ..sqlx::migrate!("../migrations/postgres") },
        ),
    };
    migrator.run(pool).await?;
    let ours = known.iter().map(|m| m.version).max().unwrap_or(0);
    let theirs: Option<i64> = sqlx::query_scalar("SELECT MAX(version) FROM _sqlx_migrations WHERE success")
        .fetch_one(pool)
        .await
        .unwrap_or(None);
    if let Some(v) = theirs.filter(|v| *v > ours) {
        tracing::warn!(
            "the database's schema is at migration {v}, a newer station's; this station knows up to {ours} \
             and runs with it (migrations only add)"
        );
    }
    Ok(())
}

/// Records queued for the writer at most.
const QUEUE: usize = 16 * 1024;

/// The station id of a store opened without one (`--station-id`'s default).
pub const DEFAULT_STATION: &str = "station";

impl Store {
    /// Open (creating) the database file, apply the migrations, start the writer; the rows
    /// are the default station's.
    pub async fn open(path: &Path) -> Result<(Store, tokio::task::JoinHandle<()>), StoreError> {
        Store::open_sqlite(path, DEFAULT_STATION).await
    }

    /// Open (creating) a station's SQLite file. The file holds one station: rows of the
    /// default id (a file older than migration 0007, or a station that had no id) are given
    /// this one; a file holding another station's rows is refused, never relabelled.
    pub async fn open_sqlite(
        path: &Path,
        station_id: &str,
    ) -> Result<(Store, tokio::task::JoinHandle<()>), StoreError> {
        let url = format!("sqlite://{}?mode=rwc", path.display());
        let (store, task) = Store::connect(&url, station_id).await?;
        let mut held: Vec<String> = Vec::new();
        for t in TABLES {
            let ids: Vec<String> =
                sqlx::query_scalar(sqlx::AssertSqlSafe(format!("SELECT DISTINCT station_id FROM {t}")))
                    .fetch_all(&store.pool)
                    .await?;
            held.extend(ids.into_iter().filter(|i| i != station_id && i != DEFAULT_STATION));
        }
        held.sort();
        held.dedup();
        if !held.is_empty() {
            return Err(StoreError::OtherStation {
                path: path.display().to_string(),
                held,
                given: station_id.into(),
            });
        }
        if station_id != DEFAULT_STATION {
            let mut tx = store.pool.begin().await?;
            for t in TABLES {
                sqlx::query(sqlx::AssertSqlSafe(format!(
                    "UPDATE {t} SET station_id = $1 WHERE station_id = $2"
                )))
                .bind(station_id)
                .bind(DEFAULT_STATION)
                .execute(&mut *tx)
                .await?;
            }
            tx.commit().await?;
        }
        Ok((store, task))
    }

    /// Connect to `url` (`sqlite://PATH?mode=rwc` or `postgres://…`), apply its backend's
    /// migrations, start the writer; the rows read and written are `station_id`'s.
    pub async fn connect(
        url: &str,
        station_id: &str,
    ) -> Result<(Store, tokio::task::JoinHandle<()>), StoreError> {
        Store::connect_spooled(url, station_id, None).await
    }

    /// [`Store::connect`], with the records the database does not take kept in the spool
    /// file `spool` (SQLite) and replayed in order ([`spool`]).
    pub async fn connect_spooled(
        url: &str,
        station_id: &str,
        spool: Option<&Path>,
    ) -> Result<(Store, tokio::task::JoinHandle<()>), StoreError> {
        crate::ids::check_station_id(station_id).map_err(StoreError::BadStationId)?;
        sqlx::any::install_default_drivers();
        let backend = if url.starts_with("sqlite:") {
            Backend::Sqlite
        } else if url.starts_with("postgres:") || url.starts_with("postgresql:") {
            Backend::Postgres
        } else {
            // (Only the scheme: the rest may hold a password.)
            let scheme = url.split_once(':').map_or("none", |(s, _)| s);
            return Err(StoreError::Write(format!(
                "database URL of scheme `{scheme}`: give sqlite://PATH or postgres://…"
            )));
        };
        let pool = AnyPoolOptions::new()
            .max_connections(4)
            // A server that does not answer is an error in 10 s, not 30.
            .acquire_timeout(std::time::Duration::from_secs(10))
            .after_connect(move |conn, _| {
                Box::pin(async move {
                    if backend == Backend::Sqlite {
                        // Durability as chosen above; a busy file waits up to 5 s.
                        conn.execute(
                            "PRAGMA journal_mode = WAL; PRAGMA synchronous = NORMAL; \
                             PRAGMA busy_timeout = 5000; PRAGMA foreign_keys = ON;",
                        )
                        .await?;
                    }
                    Ok(())
                })
            })
            .connect_lazy(url)?;
        // A shared database that does not answer at the start is waited for by the spool: the
        // station starts and drives without it ([`Store::reach`] later). Without a spool, an
        // error.
        let probe = async {
            match spool {
                // (Without a spool, the pool's own 10 s: a busy SQLite file is waited for.)
                None => Ok(pool.acquire().await),
                Some(_) => tokio::time::timeout(START_PROBE, pool.acquire()).await,
            }
        };
        let reached = match probe.await {
            Ok(Ok(_)) => true,
            Ok(Err(e)) if spool.is_none() || !unreachable(&e) => return Err(e.into()),
            Ok(Err(e)) => {
                tracing::error!("the database of --database-url is unreachable: {}", writer::said(&e));
                false
            }
            Err(_) => {
                tracing::error!(
                    "the database of --database-url did not answer within {} s",
                    START_PROBE.as_secs()
                );
                false
            }
        };
        if reached {
            migrate(&pool, backend).await?;
        }
        let (writer, rx) = mpsc::channel(QUEUE);
        let health = writer::Health::default();
        let station: std::sync::Arc<str> = station_id.into();
        let spooling = spool.is_some();
        let (spool, go, spool_last_run) = match spool {
            Some(path) => {
                let s = spool::Spool::open(path).await?;
                let n = s.len().await?;
                let last = s.last_run_started().await?;
                let (go, ready) = oneshot::channel();
                (Some((s, n, ready)), Some(go), last)
            }
            None => (None, None, None),
        };
        let task = tokio::spawn(writer::write_loop(pool.clone(), station.clone(), rx, health.clone(), spool));
        let go = std::sync::Arc::new(std::sync::Mutex::new(go));
        let reached = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(reached));
        let store = Store {
            pool,
            backend,
            station_id: station,
            writer,
            health,
            go,
            reached,
            spooling,
            spool_last_run,
        };
        Ok((store, task))
    }

    /// Whether the database has answered (and is migrated) since the start.
    pub fn reached(&self) -> bool {
        self.reached.load(std::sync::atomic::Ordering::SeqCst)
    }

    /// A shared database unreachable at the start: try it now (within [`START_PROBE`]), and
    /// migrate it if it answers (for as long as the migrations take).
    pub async fn reach(&self) -> Result<(), StoreError> {
        if self.reached() {
            return Ok(());
        }
        match tokio::time::timeout(START_PROBE, self.pool.acquire()).await {
            Ok(r) => drop(r?),
            Err(_) => return Err(sqlx::Error::PoolTimedOut.into()),
        }
        migrate(&self.pool, self.backend).await?;
        self.reached.store(true, std::sync::atomic::Ordering::SeqCst);
        Ok(())
    }

    /// Whether what cannot be written waits in a spool file (then a record is as safe as
    /// written whether or not the database takes writes now).
    pub fn spooling(&self) -> bool {
        self.spooling
    }

    /// The highest run id the spool held at the start.
    pub fn spool_last_run(&self) -> Option<RunId> {
        self.spool_last_run
    }

    /// Take the lease on this store's station id for `holder` (`now_ms`: UNIX ms of the wall
    /// clock, which every station shares): granted when nobody holds it, when `holder` does
    /// (the same station restarted), or when its holder has not renewed it for `ttl_ms`.
    pub async fn take_lease(&self, holder: &str, now_ms: i64, ttl_ms: i64) -> Result<(), StoreError> {
        let taken = sqlx::query(
            "INSERT INTO station_leases (station_id, holder, taken_at_ms, renewed_at_ms) VALUES ($1, $2, $3, $3) \
             ON CONFLICT (station_id) DO UPDATE SET holder = excluded.holder, taken_at_ms = excluded.taken_at_ms, \
             renewed_at_ms = excluded.renewed_at_ms \
             WHERE station_leases.holder = excluded.holder OR station_leases.renewed_at_ms < $4",
        )
        .bind(self.station_id())
        .bind(holder)
        .bind(now_ms)
        .bind(now_ms - ttl_ms)
        .execute(&self.pool)
        .await?
        .rows_affected();
        if taken == 1 {
            return Ok(());
        }
        let row = sqlx::query("SELECT holder, renewed_at_ms FROM station_leases WHERE station_id = $1")
            .bind(self.station_id())
            .fetch_one(&self.pool)
            .await?;
        let (other, at): (String, i64) = (row.get(0), row.get(1));
        Err(StoreError::LeaseHeld {
            station: self.station_id().into(),
            holder: other,
            age_s: (now_ms - at) as f64 / 1e3,
        })
    }

    /// Renew the lease `holder` holds; false if it holds it no more (another took it).
    pub async fn renew_lease(&self, holder: &str, now_ms: i64) -> Result<bool, StoreError> {
        Ok(sqlx::query("UPDATE station_leases SET renewed_at_ms = $1 WHERE station_id = $2 AND holder = $3")
            .bind(now_ms)
            .bind(self.station_id())
            .bind(holder)
            .execute(&self.pool)
            .await?
            .rows_affected()
            == 1)
    }

    /// Let a spooled store's writer begin (its lease taken); then wait, up to `limit`, until
    /// the spool of an earlier outage is written, so that what is read next (interrupted runs,
    /// the next run's id) is the whole story. False if the spool still holds records.
    pub async fn start_writing(&self, limit: std::time::Duration) -> bool {
        if let Some(go) = self.go.lock().unwrap().take() {
            let _ = go.send(());
        }
        let deadline = tokio::time::Instant::now() + limit;
        while self.health().spooled > 0 {
            if tokio::time::Instant::now() >= deadline {
                return false;
            }
            tokio::time::sleep(std::time::Duration::from_millis(50)).await;
        }
        true
    }

    /// Hold writes to the database (`Some(why)`: they wait in the spool) or let them go on.
    pub fn hold_writes(&self, why: Option<String>) {
        let mut h = self.health.lock().unwrap();
        match &why {
            // Said at once (the `database` alarm), whether or not a record waits.
            Some(w) => h.error = Some(w.clone()),
            // Nothing waits: writes are fine again (else the writer says so once it has written).
            None if h.spooled == 0 && h.waiting_total() == 0 => h.error = None,
            None => {}
        }
        h.held = why;
    }

    /// Give the lease back (a clean stop).
    pub async fn release_lease(&self, holder: &str) -> Result<(), StoreError> {
        release_lease_on(&self.pool, self.station_id(), holder).await
    }

    /// Whose rows this store reads and writes.
    pub fn station_id(&self) -> &str {
        &self.station_id
    }

    /// The stations whose runs the database holds (one, in a field station's file).
    pub async fn stations(&self) -> Result<Vec<String>, StoreError> {
        Ok(sqlx::query_scalar("SELECT DISTINCT station_id FROM runs ORDER BY station_id")
            .fetch_all(&self.pool)
            .await?)
    }

    /// The same database, reading `station_id`'s rows (its writer still writes this store's).
    pub fn reading(&self, station_id: &str) -> Store {
        Store { station_id: station_id.into(), ..self.clone() }
    }

    /// Queue a record; never waits (a full queue drops it, counted in [`Store::health`]).
    pub fn record(&self, r: Record) -> bool {
        let table = r.table();
        match self.writer.try_send(r) {
            Ok(()) => true,
            Err(e) => {
                tracing::error!("store queue full or closed; a {table} record dropped: {e}");
                *self.health.lock().unwrap().lost.entry(table.into()).or_default() += 1;
                false
            }
        }
    }

    /// Wait until everything queued so far is committed; while writes fail, at once with why
    /// (the records stay queued and are written when the database can be written again).
    pub async fn flush(&self) -> Result<(), StoreError> {
        let (tx, rx) = oneshot::channel();
        self.writer.send(Record::Flush(tx)).await.map_err(|_| StoreError::Closed)?;
        rx.await.map_err(|_| StoreError::Closed)?.map_err(StoreError::Write)
    }

    /// What the writer has waiting and what it lost.
    pub fn health(&self) -> StoreHealth {
        self.health.lock().unwrap().clone()
    }

    /// The id the next run gets (runs are numbered by the control task, so starting one never
    /// waits for the database).
    pub async fn next_run_id(&self) -> Result<RunId, StoreError> {
        Ok(RunId(
            sqlx::query("SELECT COALESCE(MAX(id), 0) + 1 FROM runs WHERE station_id = $1")
                .bind(self.station_id())
                .fetch_one(&self.pool)
                .await?
                .get(0),
        ))
    }

    /// At start: runs left running or paused by a station that died are marked
    /// `interrupted`; returns them and the runs a station stopped cleanly (`stopped`), newest
    /// first, for the operator to resume.
    pub async fn recover(&self, at_ms: i64) -> Result<Vec<RunRow>, StoreError> {
        let mut rows: Vec<RunRow> = sqlx::query_as(
            "UPDATE runs SET state = 'interrupted', updated_at_ms = $1 \
             WHERE station_id = $2 AND state IN ('running', 'paused') \
             RETURNING id, mission_id, state, started_at_ms, ended_at_ms, checkpoint_json",
        )
        .bind(at_ms)
        .bind(self.station_id())
        .fetch_all(&self.pool)
        .await?;
        // A run the station stopped cleanly keeps its state `stopped`; it is resumed paused too.
        let stopped: Vec<RunRow> = sqlx::query_as(
            "SELECT id, mission_id, state, started_at_ms, ended_at_ms, checkpoint_json FROM runs \
             WHERE station_id = $1 AND state = 'stopped'",
        )
        .bind(self.station_id())
        .fetch_all(&self.pool)
        .await?;
        rows.extend(stopped);
        rows.sort_by_key(|r| std::cmp::Reverse(r.id));
        Ok(rows)
    }

    /// Every run, newest first.
    pub async fn runs(&self) -> Result<Vec<RunRow>, StoreError> {
        Ok(sqlx::query_as(
            "SELECT id, mission_id, state, started_at_ms, ended_at_ms, checkpoint_json FROM runs \
             WHERE station_id = $1 ORDER BY id DESC",
        )
        .bind(self.station_id())
        .fetch_all(&self.pool)
        .await?)
    }

    /// One run. (The one-row lookups read every row with `fetch_all`: a statement stopped
    /// after its first row keeps SQLite's read transaction, and with it an old snapshot of the
    /// WAL, open on that pooled connection, so a run committed since would not be seen.)
    pub async fn run(&self, id: RunId) -> Result<Option<RunRow>, StoreError> {
        Ok(sqlx::query_as(
            "SELECT id, mission_id, state, started_at_ms, ended_at_ms, checkpoint_json FROM runs \
             WHERE station_id = $2 AND id = $1",
        )
        .bind(id)
        .bind(self.station_id())
        .fetch_all(&self.pool)
        .await?
        .into_iter()
        .next())
    }

    /// Store a pipeline (validated by the caller); returns its id.
    pub async fn create_pipeline(
        &self,
        name: &str,
        profile_toml: &str,
        at_ms: i64,
    ) -> Result<PipelineId, StoreError> {
        Ok(sqlx::query(
            "INSERT INTO pipelines (station_id, name, profile_toml, created_at_ms) VALUES ($1, $2, $3, $4) RETURNING id",
        )
        .bind(self.station_id())
        .bind(name)
        .bind(profile_toml)
        .bind(at_ms)
        .fetch_one(&self.pool)
        .await?
        .get::<PipelineId, _>(0))
    }

    /// Every pipeline, oldest first.
    pub async fn pipelines(&self) -> Result<Vec<PipelineRow>, StoreError> {
        Ok(sqlx::query_as(
            "SELECT id, name, profile_toml, created_at_ms FROM pipelines WHERE station_id = $1 ORDER BY id",
        )
        .bind(self.station_id())
        .fetch_all(&self.pool)
        .await?)
    }

    /// One pipeline.
    pub async fn pipeline(&self, id: PipelineId) -> Result<Option<PipelineRow>, StoreError> {
        Ok(sqlx::query_as(
            "SELECT id, name, profile_toml, created_at_ms FROM pipelines WHERE station_id = $2 AND id = $1",
        )
        .bind(id)
        .bind(self.station_id())
        .fetch_all(&self.pool)
        .await?
        .into_iter()
        .next())
    }

    /// Store a mission (validated by the caller); returns its id.
    pub async fn create_mission(
        &self,
        name: &str,
        pipeline_id: PipelineId,
        steps_json: &str,
        at_ms: i64,
    ) -> Result<MissionId, StoreError> {
        Ok(sqlx::query(
            "INSERT INTO missions (station_id, name, pipeline_id, steps_json, created_at_ms) \
             VALUES ($1, $2, $3, $4, $5) RETURNING id",
        )
        .bind(self.station_id())
        .bind(name)
        .bind(pipeline_id)
        .bind(steps_json)
        .bind(at_ms)
        .fetch_one(&self.pool)
        .await?
        .get::<MissionId, _>(0))
    }

    /// Every stored mission (not the ad-hoc ones), oldest first.
    pub async fn missions(&self) -> Result<Vec<MissionRow>, StoreError> {
        Ok(sqlx::query_as(
            "SELECT id, name, pipeline_id, steps_json, created_at_ms FROM missions \
             WHERE station_id = $1 AND pipeline_id IS NOT NULL ORDER BY id",
        )
        .bind(self.station_id())
        .fetch_all(&self.pool)
        .await?)
    }

    /// One mission (an ad-hoc one too).
    pub async fn mission(&self, id: MissionId) -> Result<Option<MissionRow>, StoreError> {
        Ok(sqlx::query_as(
            "SELECT id, name, pipeline_id, steps_json, created_at_ms FROM missions WHERE station_id = $2 AND id = $1",
        )
        .bind(id)
        .bind(self.station_id())
        .fetch_all(&self.pool)
        .await?
        .into_iter()
        .next())
    }

    /// One recording.
    pub async fn recording(&self, id: RecordingId) -> Result<Option<RecordingRow>, StoreError> {
        Ok(sqlx::query_as(
            "SELECT id, run_id, path, started_at_ms, ended_at_ms, bytes, state, messages, lost_messages \
             FROM recordings WHERE station_id = $2 AND id = $1",
        )
        .bind(id)
        .bind(self.station_id())
        .fetch_all(&self.pool)
        .await?
        .into_iter()
        .next())
    }

    /// A run's recordings.
    pub async fn recordings(&self, run_id: RunId) -> Result<Vec<RecordingRow>, StoreError> {
        Ok(sqlx::query_as(
            "SELECT id, run_id, path, started_at_ms, ended_at_ms, bytes, state, messages, lost_messages \
             FROM recordings WHERE station_id = $2 AND run_id = $1 ORDER BY id",
        )
        .bind(run_id)
        .bind(self.station_id())
        .fetch_all(&self.pool)
        .await?)
    }

    /// Recordings still marked open (their writer died).
    pub async fn open_recordings(&self) -> Result<Vec<RecordingRow>, StoreError> {
        Ok(sqlx::query_as(
            "SELECT id, run_id, path, started_at_ms, ended_at_ms, bytes, state, messages, lost_messages \
             FROM recordings WHERE station_id = $1 AND state = 'open'",
        )
        .bind(self.station_id())
        .fetch_all(&self.pool)
        .await?)
    }

    /// Events in `[from, to)` at `min_severity` or worse.
    pub async fn events(
        &self,
        from_ms: i64,
        to_ms: i64,
        min_severity: &str,
    ) -> Result<Vec<EventRow>, StoreError> {
        let levels = ["info", "warning", "error", "critical"];
        let min = levels.iter().position(|l| *l == min_severity).unwrap_or(0);
        let allowed: Vec<&str> = levels[min..].to_vec();
        let rows: Vec<EventRow> = sqlx::query_as(
            "SELECT run_id, at_ms, source, kind, phase, severity, reason FROM events \
             WHERE station_id = $3 AND at_ms >= $1 AND at_ms < $2 ORDER BY at_ms, id",
        )
        .bind(from_ms)
        .bind(to_ms)
        .bind(self.station_id())
        .fetch_all(&self.pool)
        .await?;
        Ok(rows.into_iter().filter(|e| allowed.contains(&e.severity.as_str())).collect())
    }

    /// A run's events, in order.
    pub async fn run_events(&self, run_id: RunId) -> Result<Vec<EventRow>, StoreError> {
        Ok(sqlx::query_as(
            "SELECT run_id, at_ms, source, kind, phase, severity, reason FROM events \
             WHERE station_id = $2 AND run_id = $1 ORDER BY at_ms, id",
        )
        .bind(run_id)
        .bind(self.station_id())
        .fetch_all(&self.pool)
        .await?)
    }

    /// The audit log in `[from, to)`.
    pub async fn audit(&self, from_ms: i64, to_ms: i64) -> Result<Vec<AuditRow>, StoreError> {
        Ok(sqlx::query_as(
            "SELECT at_ms, who, action, detail, result FROM audit \
             WHERE station_id = $3 AND at_ms >= $1 AND at_ms < $2 ORDER BY at_ms, id",
        )
        .bind(from_ms)
        .bind(to_ms)
        .bind(self.station_id())
        .fetch_all(&self.pool)
        .await?)
    }

    /// A run's 1 Hz history.
    pub async fn history(&self, run_id: RunId) -> Result<Vec<SummaryRow>, StoreError> {
        Ok(sqlx::query_as("SELECT * FROM telemetry_1hz WHERE station_id = $2 AND run_id = $1 ORDER BY at_ms")
            .bind(run_id)
            .bind(self.station_id())
            .fetch_all(&self.pool)
            .await?)
    }

    /// This station's rows in a table (tests, metrics, sync).
    pub async fn count(&self, table: &str) -> Result<i64, StoreError> {
        let t = TABLES.iter().find(|t| **t == table).unwrap_or_else(|| panic!("unknown table {table}"));
        Ok(sqlx::query(sqlx::AssertSqlSafe(format!("SELECT COUNT(*) FROM {t} WHERE station_id = $1")))
            .bind(self.station_id())
            .fetch_one(&self.pool)
            .await?
            .get(0))
    }
}

/// Write `batch` in one transaction (all or nothing), as `station`'s rows.
pub(crate) async fn write_batch<'a>(
    pool: &AnyPool,
    station: &str,
    batch: impl IntoIterator<Item = &'a Record>,
) -> Result<(), sqlx::Error> {
    let mut tx = pool.begin().await?;
    for r in batch {
        match r {
            Record::RunStarted { id, mission_id, steps_json, at_ms } => {
                let mission: MissionId = match mission_id {
                    Some(m) => *m,
                    None => sqlx::query(
                        "INSERT INTO missions (station_id, name, steps_json, created_at_ms) \
                         VALUES ($1, 'ad hoc', $2, $3) RETURNING id",
                    )
                    .bind(station)
                    .bind(steps_json)
                    .bind(at_ms)
                    .fetch_one(&mut *tx)
                    .await?
                    .get(0),
                };
                sqlx::query(
                    "INSERT INTO runs (station_id, id, mission_id, state, started_at_ms, updated_at_ms) \
                     VALUES ($1, $2, $3, 'running', $4, $4)",
                )
                .bind(station)
                .bind(id)
                .bind(mission)
                .bind(at_ms)
                .execute(&mut *tx)
                .await?;
            }
            Record::RunState { run_id, state, checkpoint_json, at_ms, ended } => {
                sqlx::query(
                    "UPDATE runs SET state = $2, checkpoint_json = $3, updated_at_ms = $4, \
                     ended_at_ms = CASE WHEN $5 THEN $4 ELSE ended_at_ms END WHERE station_id = $6 AND id = $1",
                )
                .bind(run_id)
                .bind(state)
                .bind(checkpoint_json)
                .bind(at_ms)
                .bind(ended)
                .bind(station)
                .execute(&mut *tx)
                .await?;
            }
            Record::RunsInterrupted { below, at_ms } => {
                sqlx::query(
                    "UPDATE runs SET state = 'interrupted', updated_at_ms = $1 \
                     WHERE station_id = $2 AND state IN ('running', 'paused') AND id < $3",
                )
                .bind(at_ms)
                .bind(station)
                .bind(below)
                .execute(&mut *tx)
                .await?;
            }
            Record::Event(e) => insert_event(&mut tx, station, None, e).await?,
            Record::Audit(a) => insert_audit(&mut tx, station, None, a).await?,
            Record::Summary(s) => upsert_summary(&mut tx, station, s).await?,
            Record::RecordingOpened { run_id, path, at_ms } => {
                sqlx::query(
                    "INSERT INTO recordings (station_id, run_id, path, started_at_ms, state) \
                     VALUES ($1, $2, $3, $4, 'open') ON CONFLICT (station_id, path) DO NOTHING",
                )
                .bind(station)
                .bind(run_id)
                .bind(path)
                .bind(at_ms)
                .execute(&mut *tx)
                .await?;
            }
            Record::RecordingClosed { path, at_ms, bytes, state, messages, lost_messages } => {
                sqlx::query(
                    "UPDATE recordings SET ended_at_ms = $2, bytes = $3, state = $4, messages = $5, \
                     lost_messages = $6 WHERE station_id = $7 AND path = $1",
                )
                .bind(path)
                .bind(at_ms)
                .bind(bytes)
                .bind(state)
                .bind(messages)
                .bind(lost_messages)
                .bind(station)
                .execute(&mut *tx)
                .await?;
            }
            Record::Flush(_) => {}
        }
    }
    tx.commit().await
}

type Tx<'c> = sqlx::Transaction<'c, sqlx::Any>;

/// An event row (with its id when copied from another database, which keeps it).
pub(crate) async fn insert_event(
    tx: &mut Tx<'_>,
    station: &str,
    id: Option<i64>,
    e: &EventRow,
) -> Result<(), sqlx::Error> {
    let sql = match id {
        None => {
            "INSERT INTO events (station_id, run_id, at_ms, source, kind, phase, severity, reason) \
                 VALUES ($1, $2, $3, $4, $5, $6, $7, $8)"
        }
        Some(_) => {
            "INSERT INTO events (station_id, run_id, at_ms, source, kind, phase, severity, reason, id) \
                    VALUES ($1, $2, $3, $4, $5, $6, $7, $8, $9) ON CONFLICT (station_id, id) DO NOTHING"
        }
    };
    let q = sqlx::query(sql)
        .bind(station)
        .bind(e.run_id)
        .bind(e.at_ms)
        .bind(&e.source)
        .bind(&e.kind)
        .bind(&e.phase)
        .bind(&e.severity)
        .bind(&e.reason);
    match id {
        None => q.execute(&mut **tx).await?,
        Some(id) => q.bind(id).execute(&mut **tx).await?,
    };
    Ok(())
}

/// An audit row (with its id when copied, which keeps it).
pub(crate) async fn insert_audit(
    tx: &mut Tx<'_>,
    station: &str,
    id: Option<i64>,
    a: &AuditRow,
) -> Result<(), sqlx::Error> {
    let sql = match id {
        None => {
            "INSERT INTO audit (station_id, at_ms, who, action, detail, result) VALUES ($1, $2, $3, $4, $5, $6)"
        }
        Some(_) => {
            "INSERT INTO audit (station_id, at_ms, who, action, detail, result, id) \
                    VALUES ($1, $2, $3, $4, $5, $6, $7) ON CONFLICT (station_id, id) DO NOTHING"
        }
    };
    let q = sqlx::query(sql)
        .bind(station)
        .bind(a.at_ms)
        .bind(&a.who)
        .bind(&a.action)
        .bind(&a.detail)
        .bind(&a.result);
    match id {
        None => q.execute(&mut **tx).await?,
        Some(id) => q.bind(id).execute(&mut **tx).await?,
    };
    Ok(())
}

/// A second of history (a second written again replaces the first).
pub(crate) async fn upsert_summary(
    tx: &mut Tx<'_>,
    station: &str,
    s: &SummaryRow,
) -> Result<(), sqlx::Error> {
    sqlx::query(
        "INSERT INTO telemetry_1hz (station_id, run_id, at_ms, chainage_m, speed_m_min, tension_n, payout_m, \
         traction_n, load_n, margin_n, slip_ratio, pitch_deg, roll_deg, supply_voltage_v, supply_power_w, arm_rpm, \
         jet_pressure_bar) VALUES ($1, $2, $3, $4, $5, $6, $7, $8, $9, $10, $11, $12, $13, $14, $15, $16, $17) \
         ON CONFLICT (station_id, run_id, at_ms) DO UPDATE SET chainage_m = excluded.chainage_m, \
         speed_m_min = excluded.speed_m_min, tension_n = excluded.tension_n, payout_m = excluded.payout_m, \
         traction_n = excluded.traction_n, load_n = excluded.load_n, margin_n = excluded.margin_n, \
         slip_ratio = excluded.slip_ratio, pitch_deg = excluded.pitch_deg, roll_deg = excluded.roll_deg, \
         supply_voltage_v = excluded.supply_voltage_v, supply_power_w = excluded.supply_power_w, \
         arm_rpm = excluded.arm_rpm, jet_pressure_bar = excluded.jet_pressure_bar",
    )
    .bind(station)
    .bind(s.run_id)
    .bind(s.at_ms)
    .bind(s.chainage_m)
    .bind(s.speed_m_min)
    .bind(s.tension_n)
    .bind(s.payout_m)
    .bind(s.traction_n)
    .bind(s.load_n)
    .bind(s.margin_n)
    .bind(s.slip_ratio)
    .bind(s.pitch_deg)
    .bind(s.roll_deg)
    .bind(s.supply_voltage_v)
    .bind(s.supply_power_w)
    .bind(s.arm_rpm)
    .bind(s.jet_pressure_bar)
    .execute(&mut **tx)
    .await?;
    Ok(())
}
