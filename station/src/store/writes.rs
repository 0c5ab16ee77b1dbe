//! The writer's transactions: a batch of [`Record`]s as one transaction, and the rows that
//! sync copies with their ids.

use super::*;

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
                insert_run(&mut tx, station, *id, *mission_id, steps_json, *at_ms).await?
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
            Record::Observation(o) => insert_observation(&mut tx, station, None, o).await?,
            Record::JobSet { .. } | Record::RunJob { .. } => job_rows(&mut tx, station, r).await?,
            Record::Summary(s) => upsert_summary(&mut tx, station, s).await?,
            Record::Coverage(c) => upsert_coverage(&mut tx, station, c).await?,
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

/// The station's current job, or the job a run carries.
async fn job_rows(tx: &mut Tx<'_>, station: &str, r: &Record) -> Result<(), sqlx::Error> {
    match r {
        Record::JobSet { at_ms, job_json } => {
            sqlx::query("INSERT INTO jobs (station_id, set_at_ms, job_json) VALUES ($1, $2, $3)")
                .bind(station)
                .bind(at_ms)
                .bind(job_json)
                .execute(&mut **tx)
                .await?;
        }
        Record::RunJob { run_id, job_json } => {
            sqlx::query("UPDATE runs SET job_json = $1 WHERE station_id = $2 AND id = $3")
                .bind(job_json)
                .bind(station)
                .bind(run_id)
                .execute(&mut **tx)
                .await?;
        }
        _ => {}
    }
    Ok(())
}

/// A run's row (and, for an ad-hoc mission, its mission's).
async fn insert_run(
    tx: &mut Tx<'_>,
    station: &str,
    id: RunId,
    mission_id: Option<MissionId>,
    steps_json: &str,
    at_ms: i64,
) -> Result<(), sqlx::Error> {
    let mission: MissionId = match mission_id {
        Some(m) => m,
        None => sqlx::query(
            "INSERT INTO missions (station_id, name, steps_json, created_at_ms) \
             VALUES ($1, 'ad hoc', $2, $3) RETURNING id",
        )
        .bind(station)
        .bind(steps_json)
        .bind(at_ms)
        .fetch_one(&mut **tx)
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
    .execute(&mut **tx)
    .await?;
    Ok(())
}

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

/// An observation row (with its id when copied, which keeps it).
pub(crate) async fn insert_observation(
    tx: &mut Tx<'_>,
    station: &str,
    id: Option<i64>,
    o: &ObservationRow,
) -> Result<(), sqlx::Error> {
    let sql = match id {
        None => {
            "INSERT INTO observations (station_id, run_id, at_ms, chainage_m, code, note, who) \
             VALUES ($1, $2, $3, $4, $5, $6, $7)"
        }
        Some(_) => {
            "INSERT INTO observations (station_id, run_id, at_ms, chainage_m, code, note, who, id) \
             VALUES ($1, $2, $3, $4, $5, $6, $7, $8) ON CONFLICT (station_id, id) DO NOTHING"
        }
    };
    let q = sqlx::query(sql)
        .bind(station)
        .bind(o.run_id)
        .bind(o.at_ms)
        .bind(o.chainage_m)
        .bind(&o.code)
        .bind(&o.note)
        .bind(&o.who);
    match id {
        None => q.execute(&mut **tx).await?,
        Some(id) => q.bind(id).execute(&mut **tx).await?,
    };
    Ok(())
}

/// A metre of a run's coverage (written again, it replaces what it was).
pub(crate) async fn upsert_coverage(
    tx: &mut Tx<'_>,
    station: &str,
    c: &CoverageRow,
) -> Result<(), sqlx::Error> {
    sqlx::query(
        "INSERT INTO run_coverage (station_id, run_id, segment, bin, cells, sweeps, jet_sweeps, strong_sweeps, \
         wall_sum_bar, travel_m, travel_s, rpm_sum, farthest_m, at_ms) \
         VALUES ($1, $2, $3, $4, $5, $6, $7, $8, $9, $10, $11, $12, $13, $14) \
         ON CONFLICT (station_id, run_id, segment, bin) DO UPDATE SET cells = excluded.cells, \
         sweeps = excluded.sweeps, jet_sweeps = excluded.jet_sweeps, strong_sweeps = excluded.strong_sweeps, \
         wall_sum_bar = excluded.wall_sum_bar, travel_m = excluded.travel_m, travel_s = excluded.travel_s, \
         rpm_sum = excluded.rpm_sum, farthest_m = excluded.farthest_m, at_ms = excluded.at_ms",
    )
    .bind(station)
    .bind(c.run_id)
    .bind(c.segment)
    .bind(c.bin)
    .bind(c.cells.clone())
    .bind(c.sweeps)
    .bind(c.jet_sweeps)
    .bind(c.strong_sweeps)
    .bind(c.wall_sum_bar)
    .bind(c.travel_m)
    .bind(c.travel_s)
    .bind(c.rpm_sum)
    .bind(c.farthest_m)
    .bind(c.at_ms)
    .execute(&mut **tx)
    .await?;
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
