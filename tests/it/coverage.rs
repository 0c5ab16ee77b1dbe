//! Cleaning coverage end to end (issue 27): pipelines with tuberculated stretches posted to
//! the station on `--sim`, missions with clean steps at different speeds, arm speeds and
//! pressures run to their end on the simulated robot, and `GET /runs/{id}/coverage` checked
//! against MODEL.md's closed form per stretch, its gaps and their causes.

use crate::harness::{eventually, station, token_for};
use domain::coverage::{Deposit, JetHead};
use serde_json::{Value, json};
use std::time::Duration;

struct Api {
    url: String,
    token: String,
    c: reqwest::Client,
}

impl Api {
    async fn call(&self, method: reqwest::Method, path: &str, body: Option<Value>) -> Value {
        let mut r = self.c.request(method, format!("{}/api/v1{path}", self.url)).bearer_auth(&self.token);
        if let Some(b) = body {
            r = r.json(&b);
        }
        let r = r.send().await.unwrap();
        let status = r.status();
        let text = r.text().await.unwrap();
        assert!(status.is_success(), "{path}: {status} {text}");
        serde_json::from_str(&text).unwrap_or(Value::Null)
    }
}

/// A clean step: (from, to, m/min, rpm, bar).
type Clean = (f64, f64, f64, f64, f64);

/// Post a 40 m pipeline of `diameter_mm`, sediment to 20 m and tubercles beyond; run the
/// cleans on it to the end; its run's coverage.
async fn run_cleans(api: &Api, diameter_mm: f64, cleans: &[Clean]) -> Value {
    use reqwest::Method;
    let sections = json!([
        {"length_m": 20.0, "diameter_mm": diameter_mm},
        {"length_m": 20.0, "diameter_mm": diameter_mm, "deposit": "tubercles"},
    ]);
    let p = api
        .call(
            Method::POST,
            "/pipelines",
            Some(json!({"name": format!("{diameter_mm} mm, tubercles from 20 m"), "sections": sections})),
        )
        .await;
    assert_eq!(p["sections"][1]["deposit"], "tubercles", "the deposit is stored and served: {p}");
    let steps: Vec<Value> = cleans
        .iter()
        .map(|&(from, to, v, rpm, bar)| json!({"kind": "clean", "from_m": from, "to_m": to, "speed_m_min": v, "arm_rpm": rpm, "jet_pressure_bar": bar}))
        .collect();
    let m = api
        .call(
            Method::POST,
            "/missions",
            Some(json!({"name": "coverage", "pipeline_id": p["id"], "steps": steps})),
        )
        .await;
    let r = api.call(Method::POST, &format!("/missions/{}/start", m["id"]), None).await;
    let run = r["run_id"].as_i64().unwrap();
    eventually(Duration::from_secs(240), "the run completed", || async {
        let r = api.call(Method::GET, &format!("/runs/{run}"), None).await;
        if r["run"]["state"] == "completed" { Ok(()) } else { Err(r["run"]["state"].clone()) }
    })
    .await;
    let mut c = api.call(Method::GET, &format!("/runs/{run}/coverage"), None).await;
    c["run_id"] = json!(run);
    c
}

/// The mean cleaned fraction of the bins inside `[from, to)` (its first and last metres left
/// out: there the speed, the arm and the jet change).
fn measured(c: &Value, from: f64, to: f64) -> f64 {
    let inside: Vec<f64> = c["bins"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|b| b["from_m"].as_f64().unwrap() >= from + 1.0 && b["to_m"].as_f64().unwrap() <= to - 1.0)
        .map(|b| b["cleaned_fraction"].as_f64().unwrap())
        .collect();
    assert!(!inside.is_empty(), "bins inside {from}–{to}: {c}");
    inside.iter().sum::<f64>() / inside.len() as f64
}

