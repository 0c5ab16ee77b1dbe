//! The recorder's throughput: `cargo bench -p station --bench recorder`.
//!
//! 1. MCAP: telemetry samples converted to their JSON form and written through the recorder
//!    thread (zstd chunks, 1 s flushes) as fast as they are offered; messages/s written and
//!    dropped, bytes per message.
//! 2. SQLite: 1 Hz summary rows (and events) through the batching writer; rows/s committed.
//! 3. The operating point: 50 Hz telemetry for 60 s of (simulated) time, bytes per hour.

use station::recorder::{Recorder, RecorderConfig};
use station::store::{EventRow, Record, Store, SummaryRow};
use std::time::Instant;

fn mcap(n: u64, dir: &std::path::Path) -> (f64, u64, u64, u64) {
    let rec = Recorder::start(RecorderConfig { queue: 65_536, ..Default::default() });
    let path = dir.join(format!("bench-{n}.mcap"));
    rec.open(path.clone());
    let t = protocol::vectors::telemetry();
    let start = Instant::now();
    for i in 0..n {
        let mut s = t;
        s.robot_time = protocol::Micros(i * 20_000);
        s.odometry_m = i as f32 * 0.001;
        let ns = i * 20_000_000;
        rec.telemetry(ns, &s);
    }
    let bytes = rec.close_and_wait().unwrap().bytes;
    let wall = start.elapsed().as_secs_f64();
    let h = rec.health();
    (wall, h.written, h.lost, bytes)
}

async fn sqlite(n: i64, dir: &std::path::Path) -> f64 {
    let (store, _) = Store::open(&dir.join("bench.db")).await.unwrap();
    store.record(Record::RunStarted {
        id: station::ids::RunId(1),
        mission_id: None,
        steps_json: "[]".into(),
        at_ms: 0,
    });
    let start = Instant::now();
    for i in 0..n {
        let row = SummaryRow {
            run_id: station::ids::RunId(1),
            at_ms: i * 1000,
            chainage_m: i as f64 * 0.08,
            speed_m_min: 5.0,
            tension_n: Some(150.0),
            payout_m: Some(i as f64 * 0.08),
            traction_n: Some(6865.0),
            load_n: Some(2000.0),
            margin_n: Some(4865.0),
            slip_ratio: 0.01,
            pitch_deg: 0.0,
            roll_deg: 0.0,
            supply_voltage_v: Some(370.0),
            supply_power_w: Some(2400.0),
            arm_rpm: Some(20.0),
            jet_pressure_bar: Some(150.0),
        };
        while !store.record(Record::Summary(row.clone())) {
            tokio::task::yield_now().await;
        }
        if i % 10 == 0 {
            let e = EventRow {
                run_id: Some(station::ids::RunId(1)),
                at_ms: i * 1000,
                source: "station".into(),
                kind: "bench".into(),
                phase: "info".into(),
                severity: "info".into(),
                reason: "bench".into(),
            };
            while !store.record(Record::Event(e.clone())) {
                tokio::task::yield_now().await;
            }
        }
    }
    store.flush().await.unwrap();
    let wall = start.elapsed().as_secs_f64();
    assert_eq!(store.count("telemetry_1hz").await.unwrap(), n);
    wall
}

fn main() {
    let dir = tempfile::tempdir().unwrap();
    let n = 200_000;
    let (wall, written, dropped, bytes) = mcap(n, dir.path());
    println!(
        "mcap, offered flat out: {n} telemetry messages in {wall:.2} s = {:.0} msg/s written ({written} written, {dropped} dropped), {:.1} bytes/message",
        written as f64 / wall,
        bytes as f64 / written.max(1) as f64
    );
    // 50 Hz for an hour of samples: the file size per hour at the operating rate.
    let per_hour = 50 * 3600;
    let (_, written, dropped, bytes) = mcap(per_hour, dir.path());
    println!(
        "mcap, one hour of 50 Hz telemetry ({per_hour} messages): {:.1} MB ({written} written, {dropped} dropped)",
        bytes as f64 / 1e6
    );
    let rt = tokio::runtime::Runtime::new().unwrap();
    let rows = 100_000;
    let wall = rt.block_on(sqlite(rows, dir.path()));
    println!(
        "sqlite, 1 Hz summary rows (+ an event every 10): {rows} rows in {wall:.2} s = {:.0} rows/s",
        rows as f64 / wall
    );
}
