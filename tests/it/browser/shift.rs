//! The console for a whole shift: observations by chainage from the page, found on the strip,
//! in the report, its CSV and the run's recording.

use super::{Browser, f, step_field};
use crate::harness::{eventually, station, token_for, until};
use serde_json::{Value, json};
use std::time::Duration;

async fn get(url: &str, token: &str, path: &str) -> reqwest::Response {
    reqwest::Client::new().get(format!("{url}/api/v1{path}")).bearer_auth(token).send().await.unwrap()
}

/// Take the lease, make a one-clean mission in the form and start it from the page.
async fn start_a_clean(b: &Browser, url: &str, to_m: &str) {
    b.click("#lease-take").await;
    b.wait_text("#lease", Duration::from_secs(15), "the lease ours", |t| t.contains("(you)")).await;
    b.click("#new-mission-box summary").await;
    b.fill("#nm-name", "observed clean").await;
    b.fill(&step_field(1, "to_m"), to_m).await;
    b.fill(&step_field(1, "speed_m_min"), "5").await;
    b.click("#new-mission button[type=submit]").await;
    eventually(Duration::from_secs(15), "the new mission chosen", || async {
        let v = b.js("return document.querySelector('#mission').value", json!(null)).await;
        if v.as_str().is_some_and(|s| !s.is_empty()) { Ok(()) } else { Err(v) }
    })
    .await;
    b.click("#start").await;
    b.wait_text("#run-state", Duration::from_secs(15), "the run running", |t| t.contains("RUNNING")).await;
    until(url, Duration::from_secs(20), "the robot a few metres in", |s| {
        s["telemetry"]["odometry_m"].as_f64() > Some(2.0)
    })
    .await;
}

