//! The store on both backends, and the fleet sync: a real SQLite file and a real PostgreSQL
//! (Debian's, started by the README's test command, which gives its URL in
//! `STATION_TEST_POSTGRES_URL`; each test makes its own database and drops it).

use crate::harness::{Proc, station, until};
use sqlx::Row;
use station::ids::{MissionId, RecordingState, RunId, RunState};
use station::store::sync::{Progress, sync};
use station::store::{AuditRow, EventRow, Record, Store, SummaryRow};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

/// A fresh PostgreSQL database of this test's: its URL, dropped with the guard.
pub(crate) struct PgDb {
    admin: String,
    name: String,
    pub(crate) url: String,
}

impl PgDb {
    pub(crate) async fn new(tag: &str) -> PgDb {
        let admin = std::env::var("STATION_TEST_POSTGRES_URL").expect(
            "STATION_TEST_POSTGRES_URL is not set: the README's test command (scripts/test) starts \
             PostgreSQL and sets it",
        );
        let nanos =
            std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).unwrap().subsec_nanos();
        let name = format!("station_{tag}_{}_{nanos}", std::process::id());
        let mut c =
            <sqlx::PgConnection as sqlx::Connection>::connect(&admin).await.expect("the test PostgreSQL");
        sqlx::raw_sql(sqlx::AssertSqlSafe(format!("CREATE DATABASE {name}"))).execute(&mut c).await.unwrap();
        let base = admin.rsplit_once('/').unwrap().0;
        PgDb { url: format!("{base}/{name}"), admin, name }
    }

    pub(crate) async fn drop_now(self) {
        let mut c = <sqlx::PgConnection as sqlx::Connection>::connect(&self.admin).await.unwrap();
        let _ =
            sqlx::raw_sql(sqlx::AssertSqlSafe(format!("DROP DATABASE IF EXISTS {} WITH (FORCE)", self.name)))
                .execute(&mut c)
                .await;
    }
}

/// The same records written to a store, read back as the API reads them.
async fn write_and_read(store: &Store) -> serde_json::Value {
    let pipeline = store.create_pipeline("main 7", "name = \"main 7\"", 1_000).await.unwrap();
    let mission = store.create_mission("to 100 m", pipeline, "[]", 1_001).await.unwrap();
    assert_eq!(store.next_run_id().await.unwrap(), RunId(1));
    store.record(Record::RunStarted {
        id: RunId(1),
        mission_id: Some(mission),
        steps_json: "[]".into(),
        at_ms: 2_000,
    });
    store.record(Record::RunStarted {
        id: RunId(2),
        mission_id: None,
        steps_json: "[{}]".into(),
        at_ms: 2_500,
    });
    for (i, sev) in ["info", "warning", "critical"].iter().enumerate() {
        store.record(Record::Event(EventRow {
            run_id: Some(RunId(1)),
            at_ms: 2_100 + i as i64,
            source: "station".into(),
            kind: "slip".into(),
            phase: "raised".into(),
            severity: (*sev).into(),
            reason: format!("slip {i}"),
        }));
    }
    store.record(Record::Audit(AuditRow {
        at_ms: 2_200,
        who: "ops".into(),
        action: "drive".into(),
        detail: "{\"speed_m_min\":2.0}".into(),
        result: "done".into(),
    }));
    let summary = |at_ms: i64, chainage_m: f64| SummaryRow {
        run_id: RunId(1),
        at_ms,
        chainage_m,
        speed_m_min: 3.0,
        tension_n: Some(120.5),
        payout_m: None,
        traction_n: Some(9000.0),
        load_n: Some(1200.0),
        margin_n: Some(7800.0),
        slip_ratio: 0.01,
        pitch_deg: 0.5,
        roll_deg: -0.25,
        supply_voltage_v: Some(398.5),
        supply_power_w: None,
        arm_rpm: Some(30.0),
        jet_pressure_bar: None,
    };
    store.record(Record::Summary(summary(3_000, 1.0)));
    // The same second again replaces it.
    store.record(Record::Summary(summary(3_000, 1.5)));
    store.record(Record::Summary(summary(4_000, 2.0)));
    store.record(Record::RecordingOpened { run_id: RunId(1), path: "/r/run-1.mcap".into(), at_ms: 2_000 });
    store.record(Record::RecordingOpened { run_id: RunId(1), path: "/r/run-1.mcap".into(), at_ms: 2_001 });
    store.record(Record::RecordingClosed {
        path: "/r/run-1.mcap".into(),
        at_ms: 5_000,
        bytes: 4096,
        state: RecordingState::Closed,
        messages: Some(250),
        lost_messages: Some(0),
    });
    store.record(Record::RunState {
        run_id: RunId(1),
        state: RunState::Completed,
        checkpoint_json: "{\"step\":1}".into(),
        at_ms: 5_000,
        ended: true,
    });
    store.flush().await.unwrap();
    let recovered = store.recover(6_000).await.unwrap();
    assert_eq!(recovered.len(), 1, "run 2 was left running");
    assert_eq!((recovered[0].id, recovered[0].state), (RunId(2), RunState::Interrupted));
    let recording = store.recordings(RunId(1)).await.unwrap();
    assert_eq!(recording.len(), 1, "a file opened twice is one row: {recording:?}");
    serde_json::json!({
        "runs": store.runs().await.unwrap(),
        "run1": store.run(RunId(1)).await.unwrap(),
        "next_run": store.next_run_id().await.unwrap(),
        "pipelines": store.pipelines().await.unwrap().iter().map(|p| (p.id.0, p.name.clone(), p.created_at_ms)).collect::<Vec<_>>(),
        "missions": store.missions().await.unwrap().iter().map(|m| (m.id.0, m.name.clone(), m.pipeline_id.map(|p| p.0))).collect::<Vec<_>>(),
        "ad_hoc": store.mission(MissionId(2)).await.unwrap().map(|m| m.name),
        "events_warning": store.events(0, i64::MAX, "warning").await.unwrap(),
        "run_events": store.run_events(RunId(1)).await.unwrap().len(),
        "audit": store.audit(0, i64::MAX).await.unwrap(),
        "history": store.history(RunId(1)).await.unwrap(),
        "recordings": recording.iter().map(|r| (r.id.0, r.path.clone(), r.bytes, r.state, r.messages)).collect::<Vec<_>>(),
        "open": store.open_recordings().await.unwrap().len(),
        "counts": [store.count("events").await.unwrap(), store.count("telemetry_1hz").await.unwrap()],
    })
}

