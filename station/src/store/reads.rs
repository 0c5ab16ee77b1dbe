//! The store's queries: runs, pipelines, missions, recordings, events, audit and history, each
//! read as this station's rows; the pipelines and missions an operator makes are written here
//! too (they answer with their ids), everything else goes through the writer.

use super::*;

impl Store {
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

    /// When this station last recorded anything (an event, an audit row, a 1 Hz summary),
    /// UNIX ms: at start, the end of its time away.
    pub async fn last_heard_ms(&self) -> Result<Option<i64>, StoreError> {
        Ok(sqlx::query(
            "SELECT MAX(m) FROM (SELECT MAX(at_ms) AS m FROM events WHERE station_id = $1              UNION ALL SELECT MAX(at_ms) AS m FROM audit WHERE station_id = $1              UNION ALL SELECT MAX(at_ms) AS m FROM telemetry_1hz WHERE station_id = $1) AS heard",
        )
        .bind(self.station_id())
        .fetch_one(&self.pool)
        .await?
        .try_get::<Option<i64>, _>(0)?)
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

    /// The first row `q` answers, if any. (Read with `fetch_all`: a statement stopped after its
    /// first row keeps SQLite's read transaction, and with it an old snapshot of the WAL, open
    /// on that pooled connection, so a row committed since would not be seen.)
    async fn first<O>(
        &self,
        q: sqlx::query::QueryAs<'_, sqlx::Any, O, sqlx::any::AnyArguments>,
    ) -> Result<Option<O>, StoreError>
    where
        O: Send + Unpin + for<'r> FromRow<'r, sqlx::any::AnyRow>,
    {
        Ok(q.fetch_all(&self.pool).await?.into_iter().next())
    }

    /// One run.
    pub async fn run(&self, id: RunId) -> Result<Option<RunRow>, StoreError> {
        self.first(
            sqlx::query_as(
                "SELECT id, mission_id, state, started_at_ms, ended_at_ms, checkpoint_json FROM runs \
             WHERE station_id = $2 AND id = $1",
            )
            .bind(id)
            .bind(self.station_id()),
        )
        .await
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
        self.first(sqlx::query_as(
            "SELECT id, name, profile_toml, created_at_ms FROM pipelines WHERE station_id = $2 AND id = $1",
        )
        .bind(id)
        .bind(self.station_id()))
        .await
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
        self.first(sqlx::query_as(
            "SELECT id, name, pipeline_id, steps_json, created_at_ms FROM missions WHERE station_id = $2 AND id = $1",
        )
        .bind(id)
        .bind(self.station_id()))
        .await
    }

    /// One recording.
    pub async fn recording(&self, id: RecordingId) -> Result<Option<RecordingRow>, StoreError> {
        self.first(
            sqlx::query_as(
                "SELECT id, run_id, path, started_at_ms, ended_at_ms, bytes, state, messages, lost_messages \
             FROM recordings WHERE station_id = $2 AND id = $1",
            )
            .bind(id)
            .bind(self.station_id()),
        )
        .await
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

    /// The station's current job (JSON), if one was set.
    pub async fn current_job(&self) -> Result<Option<String>, StoreError> {
        Ok(sqlx::query_scalar("SELECT job_json FROM jobs WHERE station_id = $1 ORDER BY id DESC LIMIT 1")
            .bind(self.station_id())
            .fetch_optional(&self.pool)
            .await?)
    }

    /// The job a run carries (JSON), if it was started under one.
    pub async fn run_job(&self, run_id: RunId) -> Result<Option<String>, StoreError> {
        let j: Option<Option<String>> =
            sqlx::query_scalar("SELECT job_json FROM runs WHERE station_id = $1 AND id = $2")
                .bind(self.station_id())
                .bind(run_id)
                .fetch_optional(&self.pool)
                .await?;
        Ok(j.flatten())
    }

    /// A run's observations, by chainage.
    pub async fn observations(&self, run_id: RunId) -> Result<Vec<ObservationRow>, StoreError> {
        Ok(sqlx::query_as(
            "SELECT run_id, at_ms, chainage_m, code, note, who FROM observations \
             WHERE station_id = $2 AND run_id = $1 ORDER BY chainage_m, at_ms, id",
        )
        .bind(run_id)
        .bind(self.station_id())
        .fetch_all(&self.pool)
        .await?)
    }

    /// A run's coverage map, by metre, for each map that fed it.
    pub async fn coverage_rows(&self, run_id: RunId) -> Result<Vec<CoverageRow>, StoreError> {
        Ok(sqlx::query_as(
            "SELECT run_id, segment, bin, cells, sweeps, jet_sweeps, strong_sweeps, wall_sum_bar, travel_m, \
             travel_s, rpm_sum, farthest_m, at_ms FROM run_coverage WHERE station_id = $2 AND run_id = $1 ORDER BY segment, bin",
        )
        .bind(run_id)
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
