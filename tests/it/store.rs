//! The store: migrations, recovery, recordings — a real SQLite file, real MCAP files read
//! back with the `mcap` crate.

use sqlx::Row;
use station::ids::{RunId, RunState};
use station::store::{MIGRATOR, Store};

/// SHA-256 of every applied migration. A changed file fails this test: migrations are never
/// edited once applied; add a new one (and its hash here) instead.
const APPLIED: &[(&str, &str)] = &[
    ("0001_missions_and_runs.sql", "11b3c561392babea6b57014ec7b6f00f7bdadd487b94526b3273657e07cabe68"),
    ("0002_events_and_audit.sql", "790dafd03f4145cc12a2257a4a0dfc9c26c5730360a8c81c2415cb03d1813ceb"),
    ("0003_history_and_recordings.sql", "8cd38af26dd691a7f81e7de3dd04227a23327fac68d4f9a702357978d3d18a85"),
    ("0004_run_stopped_state.sql", "87dddbf05bb7a43baa01c76fdfc4f58fb64d8631d2b517b55079461bfd3480d5"),
    ("0005_history_power_and_tools.sql", "8c86d4025fb608fcc2e9fea01c659dd408cf50d906d19744807c2b96aa31b066"),
    ("0006_recording_losses.sql", "19c523b1e10876ad55d07ecbbacc816bb3997b569bd4e1d147c9a5bbce43b390"),
    ("0007_station_id.sql", "9a01fd0fc5cfb3311a886ebd12948b505b758c6177dfd68126a483daa6e85b82"),
    ("0008_damaged_and_leases.sql", "06541a0a3ed6daea773307d1e3c54f288250c8c58604bbaf2659b825dd25ad5c"),
    ("0009_observations.sql", "6a9080d6e24cecca71becb2a3094be326f689771649bc535edea1bd21da5de74"),
    ("0010_jobs.sql", "7a57feacdb892b952e48aa77e49baee6ba3a449bcbdadd1b6cd3b492dfaf11d5"),
    ("0011_run_coverage.sql", "09ad180a776ec104c48f7ed3b18df5e8b036253a949d3d2dd9442d1de3b57078"),
];

/// The same for PostgreSQL's migrations (migrations/postgres/, in step with the above).
const PG_APPLIED: &[(&str, &str)] = &[
    ("0001_missions_and_runs.sql", "bb3eeaecc68aa0fa5d58bba423a799f4b983696f251d752750daedd1db088a9f"),
    ("0002_events_and_audit.sql", "d8ceeecf6e6556cb3ebcce6b9e554a72648006d1061123d28651fb1d812c4f37"),
    ("0003_history_and_recordings.sql", "1305dc8288cfaae6ebbf14d7379d93af792964fcd45d39037a8543f431f541ea"),
    ("0004_run_stopped_state.sql", "6b95fef61b0a33de19cab0e2ceabe66d1575eb13f862a1dd4e4b102b104671b3"),
    ("0005_history_power_and_tools.sql", "b105e24018e5783ce869e101988c709c6630bfd976084a948b475bd445907d5b"),
    ("0006_recording_losses.sql", "f097c1f6ebd836bed9b27ab92fd9e3052991931c114d70d6baf714377a36e18c"),
    ("0007_station_id.sql", "248b838b9d4ec0a4c3450d09d6e00963948bb2fd36d19030a83e7bcdd5ee2a51"),
    ("0008_damaged_and_leases.sql", "33d6e7fbf3d351ae8d90e632814a95885fbcd25270cb99c336f2bf2584064075"),
    ("0009_observations.sql", "09b3d4c9ecbfd70053f3bc0c491e8f568c93dac586f390065e635e3931e404e2"),
    ("0010_jobs.sql", "3c21c1234b8c62224b0fa361f7ec45ae440f80cc9bb181015dc7a623843dc6e5"),
    ("0011_run_coverage.sql", "f1f6123839c26ab1fd1e881a28fd0ea95771cbca4beb0efc75a256428e629fea"),
];

#[test]
fn migrations_are_never_edited() {
    check_applied(concat!(env!("CARGO_MANIFEST_DIR"), "/../migrations"), APPLIED);
    check_applied(concat!(env!("CARGO_MANIFEST_DIR"), "/../migrations/postgres"), PG_APPLIED);
}