#[tokio::test]
async fn the_store_reads_back_what_it_wrote_on_sqlite_and_on_postgresql_alike() {
    let dir = tempfile::tempdir().unwrap();
    let (sqlite, _w) = Store::open_sqlite(&dir.path().join("station.db"), "crew-1").await.unwrap();
    let on_sqlite = write_and_read(&sqlite).await;
    let pg = PgDb::new("store").await;
    let (postgres, _w) = Store::connect(&pg.url, "crew-1").await.unwrap();
    let on_postgres = write_and_read(&postgres).await;
    // What the API would serve: the same on both, and what was written.
    assert_eq!(on_sqlite, on_postgres);
    let v = &on_postgres;
    assert_eq!(v["runs"][0]["id"], 2);
    assert_eq!(v["run1"]["state"], "completed");
    assert_eq!(v["run1"]["ended_at_ms"], 5_000);
    assert_eq!(v["next_run"], 3);
    assert_eq!(v["ad_hoc"], "ad hoc");
    assert_eq!(v["events_warning"].as_array().unwrap().len(), 2, "warning and worse");
    assert_eq!(v["history"][0]["chainage_m"], 1.5, "the second written again replaced the first");
    assert_eq!(v["history"].as_array().unwrap().len(), 2);
    assert_eq!(v["recordings"][0][3], "closed");
    assert_eq!(v["counts"], serde_json::json!([3, 2]));

    // Two stations in one fleet database: each sees its own rows only.
    let (other, _w) = Store::connect(&pg.url, "crew-2").await.unwrap();
    assert!(other.runs().await.unwrap().is_empty(), "crew-2 sees none of crew-1's runs");
    assert_eq!(other.next_run_id().await.unwrap(), RunId(1));
    other.record(Record::RunStarted { id: RunId(1), mission_id: None, steps_json: "[]".into(), at_ms: 9 });
    other.flush().await.unwrap();
    assert_eq!(other.runs().await.unwrap().len(), 1);
    assert_eq!(postgres.runs().await.unwrap().len(), 2, "crew-1's runs unchanged");
    drop((postgres, other));
    pg.drop_now().await;
}

