//! The station's disk fills mid-run: a real tmpfs of a few megabytes under the data
//! directory, filled by a file until the kernel says ENOSPC, emptied again. Nothing recorded
//! is lost, no operator command is lost, a start is refused with the reason, and the alarm
//! names what waits to be written.

use crate::harness::*;
use serde_json::{Value, json};
use std::path::{Path, PathBuf};
use std::time::Duration;

/// A tmpfs mounted for the test, unmounted when dropped.
struct Tmpfs(PathBuf);

impl Tmpfs {
    fn mount(at: &Path, size: &str) -> Tmpfs {
        std::fs::create_dir_all(at).unwrap();
        let out = std::process::Command::new("mount")
            .args(["-t", "tmpfs", "-o", &format!("size={size},mode=0700"), "tmpfs"])
            .arg(at)
            .output()
            .expect("running mount");
        assert!(
            out.status.success(),
            "this test mounts a real tmpfs to fill (it runs as root, as the test command does): {}",
            String::from_utf8_lossy(&out.stderr)
        );
        Tmpfs(at.to_owned())
    }
}

impl Drop for Tmpfs {
    fn drop(&mut self) {
        let _ = std::process::Command::new("umount").arg("-l").arg(&self.0).status();
    }
}

/// Fill the file system holding `path` with it until the kernel refuses (ENOSPC).
fn fill(path: &Path) -> u64 {
    use std::io::Write;
    let mut f = std::fs::File::create(path).unwrap();
    let chunk = vec![0xa5u8; 16 * 1024];
    let mut n = 0u64;
    loop {
        match f.write(&chunk) {
            Ok(0) => break,
            Ok(k) => n += k as u64,
            Err(e) if e.raw_os_error() == Some(28) => break,
            Err(e) => panic!("filling the disk: {e}"),
        }
    }
    let _ = f.sync_all();
    n
}

async fn call(method: reqwest::Method, url: &str, path: &str, body: Option<Value>) -> (u16, Value) {
    let mut r =
        reqwest::Client::new().request(method, format!("{url}/api/v1{path}")).bearer_auth(token_for(url));
    if let Some(b) = body {
        r = r.json(&b);
    }
    let r = r.send().await.unwrap();
    let status = r.status().as_u16();
    (status, r.json().await.unwrap_or(Value::Null))
}

fn alarm<'a>(s: &'a Value, kind: &str) -> Option<&'a Value> {
    s["control"]["alarms"].as_array()?.iter().find(|a| a["kind"] == kind)
}