fn check_applied(dir: &str, applied: &[(&str, &str)]) {
    let mut files: Vec<String> = std::fs::read_dir(dir)
        .unwrap()
        .filter_map(|e| e.ok()?.file_name().into_string().ok())
        .filter(|n| n.ends_with(".sql"))
        .collect();
    files.sort();
    let listed: Vec<&str> = applied.iter().map(|(f, _)| *f).collect();
    assert_eq!(files, listed, "every migration is listed here with its hash");
    for (file, want) in applied {
        let bytes = std::fs::read(format!("{dir}/{file}")).unwrap();
        let got = sha256(&bytes);
        assert_eq!(&got, want, "{file} changed after it was applied");
    }
}

fn sha256(b: &[u8]) -> String {
    use sha2::Digest;
    sha2::Sha256::digest(b).iter().map(|x| format!("{x:02x}")).collect()
}

async fn tables(pool: &sqlx::AnyPool) -> Vec<String> {
    sqlx::query("SELECT name FROM sqlite_master WHERE type = 'table' AND name NOT LIKE '\\_%' ESCAPE '\\' AND name NOT LIKE 'sqlite%' ORDER BY name")
        .fetch_all(pool)
        .await
        .unwrap()
        .iter()
        .map(|r| r.get::<String, _>(0))
        .collect()
}

#[tokio::test]
async fn migrations_apply_to_an_empty_database_and_from_every_earlier_one() {
    let all = MIGRATOR.iter().count();
    assert_eq!(all, APPLIED.len());
    let want = {
        let dir = tempfile::tempdir().unwrap();
        let (s, _) = Store::open(&dir.path().join("fresh.db")).await.unwrap();
        tables(&s.pool).await
    };
    assert_eq!(
        want,
        [
            "audit",
            "events",
            "jobs",
            "missions",
            "observations",
            "pipelines",
            "recordings",
            "run_coverage",
            "runs",
            "station_leases",
            "telemetry_1hz"
        ]
    );
    for upto in 1..all {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join(format!("at-{upto}.db"));
        // A database as an older station left it: only the first `upto` migrations.
        {
            let opts = sqlx::sqlite::SqliteConnectOptions::new().filename(&path).create_if_missing(true);
            let pool = sqlx::SqlitePool::connect_with(opts).await.unwrap();
            let mut older = sqlx::migrate::Migrator::new(std::path::Path::new(concat!(
                env!("CARGO_MANIFEST_DIR"),
                "/../migrations"
            )))
            .await
            .unwrap();
            older.migrations = std::borrow::Cow::Owned(MIGRATOR.iter().take(upto).cloned().collect());
            older.run(&pool).await.unwrap();
            pool.close().await;
        }
        let (s, _) = Store::open(&path).await.unwrap();
        assert_eq!(tables(&s.pool).await, want, "from migration {upto}");
    }
}

#[tokio::test]
async fn a_run_left_running_is_marked_interrupted_at_the_next_start() {
    let dir = tempfile::tempdir().unwrap();
    let db = dir.path().join("s.db");
    {
        let (s, _) = Store::open(&db).await.unwrap();
        s.record(station::store::Record::RunStarted {
            id: RunId(1),
            mission_id: None,
            steps_json: "[]".into(),
            at_ms: 10,
        });
        s.record(station::store::Record::RunStarted {
            id: RunId(2),
            mission_id: None,
            steps_json: "[]".into(),
            at_ms: 20,
        });
        s.record(station::store::Record::RunState {
            run_id: RunId(1),
            state: RunState::Completed,
            checkpoint_json: "{}".into(),
            at_ms: 30,
            ended: true,
        });
        s.flush().await.unwrap();
    }
    let (s, _) = Store::open(&db).await.unwrap();
    let interrupted = s.recover(40).await.unwrap();
    assert_eq!(interrupted.iter().map(|r| r.id).collect::<Vec<_>>(), [RunId(2)]);
    let runs = s.runs().await.unwrap();
    assert_eq!(
        runs.iter().map(|r| (r.id, r.state)).collect::<Vec<_>>(),
        [(RunId(2), RunState::Interrupted), (RunId(1), RunState::Completed)]
    );
    assert_eq!(runs[1].ended_at_ms, Some(30));
}