#[tokio::test]
async fn observations_added_on_the_page_are_on_the_strip_in_the_report_its_csv_and_the_recording() {
    let dir = tempfile::tempdir().unwrap();
    let (_station, url) = station(&["--sim", "--speedup", "3"], dir.path()).await;
    let token = token_for(&url);
    let mut b = Browser::start(1366, 768).await;
    b.client.goto(&format!("{url}/#token={token}")).await.unwrap();
    b.wait_text("#link-state", Duration::from_secs(20), "link up on the page", |t| t == "link up").await;
    b.wait_text("#socket-state", Duration::from_secs(15), "the stream live", |t| t == "station live").await;
    // No run: the form says why it cannot add one, on the page (not only on hover).
    b.wait_text("#obs-why", Duration::from_secs(5), "why no observation yet", |t| t.contains("no run")).await;
    // The job, entered once on the page: the run started next carries it.
    b.click("#job-box summary").await;
    b.fill("#job-form [data-job=client]", "Waterworks North").await;
    b.fill("#job-form [data-job=asset_id]", "WM-1400-017").await;
    b.fill("#job-form [data-job=from_access]", "MH 12").await;
    b.click("#job-form button[type=submit]").await;
    b.wait_text("#job-said", Duration::from_secs(10), "the job set", |t| t.contains("Waterworks North"))
        .await;
    start_a_clean(&b, &url, "40").await;
    let run: Value = eventually(Duration::from_secs(10), "the run carries the job", || async {
        let v: Value = get(&url, &token, "/runs/1").await.json().await.unwrap();
        if v["job"]["asset_id"] == "WM-1400-017" { Ok(v) } else { Err(v) }
    })
    .await;
    assert_eq!(run["job"]["client"], "Waterworks North", "{run}");

    // One at the robot (the chainage left empty), one at a chainage typed in.
    b.js("document.querySelector('#obs-code').value = 'joint'", json!(null)).await;
    b.fill("#obs-note", "J1 from the browser").await;
    b.wait_text("#obs-why", Duration::from_secs(10), "the form ready", |t| t.is_empty()).await;
    b.click("#obs-add").await;
    b.wait_text("#toast", Duration::from_secs(10), "the first added", |t| {
        t.contains("joint at") && t.contains("added")
    })
    .await;
    b.js("document.querySelector('#obs-code').value = 'tuberculation_heavy'", json!(null)).await;
    b.fill("#obs-at", "12.5").await;
    b.fill("#obs-note", "heavy nodules, 40 mm").await;
    b.click("#obs-add").await;
    b.wait_text("#toast", Duration::from_secs(10), "the second added", |t| {
        t.contains("tuberculation, heavy at 12.5 m")
    })
    .await;
    eventually(Duration::from_secs(10), "both on the strip", || async {
        let v = b
            .js(
                "return [...document.querySelectorAll('#strip path.observation')].map((e) => e.dataset.code)",
                json!(null),
            )
            .await;
        if v.as_array().is_some_and(|a| a.len() == 2) { Ok(v) } else { Err(v) }
    })
    .await;
    b.screenshot("console-observations-1366x768.png").await;

    // The strip zooms to a 20 m stretch around the robot; the minimap frames it.
    let span =
        "const s = document.querySelector('#strip').dataset; return [Number(s.viewFrom), Number(s.viewTo)]";
    for _ in 0..10 {
        let v = b.js(span, json!(null)).await;
        if v[1].as_f64().unwrap() - v[0].as_f64().unwrap() <= 20.0 + 1e-6 {
            break;
        }
        b.click("#zoom-in").await;
    }
    let v = b.js(span, json!(null)).await;
    let (from, to) = (v[0].as_f64().unwrap(), v[1].as_f64().unwrap());
    assert!((to - from - 20.0).abs() < 1e-6, "a 20 m stretch: {v}");
    let robot: f64 = f(&b.text("#chainage").await.unwrap());
    assert!(from <= robot && robot <= to, "following the robot at {robot} m: {v}");
    let said = b.text("#zoom-said").await.unwrap();
    assert!(said.contains("20 m shown") && said.contains("following the robot"), "{said}");
    let framed = b.js("return document.querySelectorAll('#minimap .window').length", json!(null)).await;
    assert_eq!(framed, json!(1), "the minimap frames the stretch");
    let ticks = b
        .js(
            "return [...document.querySelectorAll('#strip text.tick')].map((t) => t.textContent)",
            json!(null),
        )
        .await;
    eprintln!("zoomed to {from:.1}–{to:.1} m, ticks {ticks}");
    b.screenshot("console-strip-20m-1366x768.png").await;
    b.click("#zoom-all").await;

    // The API has both, by chainage, with who made them.
    let list: Value = get(&url, &token, "/runs/1/observations").await.json().await.unwrap();
    let codes: Vec<&str> = list.as_array().unwrap().iter().map(|o| o["code"].as_str().unwrap()).collect();
    assert_eq!(codes.len(), 2, "{list}");
    assert!(codes.contains(&"joint") && codes.contains(&"tuberculation_heavy"), "{list}");
    let heavy = list.as_array().unwrap().iter().find(|o| o["code"] == "tuberculation_heavy").unwrap();
    assert_eq!(heavy["chainage_m"], 12.5, "{heavy}");
    let joint = list.as_array().unwrap().iter().find(|o| o["code"] == "joint").unwrap();
    assert!(f(&joint["chainage_m"].to_string()) > 1.0, "at the robot's chainage: {joint}");

    // Abort; the run ends and its recording closes.
    b.click("#abort").await;
    b.slide_to_confirm("#abort").await;
    until(&url, Duration::from_secs(15), "the run aborted", |s| {
        s["control"]["mission"]["state"] == "aborted"
    })
    .await;

    // The report shows them; its CSV has them.
    b.client.goto(&format!("{url}/report.html?run=1")).await.unwrap();
    let table = b
        .wait_text("#report-observations", Duration::from_secs(15), "the report's observations", |t| {
            t.contains("heavy nodules") && t.contains("J1 from the browser")
        })
        .await;
    assert!(table.contains("12.5") && table.contains("tuberculation heavy"), "{table}");
    let job = b.text("#job").await.unwrap();
    assert!(
        job.contains("Waterworks North") && job.contains("WM-1400-017") && job.contains("MH 12"),
        "{job}"
    );
    let passes =
        b.wait_text("#report-passes", Duration::from_secs(5), "the report's passes", |t| !t.is_empty()).await;
    eprintln!("report passes: {passes}");
    b.screenshot("report-observations-1366x768.png").await;
    let csv = get(&url, &token, "/runs/1/report.csv").await;
    assert_eq!(csv.status(), 200);
    assert!(csv.headers()["content-type"].to_str().unwrap().starts_with("text/csv"));
    let csv = csv.text().await.unwrap();
    assert!(
        csv.starts_with(
            "section,from_m,to_m,direction,speed_m_min,arm_rpm,jet_bar,at_ms,at_utc,code,note,who,run_id,job_reference,client,asset_id\n"
        ),
        "{csv}"
    );
    let rows: Vec<&str> = csv.lines().filter(|l| l.starts_with("observation,")).collect();
    assert_eq!(rows.len(), 2, "{csv}");
    assert!(
        csv.lines().skip(1).all(|l| l.ends_with(",1,,Waterworks North,WM-1400-017")),
        "every row names its run and job: {csv}"
    );
    assert!(
        rows.iter().any(|r| r.starts_with("observation,12.5,")
            && r.contains("tuberculation_heavy,\"heavy nodules, 40 mm\"")),
        "{csv}"
    );
    assert!(
        csv.lines().any(|l| l.starts_with("pass,0") || l.starts_with("pass,")),
        "a pass of the clean: {csv}"
    );

    // The PDF, printed by the station's headless Chromium from the same page: at most two A4
    // pages, the observations in its text, its pages rendered to PNG beside the screenshots.
    let pdf = get(&url, &token, "/runs/1/report.pdf").await;
    assert_eq!(pdf.status(), 200, "the PDF report");
    assert_eq!(pdf.headers()["content-type"], "application/pdf");
    let printed = super::print::check_pdf(&pdf.bytes().await.unwrap(), "report-page");
    assert!(
        printed.text.contains("heavy nodules")
            && printed.text.contains("Cleaning passes")
            && printed.text.contains("Sign-off"),
        "{}",
        printed.text
    );

    // The run's recording has them on `/observations`.
    let recs: Value = eventually(Duration::from_secs(15), "the recording closed", || async {
        let v: Value = get(&url, &token, "/runs/1/recordings").await.json().await.unwrap();
        if v[0]["state"] == "closed" { Ok(v) } else { Err(v) }
    })
    .await;
    let bytes = get(&url, &token, &format!("/recordings/{}", recs[0]["id"])).await.bytes().await.unwrap();
    let mut seen = Vec::new();
    for m in mcap::MessageStream::new(&bytes).unwrap() {
        let m = m.unwrap();
        if m.channel.topic == "/observations" {
            let v: Value = serde_json::from_slice(&m.data).unwrap();
            seen.push(v["code"].as_str().unwrap().to_owned());
        }
    }
    seen.sort();
    assert_eq!(seen, ["joint", "tuberculation_heavy"], "the recording's /observations");
    b.assert_no_console_errors().await;
}

