//! The run report as printed: the station's PDF (headless Chromium from `/report.html`) read
//! back with poppler (`pdfinfo`, `pdftotext -bbox`, `pdftoppm`), and the README's own mission
//! printed end to end.

use crate::harness::{station, token_for, until};
use serde_json::{Value, json};
use std::path::Path;
use std::time::Duration;

/// A printed report, read back.
pub(super) struct Printed {
    pub pages: usize,
    /// Its text (`pdftotext`).
    pub text: String,
}

/// Check a report PDF as a utility's clerk would hold it, and render its pages beside the
/// screenshots as `{name}-{n}.png`: A4, at most two pages, numbered ("page 1 of 2"), and no
/// page but the last left half empty (the lowest word of each at least 70 % down it; its
/// footer margin begins at 95 %).
pub(super) fn check_pdf(pdf: &[u8], name: &str) -> Printed {
    assert!(pdf.starts_with(b"%PDF"), "a PDF");
    let path = super::screenshots().join(format!("{name}.pdf"));
    std::fs::write(&path, pdf).unwrap();
    let run = |program: &str, args: &[&str], file: &Path| -> String {
        let out = std::process::Command::new(program)
            .args(args)
            .arg(file)
            .arg("-")
            .output()
            .unwrap_or_else(|e| panic!("{program} (poppler-utils): {e}"));
        String::from_utf8_lossy(&out.stdout).into_owned()
    };
    let info = std::process::Command::new("pdfinfo").arg(&path).output().expect("pdfinfo (poppler-utils)");
    let info = String::from_utf8_lossy(&info.stdout).into_owned();
    assert!(info.lines().any(|l| l.starts_with("Page size:") && l.contains("(A4)")), "A4: {info}");
    let text = run("pdftotext", &[], &path);
    // Where each page's lowest word is: `pdftotext -bbox` gives every word's box, per page.
    let boxes = run("pdftotext", &["-bbox"], &path);
    let mut lowest: Vec<(f64, f64)> = Vec::new(); // (page height, lowest word's bottom)
    for line in boxes.lines().map(str::trim) {
        let attr = |name: &str| -> f64 {
            let at = line.find(&format!(" {name}=\"")).unwrap() + name.len() + 3;
            line[at..].split('"').next().unwrap().parse().unwrap()
        };
        if line.starts_with("<page ") {
            lowest.push((attr("height"), 0.0));
        } else if line.starts_with("<word ") {
            // The foot (page number, title) is in the bottom margin, 14 mm: not content.
            let page = lowest.last_mut().expect("words inside a page");
            if attr("yMax") < page.0 - 14.0 / 25.4 * 72.0 {
                page.1 = page.1.max(attr("yMax"));
            }
        }
    }
    let pages = lowest.len();
    assert!((1..=2).contains(&pages), "the report is at most two pages: {info}");
    for (n, (height, bottom)) in lowest.iter().enumerate() {
        assert!(text.contains(&format!("page {} of {pages}", n + 1)), "page {} numbered: {text}", n + 1);
        if n + 1 < pages {
            assert!(
                *bottom > height * 0.7,
                "page {} of {pages} is left part empty: its content ends {:.0}% down the page",
                n + 1,
                bottom / height * 100.0
            );
        }
    }
    let png = std::process::Command::new("pdftoppm")
        .args(["-png", "-r", "70"])
        .arg(&path)
        .arg(super::screenshots().join(name))
        .status()
        .expect("pdftoppm");
    assert!(png.success());
    let fill: Vec<String> = lowest.iter().map(|(h, b)| format!("{:.0}%", b / h * 100.0)).collect();
    eprintln!("{name}: {pages} pages, {} bytes, content down to {}", pdf.len(), fill.join(", "));
    Printed { pages, text }
}

/// Issue 26's acceptance, as the README runs it: its mission (`first 50 m`: one clean, 0–50 m
/// at 3 m/min, 20 rpm, 150 bar), started and observed through the API as the README's
/// commands do, run to its end on the simulator, and its report printed by the station.
#[tokio::test]
async fn the_readme_missions_report_prints_to_at_most_two_full_a4_pages() {
    let dir = tempfile::tempdir().unwrap();
    let (_station, url) = station(&["--sim", "--speedup", "50"], dir.path()).await;
    let token = token_for(&url);
    let c = reqwest::Client::new();
    let call = |method: reqwest::Method, path: &str, body: Option<Value>| {
        let r = c.request(method, format!("{url}/api/v1{path}")).bearer_auth(&token);
        let path = path.to_owned();
        async move {
            let r = match body {
                Some(b) => r.json(&b),
                None => r,
            }
            .send()
            .await
            .unwrap();
            let status = r.status();
            let text = r.text().await.unwrap();
            assert!(status.is_success(), "{path}: {status} {text}");
            serde_json::from_str::<Value>(&text).unwrap_or(Value::Null)
        }
    };
    use reqwest::Method;
    let steps = json!([{"kind": "clean", "from_m": 0, "to_m": 50, "speed_m_min": 3, "arm_rpm": 20, "jet_pressure_bar": 150}]);
    let m = call(
        Method::POST,
        "/missions",
        Some(json!({"name": "first 50 m", "pipeline_id": 1, "steps": steps})),
    )
    .await;
    let dry = call(Method::POST, &format!("/missions/{}/dry-run", m["id"]), None).await;
    assert!(dry.is_object(), "{dry}");
    call(Method::POST, "/control/lease", Some(json!({"reason": "day shift"}))).await;
    let r = call(Method::POST, &format!("/missions/{}/start", m["id"]), None).await;
    let run = r["run_id"].as_i64().unwrap();
    until(&url, Duration::from_secs(60), "the robot 10 m in", |s| {
        s["telemetry"]["odometry_m"].as_f64() > Some(10.0)
    })
    .await;
    call(
        Method::POST,
        &format!("/runs/{run}/observations"),
        Some(json!({"code": "joint", "note": "spigot and socket"})),
    )
    .await;
    until(&url, Duration::from_secs(120), "the mission completed", |s| {
        s["control"]["mission"]["state"] == "completed"
    })
    .await;
    // The station's Chromium prints it: one browser at a time in the suite.
    let _turn = super::ONE_BROWSER.lock().await;
    let pdf = c.get(format!("{url}/api/v1/runs/{run}/report.pdf")).bearer_auth(&token).send().await.unwrap();
    assert_eq!(pdf.status(), 200, "the PDF report");
    let printed = check_pdf(&pdf.bytes().await.unwrap(), "report-readme-mission");
    assert!(printed.text.contains("first 50 m") && printed.text.contains("completed"), "{}", printed.text);
    assert!(
        printed.text.contains("spigot and socket") && printed.text.contains("Remarks"),
        "{}",
        printed.text
    );
    eprintln!("the README's mission printed on {} pages", printed.pages);
}
