//! Cleaning coverage on the page (issue 27): the strip's coverage by metre during a run, the
//! mission form's prediction as the operator types, the report's gap table with its causes,
//! and its re-clean button.

use super::Browser;
use crate::harness::{eventually, station, token_for};
use serde_json::{Value, json};
use std::time::Duration;

async fn call(url: &str, token: &str, method: reqwest::Method, path: &str, body: Option<Value>) -> Value {
    let mut r = reqwest::Client::new().request(method, format!("{url}/api/v1{path}")).bearer_auth(token);
    if let Some(b) = body {
        r = r.json(&b);
    }
    let r = r.send().await.unwrap();
    let status = r.status();
    let text = r.text().await.unwrap();
    assert!(status.is_success(), "{path}: {status} {text}");
    serde_json::from_str(&text).unwrap_or(Value::Null)
}

#[tokio::test]
async fn the_strip_shows_coverage_by_metre_and_the_report_its_gaps_and_makes_the_re_clean() {
    use reqwest::Method;
    let dir = tempfile::tempdir().unwrap();
    let (_station, url) = station(&["--sim", "--speedup", "20"], dir.path()).await;
    let token = token_for(&url);
    let sections = json!([
        {"length_m": 30.0, "diameter_mm": 1200.0},
        {"length_m": 30.0, "diameter_mm": 1200.0, "deposit": "tubercles"},
    ]);
    let p = call(
        &url,
        &token,
        Method::POST,
        "/pipelines",
        Some(json!({"name": "coverage main", "sections": sections})),
    )
    .await;
    // All of 0–8 m at 2 m/min; 80 % of 8–16 m at 3 m/min (20 rpm): a gap, too fast.
    let steps = json!([
        {"kind": "clean", "from_m": 0, "to_m": 8, "speed_m_min": 2, "arm_rpm": 20, "jet_pressure_bar": 150},
        {"kind": "clean", "from_m": 8, "to_m": 16, "speed_m_min": 3, "arm_rpm": 20, "jet_pressure_bar": 150},
    ]);
    let m = call(
        &url,
        &token,
        Method::POST,
        "/missions",
        Some(json!({"name": "two speeds", "pipeline_id": p["id"], "steps": steps})),
    )
    .await;

    let mut b = Browser::start(1366, 768).await;
    b.client.goto(&format!("{url}/#token={token}")).await.unwrap();
    b.wait_text("#socket-state", Duration::from_secs(15), "the stream live", |t| t == "station live").await;
    // The form predicts what a clean step would clean as it is typed, on the chosen pipeline.
    b.js("const s = document.querySelector('#pipeline'); s.value = arguments[0]; s.dispatchEvent(new Event('change'))", json!(p["id"].to_string())).await;
    b.click("#new-mission-box summary").await;
    b.fill("#nm-steps li[data-index='0'] input[data-field='to_m']", "20").await;
    let said = b
        .wait_text(
            "#nm-steps li[data-index='0'] .coverage",
            Duration::from_secs(10),
            "the form's prediction",
            |t| t.contains("80 %"),
        )
        .await;
    assert!(said.contains("2.40 m/min or slower"), "{said}");

    call(&url, &token, Method::POST, "/control/lease", Some(json!({"reason": "coverage"}))).await;
    let r = call(&url, &token, Method::POST, &format!("/missions/{}/start", m["id"]), None).await;
    let run = r["run_id"].as_i64().unwrap();
    // During the run the strip shows the station's coverage: cleaned, then partly cleaned.
    let kinds = eventually(Duration::from_secs(90), "coverage on the strip", || async {
        let v = b
            .js("return [...document.querySelectorAll('#strip [data-kind]')].map((r) => r.dataset.kind + ' ' + r.textContent)", json!(null))
            .await;
        // 0–8 m cleaned whole, and the partly cleaned stretch from 8 m under way.
        let s = v.to_string();
        if s.contains("cleaned 0–8 m: cleaned") && s.contains("partly 8–") && s.contains("partly cleaned, 80 %") {
            Ok(v)
        } else {
            Err(v)
        }
    })
    .await;
    eprintln!("the strip's coverage: {kinds}");
    let legend = b.text(".legend").await.unwrap_or_default();
    assert!(
        legend.contains("partly cleaned") && legend.contains("skipped") && legend.contains("tubercles"),
        "{legend}"
    );
    b.js("document.querySelector('#strip').scrollIntoView({ block: 'center' })", json!(null)).await;
    b.screenshot("console-coverage-1366x768.png").await;
    eventually(Duration::from_secs(90), "the run completed", || async {
        let v = call(&url, &token, Method::GET, &format!("/runs/{run}"), None).await;
        if v["run"]["state"] == "completed" { Ok(()) } else { Err(v["run"]["state"].clone()) }
    })
    .await;

    // The report: coverage of the planned length, the gap with its cause, the re-clean.
    b.viewport(1100, 1500).await;
    b.client.goto(&format!("{url}/report.html?run={run}")).await.unwrap();
    let gaps = b
        .wait_text("#report-gaps", Duration::from_secs(15), "the gap table", |t| t.contains("too fast"))
        .await;
    assert!(gaps.contains("2.40 m/min or slower"), "{gaps}");
    let rows =
        b.js("return document.querySelectorAll('#report-gaps tr[data-cause]').length", json!(null)).await;
    assert_eq!(rows, 1, "one gap, 8–16 m: {gaps}");
    let said = b.text("#coverage-said").await.unwrap_or_default();
    assert!(said.contains("of the planned 16.0 m cleaned") && said.contains("1 gap"), "{said}");
    b.screenshot("report-coverage.png").await;
    b.click("#reclean").await;
    let made = b
        .wait_text("#reclean-said", Duration::from_secs(10), "the re-clean made", |t| t.contains("Mission"))
        .await;
    let id: i64 = made.split_whitespace().nth(1).unwrap().trim_end_matches(':').parse().unwrap();
    let re = call(&url, &token, Method::GET, &format!("/missions/{id}"), None).await;
    let clean = re["steps"].as_array().unwrap().iter().find(|s| s["kind"] == "clean").cloned().unwrap();
    assert!(clean["from_m"].as_f64().unwrap() >= 7.0 && clean["to_m"].as_f64().unwrap() <= 17.0, "{re}");
    assert!(clean["speed_m_min"].as_f64().unwrap() <= 3.6, "{re}");
    b.assert_no_console_errors().await;
}