#[tokio::test]
async fn coverage_by_metre_matches_the_closed_form_and_the_gaps_are_the_partial_stretches() {
    let dir = tempfile::tempdir().unwrap();
    let (_station, url) = station(&["--sim", "--speedup", "100"], dir.path()).await;
    let api = Api { token: token_for(&url), url, c: reqwest::Client::new() };
    api.call(reqwest::Method::POST, "/control/lease", Some(json!({"reason": "coverage"}))).await;
    let head = JetHead::default();
    let expect = |d_mm: f64, &(from, _, v, rpm, bar): &Clean| {
        let deposit = if from >= 20.0 { Deposit::Tubercles } else { Deposit::Sediment };
        head.steady_fraction(v / 60.0, rpm, bar, d_mm / 1000.0, deposit)
    };
    // A 1.2 m main: sediment all cleaned at 2 m/min, 80 % at 3 m/min (20 rpm); tubercles all
    // cleaned at 1.5 m/min, 20 % at 3 m/min (30 rpm).
    let small: [Clean; 4] = [
        (0.0, 10.0, 2.0, 20.0, 150.0),
        (10.0, 20.0, 3.0, 20.0, 150.0),
        (20.0, 30.0, 1.5, 30.0, 150.0),
        (30.0, 40.0, 3.0, 30.0, 150.0),
    ];
    // A 1.4 m main: tubercles at 150 bar get 75 bar at the wall (none cleaned), at 200 bar
    // 100 bar (all at 1.5 m/min, 30 rpm).
    let large: [Clean; 2] = [(20.0, 30.0, 1.0, 30.0, 150.0), (30.0, 40.0, 1.5, 30.0, 200.0)];
    let mut last_run = None;
    for (d_mm, cleans, gaps) in [
        (1200.0, &small[..], vec![(10.0, 20.0, "too_fast"), (30.0, 40.0, "too_fast")]),
        (1400.0, &large[..], vec![(20.0, 30.0, "pressure_too_low")]),
    ] {
        let c = run_cleans(&api, d_mm, cleans).await;
        for clean in cleans {
            let (want, got) = (expect(d_mm, clean), measured(&c, clean.0, clean.1));
            eprintln!("{d_mm} mm {clean:?}: coverage {got:.3}, closed form {want:.3}");
            assert!(
                (got - want).abs() <= 0.03,
                "{d_mm} mm {clean:?}: {got} against the closed form's {want}"
            );
        }
        let planned: f64 = cleans.iter().map(|c| c.1 - c.0).sum();
        assert!((c["planned_m"].as_f64().unwrap() - planned).abs() < 1e-6, "{c}");
        let found: Vec<(f64, f64, &str)> = c["gaps"]
            .as_array()
            .unwrap()
            .iter()
            .map(|g| {
                (g["from_m"].as_f64().unwrap(), g["to_m"].as_f64().unwrap(), g["cause"].as_str().unwrap())
            })
            .collect();
        eprintln!("{d_mm} mm gaps: {}", c["gaps"]);
        assert_eq!(found.len(), gaps.len(), "{d_mm} mm: gaps {found:?}, want {gaps:?}");
        for ((from, to, cause), (wf, wt, wc)) in found.iter().zip(&gaps) {
            assert!(
                (from - wf).abs() <= 1.0 && (to - wt).abs() <= 1.0 && cause == wc,
                "{d_mm} mm: gap {from}–{to} {cause}, want {wf}–{wt} {wc}"
            );
        }
        let why = c["gaps"][0]["why"].as_str().unwrap();
        assert!(
            if d_mm == 1400.0 { why.contains("a jet of 180 bar") } else { why.contains("or slower") },
            "{why}"
        );
        last_run = c["run_id"].as_i64();
    }

    // The re-clean of the 1.4 m run (the robot at 40 m, beyond its gap): a mission over the
    // gap at settings that clean it; its run shows the gap cleaned.
    use reqwest::Method;
    let run = last_run.unwrap();
    let re = api.call(Method::POST, &format!("/runs/{run}/reclean"), None).await;
    let mission = api.call(Method::GET, &format!("/missions/{}", re["mission_id"]), None).await;
    eprintln!("the re-clean: {}", mission["steps"]);
    let clean = mission["steps"].as_array().unwrap().iter().find(|s| s["kind"] == "clean").unwrap().clone();
    assert_eq!((clean["from_m"].as_f64(), clean["to_m"].as_f64()), (Some(20.0), Some(30.0)), "{mission}");
    assert_eq!(clean["jet_pressure_bar"], 200.0, "{mission}");
    let r = api.call(Method::POST, &format!("/missions/{}/start", re["mission_id"]), None).await;
    let again = r["run_id"].as_i64().unwrap();
    let c = eventually(Duration::from_secs(240), "the re-clean's run cleaned the gap", || async {
        let c = api.call(Method::GET, &format!("/runs/{again}/coverage"), None).await;
        if c["planned_m"] == 10.0
            && c["cleaned_m"].as_f64() > Some(9.9)
            && c["gaps"].as_array().is_some_and(|g| g.is_empty())
        {
            Ok(c)
        } else {
            Err((c["cleaned_m"].clone(), c["gaps"].clone()))
        }
    })
    .await;
    assert!(
        c["bins"]
            .as_array()
            .unwrap()
            .iter()
            .filter(|b| b["planned"] == true)
            .all(|b| b["cleaned_fraction"].as_f64() >= Some(0.95)),
        "{c}"
    );
    api.call(Method::POST, &format!("/runs/{again}/abort"), None).await;
}