#[tokio::test]
async fn both_backends_have_the_same_migrations_and_schema() {
    let names = |dir: &str| -> Vec<String> {
        let mut v: Vec<String> = std::fs::read_dir(dir)
            .unwrap()
            .filter_map(|e| e.ok()?.file_name().into_string().ok())
            .filter(|n| n.ends_with(".sql"))
            .collect();
        v.sort();
        v
    };
    let root = concat!(env!("CARGO_MANIFEST_DIR"), "/../migrations");
    assert_eq!(
        names(root),
        names(&format!("{root}/postgres")),
        "a migration for each backend, file for file"
    );

    let dir = tempfile::tempdir().unwrap();
    let (sqlite, _w) = Store::open(&dir.path().join("station.db")).await.unwrap();
    let pg = PgDb::new("schema").await;
    let (postgres, _w) = Store::connect(&pg.url, "station").await.unwrap();
    let mut on_sqlite = std::collections::BTreeMap::<String, Vec<String>>::new();
    for t in station::store::TABLES {
        let rows = sqlx::query(sqlx::AssertSqlSafe(format!("SELECT name FROM pragma_table_info('{t}')")))
            .fetch_all(&sqlite.pool)
            .await
            .unwrap();
        let mut cols: Vec<String> = rows.iter().map(|r| r.get::<String, _>(0)).collect();
        cols.sort();
        on_sqlite.insert(t.to_owned(), cols);
    }
    let mut on_postgres = std::collections::BTreeMap::<String, Vec<String>>::new();
    let rows = sqlx::query(
        "SELECT table_name::text, column_name::text FROM information_schema.columns \
         WHERE table_schema = 'public' AND table_name NOT LIKE '\\_sqlx%' ORDER BY table_name, column_name",
    )
    .fetch_all(&postgres.pool)
    .await
    .unwrap();
    for r in rows {
        on_postgres.entry(r.get::<String, _>(0)).or_default().push(r.get::<String, _>(1));
    }
    assert_eq!(on_sqlite, on_postgres, "the same tables and columns on both");
    assert!(on_sqlite["runs"].contains(&"station_id".to_owned()));
    drop(postgres);
    pg.drop_now().await;
}

/// A TCP relay to PostgreSQL that the test can cut: open connections die, new ones are
/// closed at once (as a server gone away), until it is healed.
pub(crate) struct Relay {
    pub(crate) port: u16,
    cut: Arc<AtomicBool>,
    conns: Arc<std::sync::Mutex<Vec<tokio::task::AbortHandle>>>,
}

impl Relay {
    pub(crate) async fn start(to: std::net::SocketAddr) -> Relay {
        let l = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
        let port = l.local_addr().unwrap().port();
        let cut = Arc::new(AtomicBool::new(false));
        let conns: Arc<std::sync::Mutex<Vec<tokio::task::AbortHandle>>> = Default::default();
        let (c2, k2) = (cut.clone(), conns.clone());
        tokio::spawn(async move {
            loop {
                let Ok((mut inbound, _)) = l.accept().await else { return };
                if c2.load(Ordering::SeqCst) {
                    drop(inbound);
                    continue;
                }
                let t = tokio::spawn(async move {
                    let Ok(mut out) = tokio::net::TcpStream::connect(to).await else { return };
                    let _ = tokio::io::copy_bidirectional(&mut inbound, &mut out).await;
                });
                k2.lock().unwrap().push(t.abort_handle());
            }
        });
        Relay { port, cut, conns }
    }

    pub(crate) fn cut(&self) {
        self.cut.store(true, Ordering::SeqCst);
        for c in self.conns.lock().unwrap().drain(..) {
            c.abort();
        }
    }

    /// New connections go through again.
    pub(crate) fn heal(&self) {
        self.cut.store(false, Ordering::SeqCst);
    }