#[tokio::test]
async fn the_mission_form_builds_checks_and_dry_runs_a_four_step_mission_and_loads_it_again() {
    let dir = tempfile::tempdir().unwrap();
    let (_station, url) = station(&["--sim", "--speedup", "3"], dir.path()).await;
    let token = token_for(&url);
    let mut b = Browser::start(1366, 768).await;
    b.client.goto(&format!("{url}/#token={token}")).await.unwrap();
    b.wait_text("#socket-state", Duration::from_secs(15), "the stream live", |t| t == "station live").await;
    // No mission yet: the dry run cannot be asked, and the page says why under the buttons.
    let disabled = "return document.querySelector('#dry-run').disabled";
    if b.js("return document.querySelector('#mission').value", json!(null)).await == json!("") {
        assert_eq!(b.js(disabled, json!(null)).await, json!(true), "the dry run waits for a mission");
        let why = b
            .wait_text("#dry-run ~ .why.auto", Duration::from_secs(5), "the reason shown", |t| {
                t.contains("create or choose a mission first")
            })
            .await;
        eprintln!("dry run disabled: {why}");
    }

    // Build: advance at transit speed, a clean, a hold, the return.
    b.click("#new-mission-box summary").await;
    b.fill("#nm-name", "four steps").await;
    b.click("#nm-add button[data-add=advance]").await; // before the return: clean, advance, return
    b.click("#nm-steps li:nth-child(2) button[data-move='-1']").await; // advance, clean, return
    b.fill(&step_field(1, "to_m"), "20").await;
    b.fill(&step_field(1, "speed_m_min"), "5").await;
    b.fill(&step_field(2, "from_m"), "20").await;
    b.fill(&step_field(2, "to_m"), "35").await;
    b.click("#nm-add button[data-add=hold]").await; // advance, clean, hold, return
    b.fill(&step_field(3, "secs"), "5").await;
    // A speed beyond the robot's is marked as it is typed, with the limit, and not sent.
    b.fill(&step_field(2, "speed_m_min"), "7").await;
    let said = b
        .wait_text(
            "#nm-steps li:nth-child(2) .problems",
            Duration::from_secs(5),
            "the bad speed named",
            |t| t.contains("speed 7.0 m/min is outside 0.1–5.0 m/min"),
        )
        .await;
    eprintln!("as typed: {said}");
    let marked = b
        .js(
            &format!(
                "return document.querySelector(\"{}\").classList.contains('bad')",
                step_field(2, "speed_m_min")
            ),
            json!(null),
        )
        .await;
    assert_eq!(marked, json!(true));
    b.click("#new-mission button[type=submit]").await;
    b.wait_text("#toast", Duration::from_secs(5), "the create refused on the page", |t| {
        t.contains("fix the steps")
    })
    .await;
    let missions: Value = get(&url, &token, "/missions").await.json().await.unwrap();
    assert!(
        missions.as_array().unwrap().iter().all(|m| m["name"] != "four steps"),
        "nothing sent: {missions}"
    );
    b.fill(&step_field(2, "speed_m_min"), "4").await;
    let kinds = "return [...document.querySelectorAll('#nm-steps li')].map((l) => l.dataset.kind)";
    assert_eq!(b.js(kinds, json!(null)).await, json!(["advance", "clean", "hold", "return"]));
    b.screenshot("console-mission-form-1366x768.png").await;
    b.click("#new-mission button[type=submit]").await;
    b.wait_text("#toast", Duration::from_secs(10), "created", |t| t.contains("4 steps")).await;
    let id = eventually(Duration::from_secs(10), "the new mission chosen", || async {
        let v = b.js("return document.querySelector('#mission').value", json!(null)).await;
        match v.as_str() {
            Some(s) if !s.is_empty() => Ok(s.to_owned()),
            _ => Err(v),
        }
    })
    .await;
    let m: Value = get(&url, &token, &format!("/missions/{id}")).await.json().await.unwrap();
    let stored: Vec<&str> =
        m["steps"].as_array().unwrap().iter().map(|s| s["kind"].as_str().unwrap()).collect();
    assert_eq!(stored, ["advance", "clean", "hold", "return"], "{m}");
    assert_eq!(m["steps"][1]["speed_m_min"], 4.0, "{m}");

    // The dry run, now that it exists.
    eventually(Duration::from_secs(5), "the dry run enabled", || async {
        let v = b.js(disabled, json!(null)).await;
        if v == json!(false) { Ok(()) } else { Err(v) }
    })
    .await;
    b.click("#dry-run").await;
    let dry = b
        .wait_text("#dry-run-result", Duration::from_secs(30), "the dry run's answer", |t| {
            t.starts_with("Dry run:")
        })
        .await;
    assert!(dry.contains("completes"), "{dry}");

    // Loaded again into the form, to save as a new one.
    b.fill("#nm-name", "scratch").await;
    b.click("#nm-steps li:nth-child(3) button[data-remove]").await;
    b.click("#nm-load").await;
    assert_eq!(b.js(kinds, json!(null)).await, json!(["advance", "clean", "hold", "return"]));
    let name = b.js("return document.querySelector('#nm-name').value", json!(null)).await;
    assert_eq!(name, json!("four steps (copy)"));

    // An alarm is heard until acknowledged here; muting never silences the e-stop. (Nothing
    // sounds before it: the acknowledge bar is not on screen.)
    let bar = "return getComputedStyle(document.querySelector('#alarm-sound')).display";
    assert_eq!(b.js(bar, json!(null)).await, json!("none"), "no alarm, no acknowledge bar");
    b.click("#mute-alarms").await;
    b.click("#estop").await;
    let sounding = "return document.body.dataset.sounding";
    eventually(Duration::from_secs(10), "the e-stop sounding, muted or not", || async {
        let v = b.js(sounding, json!(null)).await;
        if v.as_str().is_some_and(|s| s.contains("emergency_stop")) { Ok(()) } else { Err(v) }
    })
    .await;
    assert!(b.shown("#alarm-sound").await, "the acknowledge button shown");
    b.click("#alarm-ack").await;
    eventually(Duration::from_secs(5), "silent once acknowledged", || async {
        let v = b.js(sounding, json!(null)).await;
        if v == json!("") { Ok(()) } else { Err(v) }
    })
    .await;
    let audit: Value = eventually(Duration::from_secs(10), "the acknowledgment audited", || async {
        let v: Value = get(&url, &token, "/audit").await.json().await.unwrap();
        let found = v.as_array().unwrap().iter().find(|a| a["action"] == "acknowledge_alarm").cloned();
        found.ok_or(v)
    })
    .await;
    assert!(audit["detail"].as_str().unwrap().contains("emergency_stop"), "{audit}");
    assert_eq!(audit["result"], "accepted", "{audit}");
    b.assert_no_console_errors().await;
}
