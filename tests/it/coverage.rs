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
