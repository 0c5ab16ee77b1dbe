//! The spool: records a station with a shared database (PostgreSQL, `--database-url`) could
//! not write, kept in a local SQLite file in its data directory (`spool.db`) and replayed in
//! order once the database takes writes again. A record in the spool is as safe as one in the
//! database: it survives a stop, a crash and a restart with the database still away.

use super::Record;
use sqlx::Row;
use sqlx::sqlite::{SqliteConnectOptions, SqlitePool, SqlitePoolOptions};
use std::path::Path;

/// The spool file.
#[derive(Clone)]
pub struct Spool {
    pool: SqlitePool,
}

impl Spool {
    /// Open (creating) the spool at `path`.
    pub async fn open(path: &Path) -> Result<Spool, sqlx::Error> {
        let opts = SqliteConnectOptions::new()
            .filename(path)
            .create_if_missing(true)
            .journal_mode(sqlx::sqlite::SqliteJournalMode::Wal)
            // A spooled record is on disk when the push returns.
            .synchronous(sqlx::sqlite::SqliteSynchronous::Full);
        let pool = SqlitePoolOptions::new().max_connections(1).connect_with(opts).await?;
        sqlx::query(
            "CREATE TABLE IF NOT EXISTS spool (seq INTEGER PRIMARY KEY AUTOINCREMENT, record TEXT NOT NULL)",
        )
        .execute(&pool)
        .await?;
        Ok(Spool { pool })
    }

    /// The highest run id a spooled `run_started` record gives (what the spool knows of the
    /// station's runs, for a start without the database).
    pub async fn last_run_started(&self) -> Result<Option<crate::ids::RunId>, sqlx::Error> {
        let id: Option<i64> = sqlx::query_scalar(
            "SELECT MAX(CAST(json_extract(record, '$.id') AS INTEGER)) FROM spool \
             WHERE json_extract(record, '$.record') = 'run_started'",
        )
        .fetch_one(&self.pool)
        .await?;
        Ok(id.map(crate::ids::RunId))
    }

    /// Whether the spool holds nothing.
    pub async fn is_empty(&self) -> Result<bool, sqlx::Error> {
        Ok(self.len().await? == 0)
    }

    /// Records in the spool.
    pub async fn len(&self) -> Result<u64, sqlx::Error> {
        let n: i64 = sqlx::query_scalar("SELECT COUNT(*) FROM spool").fetch_one(&self.pool).await?;
        Ok(n as u64)
    }

    /// Append records (as [`Record::to_spool`] gives them) in their order, in one
    /// transaction; returns how many.
    pub async fn push(&self, records: Vec<String>) -> Result<usize, sqlx::Error> {
        let mut tx = self.pool.begin().await?;
        let n = records.len();
        for text in records {
            sqlx::query("INSERT INTO spool (record) VALUES ($1)").bind(text).execute(&mut *tx).await?;
        }
        tx.commit().await?;
        Ok(n)
    }

    /// The oldest `n` records, with their sequence numbers.
    pub async fn head(&self, n: usize) -> Result<Vec<(i64, Record)>, sqlx::Error> {
        let rows = sqlx::query("SELECT seq, record FROM spool ORDER BY seq LIMIT $1")
            .bind(n as i64)
            .fetch_all(&self.pool)
            .await?;
        let mut out = Vec::with_capacity(rows.len());
        for r in rows {
            let (seq, text): (i64, String) = (r.get(0), r.get(1));
            match Record::from_spool(&text) {
                Some(rec) => out.push((seq, rec)),
                // (Written by this code; one that cannot be read is said and passed over.)
                None => {
                    tracing::error!("spool record {seq} cannot be read; dropped");
                    sqlx::query("DELETE FROM spool WHERE seq = $1").bind(seq).execute(&self.pool).await?;
                }
            }
        }
        Ok(out)
    }

    /// Forget the records up to `seq` (written to the database).
    pub async fn done_upto(&self, seq: i64) -> Result<(), sqlx::Error> {
        sqlx::query("DELETE FROM spool WHERE seq <= $1").bind(seq).execute(&self.pool).await?;
        Ok(())
    }
}
