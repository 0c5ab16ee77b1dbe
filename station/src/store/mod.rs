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

pub mod writer;

pub use writer::StoreHealth;

use crate::ids::{MissionId, PipelineId, RecordingId, RecordingState, RunId, RunState};
use serde::Serialize;
use sqlx::AnyPool;
use sqlx::any::AnyPoolOptions;
use sqlx::{Executor, FromRow, Row};
use std::path::Path;
use tokio::sync::{mpsc, oneshot};

mod health;
pub mod last_run;
mod reads;
mod rows;
pub mod spool;
pub mod stored;
pub mod sync;
mod writes;

pub use rows::*;
pub(crate) use writes::{
    insert_audit, insert_event, insert_observation, upsert_coverage, upsert_summary, write_batch,
};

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

/// Whether the database answers at the start: an error without a spool (the pool's own 10 s:
/// a busy SQLite file is waited for); with one, false when the server is away or silent
/// beyond [`START_PROBE`].
async fn probe(pool: &AnyPool, spooled: bool) -> Result<bool, StoreError> {
    if !spooled {
        pool.acquire().await?;
        return Ok(true);
    }
    match tokio::time::timeout(START_PROBE, pool.acquire()).await {
        Ok(Ok(_)) => Ok(true),
        Ok(Err(e)) if !unreachable(&e) => Err(e.into()),
        Ok(Err(e)) => {
            tracing::error!("the database of --database-url is unreachable: {}", writer::said(&e));
            Ok(false)
        }
        Err(_) => {
            tracing::error!(
                "the database of --database-url did not answer within {} s",
                START_PROBE.as_secs()
            );
            Ok(false)
        }
    }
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
        let reached = probe(&pool, spool.is_some()).await?;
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
}
