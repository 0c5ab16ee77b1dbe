//! The store's writer: records from the channel are committed in batches; a batch that fails
//! for a reason that passes (a full disk, an I/O error, a locked database) is kept and retried
//! until it commits, newer records waiting behind it in memory, so nothing is lost while the
//! disk is full and the order of the books is kept (a run's row before its events). A record
//! that can never be written (a constraint it breaks) is written alone, and if it still
//! fails, dropped and counted. What waits and what was lost is in [`StoreHealth`]: in
//! `/metrics`, `/status` and the `database` alarm.
//!
//! With a shared database (PostgreSQL) the writer has a spool ([`super::spool`]): a batch the
//! database does not take within [`SPOOLED_WRITE_TIMEOUT`] goes, with everything after it,
//! into the local spool file, where it is as safe as written (a flush is answered); the spool
//! is replayed in order, oldest first, every [`RETRY`] until the database takes it, and what
//! waits in memory at a stop goes there too. Nothing is lost across a stop or a crash.

pub use super::health::StoreHealth;
use super::spool::Spool;
use super::{Record, write_batch};
use sqlx::AnyPool;
use std::collections::VecDeque;
use std::sync::{Arc, Mutex};
use std::time::Duration;
use tokio::sync::{mpsc, oneshot};

/// Records per transaction at most.
const BATCH: usize = 512;
/// A failed batch is tried again this often.
pub const RETRY: Duration = Duration::from_secs(1);
/// A shared database that has not taken a batch within this (and 25 ms a record) is away:
/// the batch is spooled.
pub const SPOOLED_WRITE_TIMEOUT: Duration = Duration::from_secs(2);
/// Records kept in memory while the database cannot be written; beyond it, new 1 Hz history
/// rows and events are dropped and counted (runs, audit and recordings rows are always kept:
/// there are few of them and they are the books).
pub const WAITING_MAX: usize = 200_000;

/// Shared between the writer and its readers.
pub(crate) type Health = Arc<Mutex<StoreHealth>>;

/// Whether a failed write may succeed later (the disk fills and empties, a lock passes); a
/// constraint or a type that does not fit will fail whenever it is tried.
fn passes(e: &sqlx::Error) -> bool {
    match e {
        sqlx::Error::Database(d) => {
            // PostgreSQL: data exceptions, integrity and syntax are for good; the rest (the
            // server away, a disk full, a lock) may pass.
            if let Some(pg) = d.try_downcast_ref::<sqlx::postgres::PgDatabaseError>() {
                return !matches!(&pg.code()[..2.min(pg.code().len())], "22" | "23" | "42");
            }
            let primary = d.code().and_then(|c| c.parse::<i32>().ok()).map(|c| c & 0xff);
            // SQLITE_ERROR, SQLITE_CONSTRAINT, SQLITE_MISMATCH, SQLITE_RANGE
            !matches!(primary, Some(1 | 19 | 20 | 25))
        }
        _ => true,
    }
}

/// One line for an error: the database's message, with its code.
pub(crate) fn said(e: &sqlx::Error) -> String {
    match e {
        sqlx::Error::Database(d) => match d.code() {
            Some(c) => format!("{} (code {c})", d.message()),
            None => d.message().to_string(),
        },
        other => other.to_string(),
    }
}

struct Writer {
    pool: AnyPool,
    /// The spool, with a shared database.
    spool: Option<Spool>,
    /// Records in it.
    spooled: u64,
    station: std::sync::Arc<str>,
    health: Health,
    waiting: VecDeque<Record>,
    /// Sequence number of the last record accepted, and of the last committed.
    accepted: u64,
    committed: u64,
    flushes: Vec<(u64, oneshot::Sender<Result<(), String>>)>,
}

impl Writer {
    fn accept(&mut self, r: Record) {
        if let Record::Flush(done) = r {
            if self.accepted == self.committed {
                let _ = done.send(Ok(()));
            } else if let Some(e) = self.health.lock().unwrap().error.clone()
                && self.spool.is_none()
            {
                // Nobody waits on a disk that is full: the caller hears why at once (its
                // records stay queued and are written when space returns). With a spool the
                // flush is answered once its records are spooled.
                let _ = done.send(Err(e));
            } else {
                self.flushes.push((self.accepted, done));
            }
            return;
        }
        let mut h = self.health.lock().unwrap();
        if self.waiting.len() >= WAITING_MAX && r.expendable() {
            *h.lost.entry(r.table().into()).or_default() += 1;
            return;
        }
        *h.waiting.entry(r.table().into()).or_default() += 1;
        drop(h);
        self.accepted += 1;
        self.waiting.push_back(r);
    }