/// The `coverage` messages of the station's WebSocket, each with when it came.
type Said = std::sync::Arc<std::sync::Mutex<Vec<(std::time::Instant, Value)>>>;

/// Listen to `url`'s WebSocket for `coverage` messages (until the station goes away).
async fn listen(url: &str) -> Said {
    use futures::StreamExt;
    let said: Said = Default::default();
    let addr = url.trim_start_matches("http://");
    let (mut ws, _) =
        tokio_tungstenite::connect_async(format!("ws://{addr}/api/v1/ws?token={}", token_for(url)))
            .await
            .expect("a WebSocket client");
    let out = said.clone();
    tokio::spawn(async move {
        while let Some(Ok(m)) = ws.next().await {
            let Ok(text) = m.into_text() else { continue };
            let Ok(v) = serde_json::from_str::<Value>(&text) else { continue };
            if v["type"] == "coverage" {
                out.lock().unwrap().push((std::time::Instant::now(), v));
            }
        }
    });
    said
}

#[tokio::test]
async fn the_live_coverage_reaches_the_websocket_and_the_recording_and_a_kill_loses_at_most_its_last_second()
{
    use reqwest::Method;
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("data");
    let (mut first, url) = station(&["--sim", "--speedup", "20"], &data).await;
    let api = Api { token: token_for(&url), url: url.clone(), c: reqwest::Client::new() };
    api.call(Method::POST, "/control/lease", Some(json!({"reason": "coverage"}))).await;
    let p = api
        .call(
            Method::POST,
            "/pipelines",
            Some(
                json!({"name": "60 m of sediment", "sections": [{"length_m": 60.0, "diameter_mm": 1200.0}]}),
            ),
        )
        .await;
    // Sediment at 3 m/min and 30 rpm: all of it (v_full 3.6 m/min).
    let step = json!({"kind": "clean", "from_m": 0.0, "to_m": 50.0, "speed_m_min": 3.0, "arm_rpm": 30.0, "jet_pressure_bar": 150.0});
    let m = api
        .call(
            Method::POST,
            "/missions",
            Some(json!({"name": "live", "pipeline_id": p["id"], "steps": [step]})),
        )
        .await;
    let said = listen(&url).await;
    let r = api.call(Method::POST, &format!("/missions/{}/start", m["id"]), None).await;
    let run = r["run_id"].as_i64().unwrap();

    // The WebSocket says the run's metres as they are cleaned, once a second.
    eventually(Duration::from_secs(120), "the WebSocket said 8 m cleaned", || async {
        let s = said.lock().unwrap();
        match s.last() {
            Some((_, v)) if v["cleaned_m"].as_f64() >= Some(8.0) => Ok(()),
            last => Err(last.map(|l| l.1.clone())),
        }
    })
    .await;
    let killed_at = std::time::Instant::now();
    first.kill().await;
    let said: Vec<(std::time::Instant, Value)> = said.lock().unwrap().clone();
    assert!(said.len() >= 5, "a message a second: {}", said.len());
    assert!(said.iter().all(|(_, v)| v["run_id"] == run), "{:?}", said.last());
    let cleaned: Vec<f64> = said.iter().map(|(_, v)| v["cleaned_m"].as_f64().unwrap()).collect();
    assert!(cleaned.windows(2).all(|w| w[1] >= w[0]), "cleaned_m only grows: {cleaned:?}");
    assert_eq!(said[0].1["planned_m"], 50.0, "{}", said[0].1);
    // The metres said cleaned more than a second before the kill.
    let mut kept = std::collections::BTreeMap::new();
    for (at, v) in &said {
        for b in v["bins"].as_array().unwrap() {
            let from = b["from_m"].as_f64().unwrap() as i64;
            if killed_at.duration_since(*at) > Duration::from_secs(1) {
                kept.insert(from, b["cleaned_fraction"].as_f64().unwrap());
            }
        }
    }
    let cleaned_before: Vec<i64> = kept.iter().filter(|(_, f)| **f >= 0.95).map(|(k, _)| *k).collect();
    assert!(cleaned_before.len() >= 5, "metres said cleaned before the kill: {kept:?}");

    // A restart keeps them: the run's coverage is what was stored once a second.
    let (_second, url) = station(&["--sim", "--speedup", "20"], &data).await;
    let api = Api { token: token_for(&url), url: url.clone(), c: reqwest::Client::new() };
    let after = api.call(Method::GET, &format!("/runs/{run}/coverage"), None).await;
    let fraction = |c: &Value, from: i64| {
        c["bins"]
            .as_array()
            .unwrap()
            .iter()
            .find(|b| b["from_m"] == from as f64)
            .and_then(|b| b["cleaned_fraction"].as_f64())
    };
    for k in &cleaned_before {
        assert!(fraction(&after, *k) >= Some(0.95), "metre {k} lost by the kill: {after}");
    }
    eprintln!(
        "said cleaned before the kill: {} m ({} metres more than 1 s before it); after the restart: {} m",
        cleaned.last().unwrap(),
        cleaned_before.len(),
        after["cleaned_m"]
    );

    // The recording's `/coverage` (repaired at the restart) reads back with its schema.
    let db = station::store::Store::open(&data.join("station.db")).await.unwrap().0;
    let recs = eventually(Duration::from_secs(10), "the repair recorded", || async {
        let recs = db.recordings(station::ids::RunId(run)).await.unwrap();
        if recs.iter().all(|r| r.state != station::ids::RecordingState::Open) { Ok(recs) } else { Err(recs) }
    })
    .await;
    let bytes = std::fs::read(&recs[0].path).unwrap();
    let mut in_file = Vec::new();
    for m in mcap::MessageStream::new(&bytes).unwrap() {
        let m = m.expect("every message reads back");
        if m.channel.topic == "/coverage" {
            let schema = m.channel.schema.as_ref().expect("a schema");
            assert_eq!(
                (schema.encoding.as_str(), m.channel.message_encoding.as_str()),
                ("jsonschema", "json")
            );
            let v: Value = serde_json::from_slice(&m.data).unwrap();
            assert_eq!(v["run_id"], run, "{v}");
            in_file.push(v["cleaned_m"].as_f64().unwrap());
        }
    }
    assert!(in_file.len() >= 3 && in_file.last() > Some(&4.0), "/coverage in the recording: {in_file:?}");

    // Resumed, the run goes on from what it stored: the metres cleaned stay cleaned.
    let said = listen(&url).await;
    api.call(Method::POST, "/control/lease", Some(json!({"reason": "coverage"}))).await;
    api.call(Method::POST, &format!("/runs/{run}/resume"), None).await;
    eventually(Duration::from_secs(60), "the resumed run's coverage said", || async {
        let n = said.lock().unwrap().iter().filter(|(_, v)| v["run_id"] == run).count();
        if n >= 2 { Ok(()) } else { Err(n) }
    })
    .await;
    let resumed = said.lock().unwrap().last().unwrap().1.clone();
    assert!(
        resumed["cleaned_m"].as_f64() >= after["cleaned_m"].as_f64().map(|c| c - 0.01),
        "the resumed run's cleaned length {} went back from {}",
        resumed["cleaned_m"],
        after["cleaned_m"]
    );
    let c = api.call(Method::GET, &format!("/runs/{run}/coverage"), None).await;
    for k in &cleaned_before {
        assert!(fraction(&c, *k) >= Some(0.95), "metre {k} lost across the resume: {c}");
    }
    api.call(Method::POST, &format!("/runs/{run}/abort"), None).await;
}