#[tokio::test]
async fn a_full_disk_loses_no_record_and_no_operator_command_and_refuses_a_start_with_the_reason() {
    use reqwest::Method as M;
    let dir = tempfile::tempdir().unwrap();
    let disk = Tmpfs::mount(&dir.path().join("disk"), "6m");
    let data = disk.0.join("data");
    let (_station, url) = station(&["--sim", "--speedup", "2"], &data).await;
    until(&url, Duration::from_secs(20), "the link up", |s| link_state(s) == "up").await;
    let (s, pipelines) = call(M::GET, &url, "/pipelines", None).await;
    assert_eq!(s, 200, "{pipelines}");
    let pipeline = pipelines.as_array().and_then(|p| p.first()).expect("the sim's pipeline")["id"].clone();
    let steps = json!([{"kind": "advance", "to_m": 300.0, "speed_m_min": 5}]);
    let (s, m) = call(
        M::POST,
        &url,
        "/missions",
        Some(json!({"name": "long", "pipeline_id": pipeline, "steps": steps})),
    )
    .await;
    assert_eq!(s, 201, "{m}");
    let mission = m["id"].as_i64().unwrap();
    let (s, b) = call(M::POST, &url, "/control/lease", Some(json!({"reason": "full-disk test"}))).await;
    assert_eq!(s, 200, "{b}");
    let (s, b) = call(M::POST, &url, &format!("/missions/{mission}/start"), None).await;
    assert_eq!(s, 200, "{b}");
    let run = b["run_id"].as_i64().unwrap();
    until(&url, Duration::from_secs(20), "the run under way", |s| {
        s["telemetry"]["odometry_m"].as_f64().unwrap_or(0.0) > 0.5
    })
    .await;

    // The disk fills under the running mission: the writer says why and what waits.
    let filler = disk.0.join("filler");
    let filled = fill(&filler);
    let (s, _) = until(&url, Duration::from_secs(30), "database writes failing, with the alarm", |s| {
        s["store"]["error"].is_string() && alarm(s, "database").is_some()
    })
    .await;
    let reason = alarm(&s, "database").unwrap()["reason"].as_str().unwrap().to_owned();
    eprintln!("disk filled with {filled} bytes; alarm: {reason}");
    assert!(reason.contains("full") && reason.contains("waiting to be written: "), "{reason}");
    assert_eq!(metric(&url, "station_store_failed").await, 1.0);

    // An abort given while the disk is full stops the robot and is not lost.
    let (s, b) = call(M::POST, &url, &format!("/runs/{run}/abort"), None).await;
    assert_eq!(s, 200, "{b}");
    until(&url, Duration::from_secs(10), "the mission aborted and the robot standing", |s| {
        s["control"]["mission"]["state"] == "aborted" && s["telemetry"]["speed_m_min"].as_f64() == Some(0.0)
    })
    .await;
    let (s, _) = until(&url, Duration::from_secs(10), "the run's state waiting", |s| {
        s["store"]["waiting"]["runs"].as_u64().unwrap_or(0) > 0
    })
    .await;
    eprintln!("waiting while full: {}", s["store"]["waiting"]);

    // A start while full is refused with the reason, and nothing drives.
    let (s, b) = call(M::POST, &url, &format!("/missions/{mission}/start"), None).await;
    assert_eq!((s, b["code"].as_str()), (507, Some("storage")), "{b}");
    assert!(b["reason"].as_str().unwrap().contains("no run was started"), "{b}");
    let st = status(&url).await.unwrap();
    assert_eq!(st["control"]["mission"]["state"], "aborted", "{st}");

    // Space returns: everything kept is written, in order, and nothing was lost.
    std::fs::remove_file(&filler).unwrap();
    let (s, _) = until(&url, Duration::from_secs(20), "the writer caught up", |s| {
        s["store"]["error"].is_null() && s["store"]["waiting"].as_object().is_some_and(|w| w.is_empty())
    })
    .await;
    assert!(s["store"]["lost"].as_object().unwrap().values().all(|n| n == 0), "{}", s["store"]);
    let (_, r) = call(M::GET, &url, &format!("/runs/{run}"), None).await;
    assert_eq!(r["run"]["state"], "aborted", "the abort given while full reached the books: {r}");
    let (_, audit) = call(M::GET, &url, "/audit", None).await;
    let actions: Vec<(String, String)> = audit
        .as_array()
        .unwrap()
        .iter()
        .map(|a| {
            (a["action"].as_str().unwrap_or("").to_owned(), a["result"].as_str().unwrap_or("").to_owned())
        })
        .collect();
    assert!(actions.iter().any(|(a, r)| a == "abort" && r == "accepted"), "{actions:?}");
    assert!(
        actions.iter().any(|(a, r)| a == "start_mission" && r.contains("no run was started")),
        "{actions:?}"
    );
    let (_, events) = call(M::GET, &url, "/events?severity=warning", None).await;
    assert!(
        events.as_array().unwrap().iter().any(|e| e["kind"] == "database" && e["run_id"] == run),
        "the alarm is in the run's events: {events}"
    );

    // The alarm ends by itself once everything that waited is written (issue 24), saying so.
    let (s, _) = until(&url, Duration::from_secs(20), "the database alarm over", |s| {
        !s["control"]["alarms"].as_array().is_some_and(|a| a.iter().any(|x| x["kind"] == "database"))
    })
    .await;
    assert!(
        s["alarm_log"].as_array().unwrap().iter().any(|a| a["kind"] == "database" && a["phase"] == "cleared"),
        "{}",
        s["alarm_log"]
    );
    // The next run starts and drives with its rows written (no foreign key left dangling).
    let (s, b) = call(M::POST, &url, &format!("/missions/{mission}/start"), None).await;
    assert_eq!(s, 200, "{b}");
    let run2 = b["run_id"].as_i64().unwrap();
    assert_eq!(run2, run + 1);
    until(&url, Duration::from_secs(20), "the second run under way", |s| {
        s["control"]["mission"]["state"] == "running"
    })
    .await;
    let (_, r) = call(M::GET, &url, &format!("/runs/{run2}"), None).await;
    assert_eq!(r["run"]["state"], "running", "{r}");
    assert_eq!(metric(&url, "station_store_lost_records_total{table=\"events\"}").await, 0.0);
    assert_eq!(metric(&url, "station_store_failed").await, 0.0);
}