    fn written(&mut self, n: usize, lost: &[&'static str]) {
        let mut h = self.health.lock().unwrap();
        for r in self.waiting.drain(..n) {
            if let Some(w) = h.waiting.get_mut(r.table()) {
                *w = w.saturating_sub(1);
            }
        }
        for t in lost {
            *h.lost.entry((*t).into()).or_default() += 1;
        }
        h.waiting.retain(|_, n| *n > 0);
        h.error = None;
        drop(h);
        self.committed += n as u64;
        let committed = self.committed;
        let (done, still): (Vec<_>, Vec<_>) = self.flushes.drain(..).partition(|(seq, _)| *seq <= committed);
        self.flushes = still;
        for (_, f) in done {
            let _ = f.send(Ok(()));
        }
    }

    fn failed(&mut self, e: &sqlx::Error) {
        self.failed_for(said(e));
    }

    fn failed_for(&mut self, why: String) {
        let mut h = self.health.lock().unwrap();
        if h.error.is_none() {
            tracing::error!(
                "store write failed: {why}; kept to write again every {} s (waiting: {})",
                RETRY.as_secs(),
                StoreHealth::describe(&h.waiting)
            );
        }
        h.error = Some(why.clone());
        h.write_failures += 1;
        drop(h);
        // (With a spool, a flush is answered once its records are spooled.)
        if self.spool.is_none() {
            for (_, f) in self.flushes.drain(..) {
                let _ = f.send(Err(why.clone()));
            }
        }
    }

    /// One batch into the database; with a spool, one that takes too long counts as failed
    /// for a reason that passes (the database away).
    async fn write(&self, batch: &[&Record]) -> Result<(), WriteError> {
        if let Some(why) = self.health.lock().unwrap().held.clone()
            && self.spool.is_some()
        {
            return Err(WriteError::Away(why));
        }
        let w = write_batch(&self.pool, &self.station, batch.to_vec());
        if self.spool.is_none() {
            return w.await.map_err(WriteError::Db);
        }
        // (A round trip per record: a batch's share of time grows with it.)
        let limit = SPOOLED_WRITE_TIMEOUT + Duration::from_millis(25) * batch.len() as u32;
        match tokio::time::timeout(limit, w).await {
            Ok(r) => r.map_err(WriteError::Db),
            Err(_) => Err(WriteError::Away(format!(
                "the database did not answer within {} s",
                SPOOLED_WRITE_TIMEOUT.as_secs()
            ))),
        }
    }

    /// `records` one at a time, those that can never be written dropped (their tables
    /// returned): how many were done (written or dropped) before one failed for a reason that
    /// passes, and that reason.
    async fn write_each(&self, records: &[&Record]) -> (usize, Vec<&'static str>, Option<String>) {
        let mut lost = Vec::new();
        for (k, r) in records.iter().enumerate() {
            match self.write(std::slice::from_ref(r)).await {
                Ok(()) => {}
                Err(WriteError::Db(e)) if !passes(&e) => {
                    tracing::error!("a {} record cannot be written and is dropped: {}", r.table(), said(&e));
                    lost.push(r.table());
                }
                Err(WriteError::Db(e)) => return (k, lost, Some(said(&e))),
                Err(WriteError::Away(why)) => return (k, lost, Some(why)),
            }
        }
        (records.len(), lost, None)
    }

    /// Everything waiting in memory into the spool; false if the spool could not take it.
    async fn spool_waiting(&mut self, spool: &Spool) -> bool {
        if self.waiting.is_empty() {
            // Everything accepted is written or spooled: a flush waiting is answered.
            self.committed = self.accepted;
            for (_, f) in self.flushes.drain(..) {
                let _ = f.send(Ok(()));
            }
            return true;
        }
        let texts: Vec<String> = self.waiting.iter().filter_map(Record::to_spool).collect();
        match spool.push(texts).await {
            Ok(n) => {
                let mut h = self.health.lock().unwrap();
                for r in self.waiting.drain(..) {
                    if let Some(w) = h.waiting.get_mut(r.table()) {
                        *w = w.saturating_sub(1);
                    }
                }
                h.waiting.retain(|_, n| *n > 0);
                self.spooled += n as u64;
                h.spooled = self.spooled;
                drop(h);
                // Spooled is kept: a flush waiting for these records is answered.
                self.committed = self.accepted;
                for (_, f) in self.flushes.drain(..) {
                    let _ = f.send(Ok(()));
                }
                true
            }
            Err(e) => {
                tracing::error!("the spool cannot be written: {}; the records wait in memory", said(&e));
                false
            }
        }
    }

    /// The oldest spooled records into the database; false when it did not take them.
    async fn replay(&mut self, spool: &Spool) -> bool {
        let head = match spool.head(BATCH).await {
            Ok(h) => h,
            Err(e) => {
                self.failed_for(format!("the spool cannot be read: {}", said(&e)));
                return false;
            }
        };
        let Some(last) = head.last().map(|(seq, _)| *seq) else {
            self.spooled = 0;
            let mut h = self.health.lock().unwrap();
            h.spooled = 0;
            h.error = None;
            return true;
        };
        let records: Vec<&Record> = head.iter().map(|(_, r)| r).collect();
        let mut lost = Vec::new();
        match self.write(&records).await {
            Ok(()) => {}
            Err(WriteError::Away(why)) => {
                self.failed_for(why);
                return false;
            }
            Err(WriteError::Db(e)) if passes(&e) => {
                self.failed(&e);
                return false;
            }
            Err(WriteError::Db(_)) => {
                let (k, dropped, failure) = self.write_each(&records).await;
                lost = dropped;
                if let Some(why) = failure {
                    // Those before it are written: out of the spool, so never twice.
                    if k > 0 && spool.done_upto(head[k - 1].0).await.is_ok() {
                        self.spooled = self.spooled.saturating_sub(k as u64);
                        self.health.lock().unwrap().spooled = self.spooled;
                    }
                    self.failed_for(why);
                    return false;
                }
            }
        }
        if let Err(e) = spool.done_upto(last).await {
            // Written, but still in the spool: written again next time (rows with ids are
            // upserts; the rest would be doubled), said loudly.
            tracing::error!("the spool could not forget records it wrote: {}", said(&e));
            return false;
        }
        let n = head.len() as u64;
        self.spooled = self.spooled.saturating_sub(n);
        if self.spooled == 0 {
            // (A count read afresh: the spool may hold records of an earlier run.)
            self.spooled = spool.len().await.unwrap_or(0);
        }
        let mut h = self.health.lock().unwrap();
        h.spooled = self.spooled;
        for t in &lost {
            *h.lost.entry((*t).into()).or_default() += 1;
        }
        if self.spooled == 0 {
            tracing::info!("the database takes writes again: the spool is written");
            h.error = None;
        }
        true
    }

    /// One step: the spool first while it holds records (newer records go behind them),
    /// else the front of the queue; false when the database did not take it.
    async fn step(&mut self) -> bool {
        if let Some(spool) = self.spool.clone()
            && self.spooled > 0
        {
            // (The spool first even if the newer records could not join it: replaying frees it.)
            self.spool_waiting(&spool).await;
            return self.replay(&spool).await;
        }
        if self.write_front().await {
            return true;
        }
        if let Some(spool) = self.spool.clone() {
            self.spool_waiting(&spool).await;
        }
        false
    }

    /// Write the front of the queue; false when it failed and is to be tried again.
    async fn write_front(&mut self) -> bool {
        let n = self.waiting.len().min(BATCH);
        let front: Vec<&Record> = self.waiting.range(..n).collect();
        match self.write(&front).await {
            Ok(()) => {
                self.written(n, &[]);
                true
            }
            Err(WriteError::Away(why)) => {
                self.failed_for(why);
                false
            }
            Err(WriteError::Db(e)) if passes(&e) => {
                self.failed(&e);
                false
            }
            Err(WriteError::Db(e)) => {
                // Something in the batch can never be written: each alone, the bad one dropped.
                let batch: Vec<&Record> = self.waiting.range(..n).collect();
                let (done, lost, failure) = self.write_each(&batch).await;
                if let Some(why) = failure {
                    // Those before it are written (or dropped): never written twice.
                    self.written(done, &lost);
                    self.failed_for(why);
                    return false;
                }
                let _ = e;
                self.written(n, &lost);
                true
            }
        }
    }
}

/// Why a batch was not written.
enum WriteError {
    Db(sqlx::Error),
    /// No answer in time from a shared database.
    Away(String),
}

pub(crate) async fn write_loop(
    pool: AnyPool,
    station: std::sync::Arc<str>,
    mut rx: mpsc::Receiver<Record>,
    health: Health,
    spool: Option<(Spool, u64, oneshot::Receiver<()>)>,
) {
    // With a spool, nothing is written before the station says so (its lease on the id is
    // taken: records under a contested id must not reach the shared database).
    let (spool, spooled) = match spool {
        Some((s, n, go)) => {
            // Never told (the lease refused, the start failed): nothing is written.
            if go.await.is_err() {
                return;
            }
            (Some(s), n)
        }
        None => (None, 0),
    };
    if spooled > 0 {
        tracing::warn!(
            "{spooled} records wait in the spool from an earlier outage of the database; replaying them"
        );
        let mut h = health.lock().unwrap();
        h.spooled = spooled;
        h.error = Some(format!("{spooled} records from an earlier outage wait in the spool"));
    }
    let mut w = Writer {
        pool,
        spool,
        spooled,
        station,
        health,
        waiting: VecDeque::new(),
        accepted: 0,
        committed: 0,
        flushes: Vec::new(),
    };
    let mut open = true;
    let mut retry_at: Option<tokio::time::Instant> = None;
    while open || !w.waiting.is_empty() {
        if w.waiting.is_empty() && w.spooled == 0 {
            match rx.recv().await {
                Some(r) => w.accept(r),
                None => break,
            }
        }
        w.gather(&mut rx, &mut open, retry_at).await;
        if w.waiting.is_empty() && w.spooled == 0 {
            continue;
        }
        if retry_at.is_some_and(|at| tokio::time::Instant::now() < at) {
            // A flush broke the wait: its records go to the spool, the database is tried at
            // the time set.
            if let Some(spool) = w.spool.clone() {
                w.spool_waiting(&spool).await;
            }
            if !open && let Some(at) = retry_at {
                tokio::time::sleep_until(at).await;
            }
            continue;
        }
        if w.step().await {
            retry_at = None;
        } else if !open {
            w.stopping_unwritten();
            break;
        } else {
            retry_at = Some(tokio::time::Instant::now() + RETRY);
        }
    }
}

impl Writer {
    /// Gather what else is waiting, up to a batch, within 50 ms; while failing (`retry_at`),
    /// keep taking records (so the channel never fills) until the next try.
    async fn gather(
        &mut self,
        rx: &mut mpsc::Receiver<Record>,
        open: &mut bool,
        retry_at: Option<tokio::time::Instant>,
    ) {
        let deadline = retry_at.unwrap_or_else(|| tokio::time::Instant::now() + Duration::from_millis(50));
        while *open && (retry_at.is_some() || self.waiting.len() < BATCH) {
            match tokio::time::timeout_at(deadline, rx.recv()).await {
                Ok(Some(r)) => {
                    let flush = matches!(r, Record::Flush(_));
                    self.accept(r);
                    // (With a spool, a flush is answered once its records are spooled, now.)
                    if flush && (retry_at.is_none() || self.spool.is_some()) {
                        break;
                    }
                }
                Ok(None) => *open = false,
                Err(_) => break,
            }
        }
    }

    /// Stopping with records the database did not take: with a spool they are in it, for the
    /// next start; without one (a disk that stays full) what is lost is said, once.
    fn stopping_unwritten(&self) {
        let h = self.health.lock().unwrap().clone();
        if self.spool.is_some() && self.waiting.is_empty() {
            tracing::warn!("the station stops with {} records in the spool for the database", h.spooled);
        } else {
            tracing::error!(
                "the station stops with records it could not write (disk full?): {}",
                StoreHealth::describe(&h.waiting)
            );
        }
    }
}