    /// The URL `url` (of the server behind it) through the relay.
    pub(crate) async fn relaying(url: &str) -> (Relay, String) {
        let u: url::Url = url.parse().unwrap();
        let addr = tokio::net::lookup_host((u.host_str().unwrap(), u.port().unwrap_or(5432)))
            .await
            .unwrap()
            .next()
            .unwrap();
        let relay = Relay::start(addr).await;
        let relayed = url.replace(&format!(":{}/", addr.port()), &format!(":{}/", relay.port));
        (relay, relayed)
    }
}

/// Two missions run to completion by a real station process in --sim, one after the other.
async fn two_finished_runs(data: &std::path::Path) {
    let mission = data.parent().unwrap().join("mission.json");
    std::fs::write(&mission, r#"[{"kind": "advance", "to_m": 1.5, "speed_m_min": 5}]"#).unwrap();
    for run in 1..=2 {
        let args =
            ["--sim", "--speedup", "10", "--station-id", "crew-test", "--mission", mission.to_str().unwrap()];
        let (mut p, url): (Proc, String) = station(&args, data).await;
        until(&url, Duration::from_secs(60), &format!("run {run} completed"), |s| {
            s["control"]["mission"]["state"] == "completed"
        })
        .await;
        let pid = p.child.id().unwrap();
        let _ = std::process::Command::new("kill").arg("-TERM").arg(pid.to_string()).status();
        let exit =
            tokio::time::timeout(Duration::from_secs(20), p.child.wait()).await.expect("stopped in 20 s");
        assert!(exit.unwrap().success());
    }
}

#[tokio::test]
#[ignore = "two stations running missions, then the syncs: one at a time with the load tests (scripts/test)"]
async fn sync_copies_finished_runs_and_their_recordings_resumes_after_a_cut_and_then_copies_nothing() {
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("data");
    two_finished_runs(&data).await;
    let archive = dir.path().join("archive");
    let pg = PgDb::new("sync").await;
    let url: url::Url = pg.url.parse().unwrap();
    let pg_addr = tokio::net::lookup_host((url.host_str().unwrap(), url.port().unwrap_or(5432)))
        .await
        .unwrap()
        .next()
        .unwrap();

    let field = format!("sqlite://{}?mode=rw", data.join("station.db").display());
    let (local, _w) = Store::connect(&field, "crew-test").await.unwrap();
    let runs = local.runs().await.unwrap();
    assert_eq!(
        runs.iter().map(|r| (r.id.0, r.state)).collect::<Vec<_>>(),
        [(2, RunState::Completed), (1, RunState::Completed)]
    );

    // First attempt through a relay that is cut once run 2's files are archived, before
    // its rows are written.
    let relay = Relay::start(pg_addr).await;
    let relayed = pg.url.replace(&format!(":{}/", pg_addr.port()), &format!(":{}/", relay.port));
    let (fleet, _w) = Store::connect(&relayed, "crew-test").await.unwrap();
    let mut on = |p: Progress<'_>| {
        if let Progress::FileArchived { run_id: RunId(2), .. } = p {
            relay.cut();
        }
    };
    let recordings = data.join("recordings");
    let e = sync(&local, &fleet, &archive, &recordings, &mut on).await.unwrap_err();
    println!("sync cut: {e}");
    assert_eq!(e.done.runs_copied, 1, "run 1 was copied before the cut: {e}");
    assert!(e.what.contains("fleet database"), "{e}");
    drop(fleet);

    // In the fleet database: run 1, whole; nothing of run 2.
    let (direct, _w) = Store::connect(&pg.url, "crew-test").await.unwrap();
    let fleet_runs = direct.runs().await.unwrap();
    assert_eq!(fleet_runs.iter().map(|r| r.id.0).collect::<Vec<_>>(), [1]);
    assert!(direct.history(RunId(2)).await.unwrap().is_empty());
    assert!(direct.run_events(RunId(2)).await.unwrap().is_empty());

    // Resumed: run 2 only, its archived files not copied again.
    let mut quiet = |_: Progress<'_>| {};
    let second = sync(&local, &direct, &archive, &recordings, &mut quiet).await.unwrap();
    println!("sync resumed: {second}");
    assert_eq!((second.runs_copied, second.runs_present), (1, 1), "{second}");
    assert_eq!(second.files_copied, 0, "run 2's files were whole in the archive already: {second}");
    assert!(second.files_present >= 1, "{second}");

    // Everything of both runs is there, as the field station has it.
    for run in [RunId(1), RunId(2)] {
        let (a, b) = (local.run(run).await.unwrap().unwrap(), direct.run(run).await.unwrap().unwrap());
        assert_eq!(a, b, "run {run}");
        let (a, b) = (local.history(run).await.unwrap(), direct.history(run).await.unwrap());
        assert!(!a.is_empty(), "run {run} has a history");
        assert_eq!(a, b, "run {run}'s history");
        assert_eq!(
            local.run_events(run).await.unwrap(),
            direct.run_events(run).await.unwrap(),
            "run {run}'s events"
        );
        let (a, b) = (local.recordings(run).await.unwrap(), direct.recordings(run).await.unwrap());
        assert!(!a.is_empty(), "run {run} was recorded");
        assert_eq!(a.len(), b.len());
        for (ra, rb) in a.iter().zip(&b) {
            assert_eq!((ra.id, ra.bytes, ra.messages, ra.state), (rb.id, rb.bytes, rb.messages, rb.state));
            let archived = std::path::Path::new(&rb.path);
            assert!(archived.starts_with(archive.join("crew-test")), "{}", rb.path);
            let name = archived.file_name().unwrap();
            let original = std::fs::read(recordings.join(name)).unwrap();
            assert_eq!(std::fs::read(archived).unwrap(), original, "{} archived whole", rb.path);
            mcap::Summary::read(&original).unwrap().expect("a finished MCAP");
        }
    }
    assert!(direct.count("audit").await.unwrap() > 0, "the commands of the runs");
    let leftovers: Vec<_> = std::fs::read_dir(archive.join("crew-test"))
        .unwrap()
        .filter_map(|e| e.ok()?.file_name().into_string().ok())
        .filter(|n| n.ends_with(".part"))
        .collect();
    assert!(leftovers.is_empty(), "{leftovers:?}");

    // A second sync (the command an operator runs) copies nothing.
    let out = std::process::Command::new(crate::harness::bin("station"))
        .args([
            "sync",
            "--to",
            &pg.url,
            "--archive",
            archive.to_str().unwrap(),
            "--data-dir",
            data.to_str().unwrap(),
        ])
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    println!("station sync: {stdout}{}", String::from_utf8_lossy(&out.stderr));
    assert!(out.status.success());
    assert!(
        stdout.contains("synced station crew-test: 0 runs copied (0 rows), 2 already in the fleet database; 0 files archived (0 bytes), 0 already there"),
        "{stdout}"
    );
    let total: i64 =
        sqlx::query("SELECT COUNT(*) FROM telemetry_1hz").fetch_one(&direct.pool).await.unwrap().get(0);
    assert_eq!(total, local.count("telemetry_1hz").await.unwrap(), "no row twice");

    // Another station database whose run 1 is not the fleet's run 1 (made anew, or a second
    // station given the same id): refused, not passed over as already there.
    let other = tempfile::tempdir().unwrap();
    let (anew, _w) = Store::open_sqlite(&other.path().join("station.db"), "crew-test").await.unwrap();
    anew.record(Record::RunStarted { id: RunId(1), mission_id: None, steps_json: "[]".into(), at_ms: 7 });
    anew.record(Record::RunState {
        run_id: RunId(1),
        state: RunState::Completed,
        checkpoint_json: "{}".into(),
        at_ms: 8,
        ended: true,
    });
    anew.flush().await.unwrap();
    let e = sync(&anew, &direct, &archive, other.path(), &mut quiet).await.unwrap_err();
    assert!(e.what.contains("is another run"), "{e}");
    // Runs with the default id, which every station without one shares: refused.
    let (unnamed, _w) = Store::open(&other.path().join("unnamed.db")).await.unwrap();
    let (fleet_default, _w) = Store::connect(&pg.url, "station").await.unwrap();
    let e = sync(&unnamed, &fleet_default, &archive, other.path(), &mut quiet).await.unwrap_err();
    assert!(e.what.contains("--station-id"), "{e}");
    // A field file opened with another station's id is refused, never relabelled.
    let e = Store::open_sqlite(&data.join("station.db"), "crew-9").await.err().expect("refused");
    assert!(e.to_string().contains("crew-test"), "{e}");
    drop((fleet_default, anew));
    drop(direct);
    pg.drop_now().await;
}
