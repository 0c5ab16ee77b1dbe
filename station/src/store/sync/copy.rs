//! A run's rows into the fleet database, all or none, with the ids they had: its pipeline and
//! mission, the run, its events, the commands given while it ran, its history, its coverage,
//! its observations, its archived recordings.

use super::*;

type Tx<'c> = sqlx::Transaction<'c, sqlx::Any>;

fn fleet_err(e: sqlx::Error) -> String {
    format!("the fleet database: {e}")
}

/// Copy `run`'s rows (read from `local`) into `fleet` in one transaction; how many.
pub(super) async fn run_rows(
    local: &Store,
    fleet: &Store,
    run: &super::super::RunRow,
    archived: &[Archived],
) -> Result<u64, String> {
    let station = local.station_id();
    let mission = match run.mission_id {
        Some(m) => local.mission(m).await.map_err(field_db)?,
        None => None,
    };
    let pipeline = match mission.as_ref().and_then(|m| m.pipeline_id) {
        Some(p) => local.pipeline(p).await.map_err(field_db)?,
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
    let history = local.history(run.id).await.map_err(field_db)?;
    let mut tx = fleet.pool.begin().await.map_err(fleet_err)?;
    let mut rows = parents(&mut tx, station, pipeline.as_ref(), mission.as_ref()).await?;
    sqlx::query(
        "INSERT INTO runs (station_id, id, mission_id, state, started_at_ms, ended_at_ms, updated_at_ms, checkpoint_json) \
         VALUES ($1, $2, $3, $4, $5, $6, $6, $7)",
    )
    .bind(station)
    .bind(run.id)
    .bind(mission.as_ref().map(|m| m.id))
    .bind(run.state)
    .bind(run.started_at_ms)
    .bind(run.ended_at_ms)
    .bind(&run.checkpoint_json)
    .execute(&mut *tx)
    .await
    .map_err(fleet_err)?;
    rows += 1 + job_and_observations(local, &mut tx, run.id).await?;
    for (id, e) in &events {
        insert_event(&mut tx, station, Some(*id), e).await.map_err(fleet_err)?;
    }
    for (id, a) in &audit {
        insert_audit(&mut tx, station, Some(*id), a).await.map_err(fleet_err)?;
    }
    for s in &history {
        upsert_summary(&mut tx, station, s).await.map_err(fleet_err)?;
    }
    let coverage = local.coverage_rows(run.id).await.map_err(field_db)?;
    for c in &coverage {
        upsert_coverage(&mut tx, station, c).await.map_err(fleet_err)?;
    }
    rows += (events.len() + audit.len() + history.len() + coverage.len()) as u64;
    rows += recordings(&mut tx, station, archived).await?;
    if fleet.backend == Backend::Postgres {
        sequences_past_copied_ids(&mut tx).await?;
    }
    tx.commit().await.map_err(fleet_err)?;
    Ok(rows)
}

/// The job the run carries and its observations, with their ids; how many observations.
async fn job_and_observations(local: &Store, tx: &mut Tx<'_>, run: RunId) -> Result<u64, String> {
    let station = local.station_id();
    if let Some(job) = local.run_job(run).await.map_err(field_db)? {
        sqlx::query("UPDATE runs SET job_json = $1 WHERE station_id = $2 AND id = $3")
            .bind(job)
            .bind(station)
            .bind(run)
            .execute(&mut **tx)
            .await
            .map_err(fleet_err)?;
    }
    let observations = id_rows::<ObservationRow>(
        local,
        "SELECT id, run_id, at_ms, chainage_m, code, note, who FROM observations \
         WHERE station_id = $1 AND run_id = $2 ORDER BY id",
        run.0,
        None,
    )
    .await?;
    for (id, o) in &observations {
        insert_observation(tx, station, Some(*id), o).await.map_err(fleet_err)?;
    }
    Ok(observations.len() as u64)
}

/// The run's pipeline and mission, kept if already there.
async fn parents(
    tx: &mut Tx<'_>,
    station: &str,
    pipeline: Option<&super::super::PipelineRow>,
    mission: Option<&super::super::MissionRow>,
) -> Result<u64, String> {
    let mut rows = 0;
    if let Some(p) = pipeline {
        sqlx::query(
            "INSERT INTO pipelines (station_id, id, name, profile_toml, created_at_ms) VALUES ($1, $2, $3, $4, $5) \
             ON CONFLICT (station_id, id) DO NOTHING",
        )
        .bind(station)
        .bind(p.id)
        .bind(&p.name)
        .bind(&p.profile_toml)
        .bind(p.created_at_ms)
        .execute(&mut **tx)
        .await
        .map_err(fleet_err)?;
        rows += 1;
    }
    if let Some(m) = mission {
        sqlx::query(
            "INSERT INTO missions (station_id, id, name, pipeline_id, steps_json, created_at_ms) \
             VALUES ($1, $2, $3, $4, $5, $6) ON CONFLICT (station_id, id) DO NOTHING",
        )
        .bind(station)
        .bind(m.id)
        .bind(&m.name)
        .bind(m.pipeline_id)
        .bind(&m.steps_json)
        .bind(m.created_at_ms)
        .execute(&mut **tx)
        .await
        .map_err(fleet_err)?;
        rows += 1;
    }
    Ok(rows)
}

/// The archived recordings' rows, with their archive paths.
async fn recordings(tx: &mut Tx<'_>, station: &str, archived: &[Archived]) -> Result<u64, String> {
    for (rec, dest, state) in archived {
        sqlx::query(
            "INSERT INTO recordings (station_id, id, run_id, path, started_at_ms, ended_at_ms, bytes, state, \
             messages, lost_messages) VALUES ($1, $2, $3, $4, $5, $6, $7, $8, $9, $10) \
             ON CONFLICT (station_id, id) DO NOTHING",
        )
        .bind(station)
        .bind(rec.id)
        .bind(rec.run_id)
        .bind(dest.to_string_lossy().into_owned())
        .bind(rec.started_at_ms)
        .bind(rec.ended_at_ms)
        .bind(rec.bytes)
        .bind(*state)
        .bind(rec.messages)
        .bind(rec.lost_messages)
        .execute(&mut **tx)
        .await
        .map_err(fleet_err)?;
    }
    Ok(archived.len() as u64)
}

/// Ids were copied: a row the fleet database makes itself must not take one.
async fn sequences_past_copied_ids(tx: &mut Tx<'_>) -> Result<(), String> {
    for t in ["pipelines", "missions", "events", "audit", "recordings", "observations"] {
        // (`t` is one of the names above.)
        sqlx::query(sqlx::AssertSqlSafe(format!(
            "SELECT setval(pg_get_serial_sequence('{t}', 'id'), GREATEST((SELECT MAX(id) FROM {t}), 1))"
        )))
        .execute(&mut **tx)
        .await
        .map_err(fleet_err)?;
    }
    Ok(())
}
