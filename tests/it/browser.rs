//! The operators' console in a real browser: Debian's Chromium, headless, driven over
//! WebDriver (chromedriver) against the station binary. Each test clicks what an operator
//! clicks and checks the outcome through the API as well as on the page; screenshots go to
//! `target/screenshots/`; the browser's console must stay free of errors.

use crate::harness::{Proc, eventually, link_state, register_token, station, status, token_for, until};
use fantoccini::{Client, ClientBuilder, Locator};
use serde_json::{Value, json};
use std::path::PathBuf;
use std::time::{Duration, Instant};
use tokio::io::AsyncWriteExt;

/// A program on the PATH (the test command installs Chromium and chromedriver when missing).
fn program(name: &str) -> PathBuf {
    std::env::var_os("PATH")
        .and_then(|p| std::env::split_paths(&p).map(|d| d.join(name)).find(|f| f.is_file()))
        .unwrap_or_else(|| panic!("{name} is not installed: the README's test command installs Debian's chromium and chromium-driver"))
}

/// Where the screenshots go: `target/screenshots/`.
fn screenshots() -> PathBuf {
    let exe = std::env::current_exe().unwrap();
    let dir = exe.ancestors().nth(3).unwrap().join("screenshots");
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

/// The browser's console log (chromedriver's `se/log`): what the page logged since last asked.
#[derive(Debug)]
struct BrowserLog;

impl fantoccini::wd::WebDriverCompatibleCommand for BrowserLog {
    fn endpoint(&self, base: &url::Url, session: Option<&str>) -> Result<url::Url, url::ParseError> {
        base.join(&format!("session/{}/se/log", session.unwrap_or_default()))
    }
    fn method_and_body(&self, _: &url::Url) -> (http::Method, Option<String>) {
        (http::Method::POST, Some(json!({ "type": "browser" }).to_string()))
    }
}

/// One browser at a time: Chromium is the heaviest thing in the suite, and three at once on
/// two cores starve the simulated stations beside them.
static ONE_BROWSER: tokio::sync::Mutex<()> = tokio::sync::Mutex::const_new(());

/// A headless Chromium with its own chromedriver and empty profile, killed when dropped.
struct Browser {
    client: Client,
    /// Every console entry seen so far.
    log: Vec<Value>,
    _turn: tokio::sync::MutexGuard<'static, ()>,
    driver: tokio::process::Child,
    _profile: tempfile::TempDir,
}

impl Browser {
    async fn start(width: u32, height: u32) -> Browser {
        let turn = ONE_BROWSER.lock().await;
        let port = std::net::TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port();
        // Its own process group: chromedriver's Chromium (and its renderers) die with it.
        // Killing chromedriver alone left every Chromium of the suite running, pages and
        // WebSockets live, for the rest of the run.
        let driver = tokio::process::Command::new(program("chromedriver"))
            .process_group(0)
            .arg(format!("--port={port}"))
            .stdout(std::process::Stdio::null())
            .stderr(std::process::Stdio::null())
            .kill_on_drop(true)
            .spawn()
            .expect("chromedriver starts");
        let base = format!("http://127.0.0.1:{port}");
        eventually(Duration::from_secs(15), "chromedriver answering", || async {
            reqwest::get(format!("{base}/status")).await.map(|_| ())
        })
        .await;
        let profile = tempfile::tempdir().unwrap();
        let caps = json!({
            "browserName": "chrome",
            "goog:loggingPrefs": { "browser": "ALL" },
            "goog:chromeOptions": {
                "binary": program("chromium"),
                "args": [
                    "--headless=new", "--no-sandbox", "--disable-gpu", "--disable-dev-shm-usage",
                    "--disable-background-networking", "--disable-component-update", "--disable-sync",
                    "--no-first-run", "--disable-quic", format!("--window-size={width},{height}"),
                    format!("--user-data-dir={}", profile.path().display()),
                ],
            },
        });
        let Value::Object(caps) = caps else { unreachable!() };
        let client = ClientBuilder::new(hyper_util::client::legacy::connect::HttpConnector::new())
            .capabilities(caps)
            .connect(&base)
            .await
            .expect("a Chromium session");
        let mut b = Browser { client, log: Vec::new(), _turn: turn, driver, _profile: profile };
        // The console log is read at all: a probe error must come back, then it is forgotten.
        b.js("console.error('log probe')", json!(null)).await;
        let probe = b.drain_log().await;
        assert!(
            probe
                .iter()
                .any(|e| e["level"] == "SEVERE"
                    && e["message"].as_str().is_some_and(|m| m.contains("log probe"))),
            "the browser log works: {probe:?}"
        );
        b.log.clear();
        b
    }

    /// Run `script` (a function body; `arguments[0]` is `arg`) in the page.
    async fn js(&self, script: &str, arg: Value) -> Value {
        self.client.execute(script, vec![arg]).await.expect("script runs")
    }

    /// The text of the element `css` (`null` if there is none).
    async fn text(&self, css: &str) -> Option<String> {
        self.js(
            "const e = document.querySelector(arguments[0]); return e ? e.textContent : null;",
            json!(css),
        )
        .await
        .as_str()
        .map(str::to_owned)
    }

    /// Wait until the text of `css` satisfies `ok`; returns it.
    async fn wait_text(&self, css: &str, limit: Duration, what: &str, ok: impl Fn(&str) -> bool) -> String {
        eventually(limit, what, || async {
            match self.text(css).await {
                Some(t) if ok(&t) => Ok(t),
                other => Err(other),
            }
        })
        .await
    }

    /// Whether `css` is shown (present and not hidden).
    async fn shown(&self, css: &str) -> bool {
        self.js("const e = document.querySelector(arguments[0]); return !!e && !e.hidden && e.offsetParent !== null;", json!(css))
            .await
            .as_bool()
            .unwrap_or(false)
    }

    /// Click `css` as a user would (WebDriver's click: visible, enabled, on top), scrolled to
    /// the middle of the window first, as a user scrolls to it (WebDriver's own scrolling puts
    /// it at the top, under the sticky top bar).
    async fn click(&self, css: &str) {
        self.js("document.querySelector(arguments[0])?.scrollIntoView({ block: 'center' })", json!(css))
            .await;
        let e = self.client.find(Locator::Css(css)).await.unwrap_or_else(|e| panic!("{css}: {e}"));
        e.click().await.unwrap_or_else(|e| panic!("clicking {css}: {e}"));
    }

    /// Confirm what pressing `button` asked, as an operator does: the slider that says what
    /// will happen is slid to its end (the End key on it, as a keyboard user slides it).
    /// Returns what the slider said.
    async fn slide_to_confirm(&self, button: &str) -> String {
        let css = format!(".slide-confirm[data-for='{}']", button.trim_start_matches('#'));
        let said = self
            .wait_text(&css, Duration::from_secs(3), "a slider to confirm", |t| {
                t.contains("Slide to confirm")
            })
            .await;
        let slider = self.client.find(Locator::Css(&format!("{css} input[type=range]"))).await.unwrap();
        slider.send_keys(&char::from(fantoccini::key::Key::End).to_string()).await.unwrap();
        said
    }

    /// Type `value` into the field `css`, replacing what was there.
    async fn fill(&self, css: &str, value: &str) {
        let e = self.client.find(Locator::Css(css)).await.unwrap_or_else(|e| panic!("{css}: {e}"));
        e.clear().await.unwrap();
        e.send_keys(value).await.unwrap();
    }

    /// Make the page's viewport `width`×`height` CSS pixels (the window is larger by its frame).
    async fn viewport(&self, width: u32, height: u32) {
        self.client.set_window_size(width, height).await.unwrap();
        let frame = self.js("return [outerWidth - innerWidth, outerHeight - innerHeight]", json!(null)).await;
        let (dw, dh) = (frame[0].as_u64().unwrap_or(0) as u32, frame[1].as_u64().unwrap_or(0) as u32);
        self.client.set_window_size(width + dw, height + dh).await.unwrap();
        eventually(Duration::from_secs(5), "the viewport at its size", || async {
            let v = self.js("return [innerWidth, innerHeight]", json!(null)).await;
            if v == json!([width, height]) { Ok(()) } else { Err(v) }
        })
        .await;
    }

    /// The page's top at the three sizes an operator uses (a laptop, a control room's screen,
    /// a tablet upright): `console-{what}-{w}x{h}.png`; back at 1366×768 after.
    async fn screenshots_at_three_sizes(&self, what: &str) {
        for (w, h) in [(1366, 768), (1920, 1080), (800, 1200)] {
            self.viewport(w, h).await;
            self.js("window.scrollTo(0, 0)", json!(null)).await;
            // The plots made again for the new width, then a frame for the paint.
            eventually(Duration::from_secs(5), "the plots at the new width", || async {
                let v = self
                    .js(
                        "const p = document.querySelector('#plots'); \
                         return !p || p.offsetParent === null || p.dataset.width === String(p.clientWidth)",
                        json!(null),
                    )
                    .await;
                if v == json!(true) { Ok(()) } else { Err(v) }
            })
            .await;
            self.js(
                "return new Promise((r) => requestAnimationFrame(() => requestAnimationFrame(r)))",
                json!(null),
            )
            .await;
            // Every row of cards is full: no empty column at any size (issue 26, finding 3).
            let rows = self
                .js(
                    "const main = document.querySelector('main#console'); \
                     if (!main || main.offsetParent === null) return []; \
                     const edge = main.getBoundingClientRect().right - parseFloat(getComputedStyle(main).paddingRight); \
                     const rows = new Map(); \
                     for (const s of main.children) { if (s.offsetParent === null) continue; \
                       const r = s.getBoundingClientRect(); const top = Math.round(r.top); \
                       rows.set(top, Math.max(rows.get(top) ?? 0, r.right)); } \
                     return [...rows.values()].map((right) => Math.round(edge - right));",
                    json!(null),
                )
                .await;
            assert!(
                rows.as_array().unwrap().iter().all(|gap| gap.as_f64().is_some_and(|g| g.abs() <= 2.0)),
                "a row of cards at {w}x{h} leaves an empty column (px short of the edge, by row): {rows}"
            );
            self.screenshot(&format!("console-{what}-{w}x{h}.png")).await;
        }
        self.viewport(1366, 768).await;
    }

    async fn screenshot(&self, name: &str) -> PathBuf {
        let png = self.client.screenshot().await.expect("a screenshot");
        let path = screenshots().join(name);
        std::fs::write(&path, png).unwrap();
        eprintln!("screenshot: {}", path.display());
        path
    }

    /// Collect the console's new entries.
    async fn drain_log(&mut self) -> Vec<Value> {
        let v = self.client.issue_cmd(BrowserLog).await.expect("the browser log");
        let new = v.as_array().cloned().unwrap_or_default();
        self.log.extend(new.iter().cloned());
        new
    }

    /// Assert the console logged no error (SEVERE) so far.
    async fn assert_no_console_errors(&mut self) {
        self.drain_log().await;
        let errors: Vec<_> = self.log.iter().filter(|e| e["level"] == "SEVERE").collect();
        assert!(errors.is_empty(), "console errors: {errors:#?}");
        eprintln!("console: {} entries, no errors", self.log.len());
    }
}

impl Drop for Browser {
    fn drop(&mut self) {
        if let Some(pid) = self.driver.id() {
            let _ =
                std::process::Command::new("kill").args(["-s", "KILL", "--", &format!("-{pid}")]).status();
        }
    }
}

/// The field `field` of step `n` (from 1) of the new-mission form.
fn step_field(n: usize, field: &str) -> String {
    format!("#nm-steps li:nth-child({n}) input[data-field={field}]")
}

fn f(s: &str) -> f64 {
    s.trim().parse().unwrap_or(f64::NAN)
}

/// (Its waits are bounds for a loaded 2-core machine, where four tests run at once, not
/// latency targets: each ends on the event, and the times it took are printed.)
#[tokio::test]
async fn the_console_runs_a_mission_stops_it_on_the_e_stop_and_walks_the_operator_back() {
    let dir = tempfile::tempdir().unwrap();
    let (_station, url) = station(&["--sim", "--speedup", "3"], dir.path()).await;
    let token = token_for(&url);
    let mut b = Browser::start(1366, 768).await;
    b.client.goto(&format!("{url}/#token={token}")).await.unwrap();
    b.wait_text("#link-state", Duration::from_secs(20), "link up on the page", |t| t == "link up").await;
    b.wait_text("#socket-state", Duration::from_secs(15), "the stream live", |t| t == "station live").await;
    assert!(!b.shown("#login").await, "a token in the address logs in");

    // Telemetry values change on screen.
    let t1 = f(&b.wait_text("#robot-time", Duration::from_secs(15), "a robot clock", |t| f(t) > 0.0).await);
    b.wait_text("#robot-time", Duration::from_secs(15), "the robot clock moving", |t| f(t) > t1 + 0.2).await;

    // Take the lease, make a mission in the form, start it from the page.
    b.click("#lease-take").await;
    b.wait_text("#lease", Duration::from_secs(15), "the lease ours", |t| t.contains("(you)")).await;
    b.click("#new-mission-box summary").await;
    b.fill("#nm-name", "browser test").await;
    // The form starts with a clean from 0 m and a return.
    b.fill(&step_field(1, "to_m"), "40").await;
    b.fill(&step_field(1, "speed_m_min"), "5").await;
    b.fill(&step_field(2, "speed_m_min"), "5").await;
    b.click("#new-mission button[type=submit]").await;
    eventually(Duration::from_secs(15), "the new mission chosen", || async {
        let v = b.js("return document.querySelector('#mission').value", json!(null)).await;
        if v.as_str().is_some_and(|s| !s.is_empty()) { Ok(()) } else { Err(v) }
    })
    .await;
    // The dry run first: what the run will do, on the page.
    b.click("#dry-run").await;
    let said = b
        .wait_text("#dry-run-result", Duration::from_secs(20), "the dry run's answer", |t| {
            t.starts_with("Dry run:")
        })
        .await;
    assert!(said.contains("completes") && said.contains("least margin") && said.contains(" V"), "{said}");
    b.click("#start").await;
    b.wait_text("#run-state", Duration::from_secs(15), "the run running", |t| t.contains("RUNNING")).await;
    b.wait_text("#chainage", Duration::from_secs(20), "the robot advancing on the page", |t| f(t) > 0.5)
        .await;
    let (s, _) = until(&url, Duration::from_secs(15), "the run progressing (API)", |s| {
        s["control"]["mission"]["state"] == "running" && s["telemetry"]["odometry_m"].as_f64() > Some(0.5)
    })
    .await;
    eprintln!("running at {} m", s["telemetry"]["odometry_m"]);
    b.wait_text("#progress", Duration::from_secs(15), "progress and ETA", |t| {
        t.contains("step 1 of 2") && t.contains("ETA")
    })
    .await;

    // Opening the page mid-run shows the run so far, from its history, at once.
    until(&url, Duration::from_secs(10), "a few seconds of history", |s| {
        s["telemetry"]["odometry_m"].as_f64() > Some(1.0)
    })
    .await;
    b.client.refresh().await.unwrap();
    let opened = Instant::now();
    eventually(Duration::from_secs(10), "the plots filled from the run's history", || async {
        let v =
            b.js("return Number(document.querySelector('#plots').dataset.points || 0)", json!(null)).await;
        if v.as_u64() >= Some(5) { Ok(()) } else { Err(v) }
    })
    .await;
    eprintln!("history on the plots {:?} after the reload", opened.elapsed());
    b.wait_text("#run-state", Duration::from_secs(15), "the run shown after the reload", |t| {
        t.contains("run 1 RUNNING")
    })
    .await;

    // Screenshots of the main view during the run, at 1366×768 and at tablet width.
    b.viewport(1366, 768).await;
    b.js("window.scrollTo(0, 0)", json!(null)).await;
    b.screenshot("console-1366x768.png").await;
    b.viewport(800, 1200).await;
    eventually(Duration::from_secs(15), "the page laid out at 800 px with the e-stop on screen", || async {
        let r = b
            .js("const r = document.querySelector('#estop').getBoundingClientRect(); return [innerWidth, r.left, r.right, r.top];", json!(null))
            .await;
        let v: Vec<f64> = r.as_array().unwrap().iter().map(|x| x.as_f64().unwrap()).collect();
        if v[0] <= 800.0 && v[1] >= 0.0 && v[2] <= v[0] && v[3] >= 0.0 { Ok(()) } else { Err(v) }
    })
    .await;
    b.js("window.scrollTo(0, 0)", json!(null)).await;
    b.screenshot("console-800x1200.png").await;
    b.screenshots_at_three_sizes("run").await;

    // The e-stop button stops the simulated robot (asserted through the API).
    b.click("#estop").await;
    let (s, took) = until(&url, Duration::from_secs(10), "the robot stopped and latched", |s| {
        let t = &s["telemetry"];
        t["failsafes"].as_array().is_some_and(|f| f.iter().any(|x| x == "emergency_stop"))
            && t["speed_m_min"].as_f64().is_some_and(|v| v.abs() < 0.05)
    })
    .await;
    eprintln!("e-stop: robot stopped and latched {took:?} after the click, mode {}", s["telemetry"]["mode"]);
    b.wait_text("#robot-state", Duration::from_secs(10), "the failsafe on the page", |t| {
        t.contains("ROBOT FAILSAFE")
    })
    .await;
    assert!(b.shown("#banner").await, "the alarm banner is shown");
    assert!(b.shown("#recovery").await, "the recovery steps are shown");
    b.screenshots_at_three_sizes("estop").await;
    // The e-stop's event is in the page's log, pushed on the socket (the page no longer polls).
    b.wait_text("#events", Duration::from_secs(5), "the e-stop in the event log", |t| {
        t.contains("emergency stop (raised)")
    })
    .await;
    let polls = b
        .js("return performance.getEntriesByType('resource').filter((e) => e.name.includes('/api/v1/events')).length", json!(null))
        .await;
    assert!(polls.as_u64() <= Some(2), "the log asked for once per connection, not polled: {polls} requests");

    // The recovery steps, in order, bring it back.
    b.fill("#recovery-reason", "the browser test pressed the stop; nothing in the pipe").await;
    let mut done = Vec::new();
    for _ in 0..8 {
        if !b.shown("#recovery").await {
            break;
        }
        let first = eventually(Duration::from_secs(15), "a recovery step to press", || async {
            let v = b
                .js("const e = document.querySelector('#recovery-steps button'); return e && !e.disabled ? e.dataset.action + ': ' + e.textContent : null;", json!(null))
                .await;
            v.as_str().map(str::to_owned).ok_or(v)
        })
        .await;
        b.click("#recovery-steps button").await;
        eventually(Duration::from_secs(15), "the step done", || async {
            let v = b.js("const e = document.querySelector('#recovery-steps button'); return e ? e.dataset.action + ': ' + e.textContent : null;", json!(null)).await;
            if v.as_str() != Some(first.as_str()) || !b.shown("#recovery").await { Ok(()) } else { Err(v) }
        })
        .await;
        done.push(first);
    }
    eprintln!("recovery steps pressed: {done:?}");
    assert!(!b.shown("#recovery").await, "nothing left to recover after {done:?}");
    assert!(
        done.iter().any(|d| d.contains("emergency_stop")),
        "the failsafe was cleared from the page: {done:?}"
    );
    assert!(done.iter().any(|d| d.contains("Resume")), "the run was resumed from the page: {done:?}");
    let before = status(&url).await.unwrap()["telemetry"]["odometry_m"].as_f64().unwrap();
    until(&url, Duration::from_secs(20), "driving again after the recovery", |s| {
        s["control"]["mission"]["state"] == "running"
            && s["telemetry"]["failsafes"].as_array().is_some_and(|f| f.is_empty())
            && s["telemetry"]["odometry_m"].as_f64() > Some(before + 0.2)
    })
    .await;

    // Abort (confirmed on its slider), then the run's report.
    b.click("#abort").await;
    assert!(b.slide_to_confirm("#abort").await.contains("abort run 1"));
    b.wait_text("#run-state", Duration::from_secs(15), "the run aborted", |t| t.contains("aborted")).await;
    b.viewport(1100, 1500).await;
    b.client.goto(&format!("{url}/report.html?run=1")).await.unwrap();
    eventually(Duration::from_secs(10), "the report built", || async {
        let v = b.js("return document.body.dataset.ready ?? null", json!(null)).await;
        if v == "true" { Ok(()) } else { Err(b.text("#error").await) }
    })
    .await;
    let summary = b.text("#summary").await.unwrap();
    assert!(summary.contains("Farthest") && summary.contains("aborted"), "{summary}");
    let audit = b.text("#report-audit").await.unwrap();
    assert!(
        audit.contains("EMERGENCY STOP") && audit.contains("cleared the robot's emergency stop"),
        "operator actions listed: {audit}"
    );
    // The recording with what it holds and what it lost (its row is written when the file is
    // finished, just after the abort: the page is read again until it is).
    let recordings = eventually(Duration::from_secs(15), "the recording listed with its counts", || async {
        b.client.goto(&format!("{url}/report.html?run=1")).await.unwrap();
        eventually(Duration::from_secs(10), "the report built again", || async {
            let v = b.js("return document.body.dataset.ready ?? null", json!(null)).await;
            if v == "true" { Ok(()) } else { Err(v) }
        })
        .await;
        let t = b.text("#recordings").await.unwrap_or_default();
        if t.contains(" lost") { Ok(t) } else { Err(t) }
    })
    .await;
    assert!(
        recordings.contains("run-1.mcap: closed") && recordings.contains(" messages, 0 lost"),
        "{recordings}"
    );
    b.screenshot("report.png").await;
    b.assert_no_console_errors().await;
}

#[tokio::test]
async fn a_viewer_sees_every_control_disabled_and_an_unknown_token_is_asked_again() {
    let dir = tempfile::tempdir().unwrap();
    let tokens = "op:operator:browser-operator-secret-1,watch:viewer:browser-viewer-secret-22";
    let (_station, url) = station(&["--sim", "--tokens", tokens], dir.path()).await;
    register_token(&url, "browser-operator-secret-1");
    let mut b = Browser::start(1366, 768).await;
    b.client.goto(&format!("{url}/#token=browser-viewer-secret-22")).await.unwrap();
    b.wait_text("#link-state", Duration::from_secs(10), "link up", |t| t == "link up").await;
    b.wait_text("#who", Duration::from_secs(5), "logged in as the viewer", |t| t.contains("viewer")).await;
    b.wait_text("#robot-time", Duration::from_secs(5), "telemetry for the viewer", |t| f(t) > 0.0).await;
    let enabled = b
        .js(
            "return [...document.querySelectorAll('button, input, select')]
                .filter(e => !e.disabled && !e.closest('#login') && !e.closest('#estop-failed') && !e.closest('[hidden]'))
                // (What changes only this page's view: filters, the plots' axis, the strip's
                // zoom, the alarm sound's mute.)
                .filter(e => !e.classList.contains('sev') && !e.classList.contains('local') && e.name !== 'plot-x' && e.id !== 'logout')
                .map(e => e.id || e.outerHTML.slice(0, 80));",
            json!(null),
        )
        .await;
    assert_eq!(enabled, json!([]), "controls a viewer could press");
    let all = b.js("return document.querySelectorAll('#console button, #estop').length", json!(null)).await;
    assert!(all.as_u64() > Some(15), "the controls are there, disabled: {all}");
    b.assert_no_console_errors().await;

    // An unknown token: the page asks for one, saying why (its 401 is the one console error).
    b.client.goto(&format!("{url}/#token=not-a-token-of-this-station")).await.unwrap();
    b.client.refresh().await.unwrap();
    b.wait_text("#login-error", Duration::from_secs(5), "told the token is unknown", |t| {
        t.contains("not known")
    })
    .await;
    assert!(b.shown("#login").await);
}

#[tokio::test]
async fn the_console_shows_a_robot_failsafe_with_the_link_up_and_a_killed_simulator_within_3_s() {
    let dir = tempfile::tempdir().unwrap();
    let mut robot = Proc::spawn_fed("robot-stub", &["--tcp", "127.0.0.1:0"]);
    let addr = robot.line_after("TCP ").await;
    let tokens = "op:operator:browser-operator-secret-1";
    let (_station, url) = station(&["--link", &format!("tcp:{addr}"), "--tokens", tokens], dir.path()).await;
    register_token(&url, "browser-operator-secret-1");
    until(&url, Duration::from_secs(10), "up", |s| link_state(s) == "up").await;
    let mut b = Browser::start(1366, 768).await;
    b.client.goto(&format!("{url}/#token=browser-operator-secret-1")).await.unwrap();
    b.wait_text("#link-state", Duration::from_secs(10), "link up", |t| t == "link up").await;

    // A failsafe the robot latches by itself, while the link stays up.
    let mut stdin = robot.child.stdin.take().unwrap();
    stdin.write_all(b"fault leak on\n").await.unwrap();
    stdin.flush().await.unwrap();
    let seen = eventually(Duration::from_secs(5), "the leak failsafe shown with the link up", || async {
        let v = b
            .js("return [document.querySelector('#link-state').textContent, document.querySelector('#robot-state').textContent, document.querySelector('#banner').textContent]", json!(null))
            .await;
        let ok = v[0] == "link up" && v[1].as_str().is_some_and(|t| t.contains("ROBOT FAILSAFE") && t.contains("leak"))
            && v[2].as_str().is_some_and(|t| t.contains("ROBOT FAILSAFE"));
        if ok { Ok(v) } else { Err(v) }
    })
    .await;
    eprintln!("shown with the link up: {seen}");

    // What cannot work is disabled, saying why: motion while the failsafe is latched.
    b.click("#lease-take").await;
    b.wait_text("#lease", Duration::from_secs(5), "the lease ours", |t| t.contains("(you)")).await;
    let drive =
        b.js("const e = document.querySelector('#drive'); return [e.disabled, e.title]", json!(null)).await;
    assert_eq!(drive[0], true, "drive disabled with a failsafe latched: {drive}");
    assert!(drive[1].as_str().is_some_and(|t| t.contains("failsafe") || t.contains("alarm")), "{drive}");
    // A refused action shows the server's reason: a manual winch speed beyond its limit.
    b.js("document.querySelector('#winch-select').value = 'manual'", json!(null)).await;
    b.fill("#winch-speed", "50").await;
    // A winch mode asks first, saying what will happen (issue 26, finding 1).
    b.click("#winch-set").await;
    let asked = b.slide_to_confirm("#winch-set").await;
    assert!(asked.contains("Slide to confirm: winch manual at 50 m/min"), "{asked}");
    let said =
        b.wait_text("#toast", Duration::from_secs(5), "the refusal shown", |t| t.contains("refused")).await;
    eprintln!("refusal shown: {said}");
    assert!(
        said.contains("speed_m_min") && said.contains("10"),
        "the server's reason names the field and its limit: {said}"
    );
    // Chromium logs the refused request itself (422) as a console error: that one only.
    let refused = b.drain_log().await;
    assert!(
        refused.iter().all(|e| e["message"].as_str().is_some_and(|m| m.contains("422"))),
        "only the refusal: {refused:#?}"
    );
    b.log.clear();

    // Kill the simulator: the page says the link is down within 3 s, and marks the data stale.
    robot.kill().await;
    let killed = Instant::now();
    b.wait_text("#link-state", Duration::from_secs(3), "the link down on the page", |t| {
        t.starts_with("LINK DOWN")
    })
    .await;
    let took = killed.elapsed();
    eprintln!("link down on the page {took:?} after the kill");
    assert!(took < Duration::from_secs(3));
    assert!(b.shown("#stale").await, "the data is marked stale");
    b.screenshot("console-link-down.png").await;

    // A new simulator on the same port: the page recovers by itself.
    let mut robot = Proc::spawn("robot-stub", &["--tcp", &addr]);
    robot.line_after("TCP ").await;
    b.wait_text("#link-state", Duration::from_secs(10), "the link up again on the page", |t| t == "link up")
        .await;
    eventually(Duration::from_secs(5), "fresh data, not stale", || async {
        if b.shown("#stale").await { Err(()) } else { Ok(()) }
    })
    .await;
    b.assert_no_console_errors().await;
}

/// Press (or release) the mouse's left button on the Drive button, through WebDriver.
async fn press(b: &Browser, down: bool) {
    use fantoccini::actions::{InputSource, MOUSE_BUTTON_LEFT, MouseActions, PointerAction};
    let drive = b.client.find(Locator::Css("#drive")).await.unwrap();
    let mouse = MouseActions::new("mouse".into())
        .then(PointerAction::MoveToElement { element: drive, duration: None, x: 0.0, y: 0.0 })
        .then(if down {
            PointerAction::Down { button: MOUSE_BUTTON_LEFT }
        } else {
            PointerAction::Up { button: MOUSE_BUTTON_LEFT }
        });
    b.client.perform_actions(mouse).await.unwrap();
}

/// Drag the slider `css` with a real pointer from its start by `part` of its width (1.0 to its
/// end), then let go.
async fn drag(b: &Browser, css: &str, part: f64) {
    use fantoccini::actions::{InputSource, MOUSE_BUTTON_LEFT, MouseActions, PointerAction};
    let e = b.client.find(Locator::Css(css)).await.unwrap();
    let (_, _, w, _) = e.rectangle().await.unwrap();
    let mouse = MouseActions::new("mouse".into())
        .then(PointerAction::MoveToElement { element: e, duration: None, x: -w / 2.0 + 2.0, y: 0.0 })
        .then(PointerAction::Down { button: MOUSE_BUTTON_LEFT })
        .then(PointerAction::MoveBy { duration: Some(Duration::from_millis(200)), x: w * part + 4.0, y: 0.0 })
        .then(PointerAction::Up { button: MOUSE_BUTTON_LEFT });
    b.client.perform_actions(mouse).await.unwrap();
}

/// The robot's mode, as the status document's telemetry says it.
fn robot_mode(s: &Value) -> &str {
    s["telemetry"]["mode"].as_str().unwrap_or("")
}

/// Issue 23, item 7, as an operator meets it: the Drive button is hold-to-run. Held (a real
/// pointer press through WebDriver) the robot drives, for longer than the drive's hold (the page
/// renews it over its WebSocket); let go, it stops. Held again and the browser killed with the
/// button down, the station stops the robot within the hold (at once: the WebSocket closed).
#[tokio::test]
async fn the_drive_button_drives_only_while_held_and_a_killed_browser_stops_the_robot() {
    let dir = tempfile::tempdir().unwrap();
    let (_station, url) = station(&["--sim"], dir.path()).await;
    let token = token_for(&url);
    let mut b = Browser::start(1366, 768).await;
    b.client.goto(&format!("{url}/#token={token}")).await.unwrap();
    b.wait_text("#link-state", Duration::from_secs(20), "link up on the page", |t| t == "link up").await;
    b.wait_text("#socket-state", Duration::from_secs(15), "the stream live", |t| t == "station live").await;
    b.click("#lease-take").await;
    b.wait_text("#lease", Duration::from_secs(15), "the lease ours", |t| t.contains("(you)")).await;
    // Jet on asks first, saying what will happen, on a slider to slide to its end (issue 26,
    // finding 1: one press of a button opened the jet). Pressing again, a double click, a
    // slider let go halfway, Cancel and Esc open nothing.
    let jet = |s: &Value| s["telemetry"]["jet_pressure_bar"].as_f64().unwrap_or(f64::NAN);
    b.click("#jet-on").await;
    b.click("#jet-on").await;
    b.click("#jet-on").await;
    let slider = ".slide-confirm[data-for='jet-on'] input";
    let value = || async { b.js("return document.querySelector(arguments[0])?.value", json!(slider)).await };
    assert_eq!(b.js("return document.querySelectorAll('.slide-confirm').length", json!(null)).await, 1);
    drag(&b, slider, 0.4).await;
    assert_eq!(value().await, "0", "let go before the end, the slider springs back");
    // A click on the track's end does not jump the handle there (the helper's finding: one
    // click confirmed): only a drag from the handle moves it.
    {
        use fantoccini::actions::{InputSource, MOUSE_BUTTON_LEFT, MouseActions, PointerAction};
        let e = b.client.find(Locator::Css(slider)).await.unwrap();
        let (_, _, w, _) = e.rectangle().await.unwrap();
        let click = MouseActions::new("mouse".into())
            .then(PointerAction::MoveToElement { element: e, duration: None, x: w / 2.0 - 3.0, y: 0.0 })
            .then(PointerAction::Down { button: MOUSE_BUTTON_LEFT })
            .then(PointerAction::Up { button: MOUSE_BUTTON_LEFT });
        b.client.perform_actions(click).await.unwrap();
    }
    assert_eq!(value().await, "0", "a click on the track's end moves nothing");
    b.click(".slide-confirm[data-for='jet-on'] button").await;
    assert!(!b.shown(".slide-confirm").await, "Cancel takes the slider away");
    let s = status(&url).await.unwrap();
    assert!(jet(&s) < 1.0, "nothing but the slider's end opens the jet: {}", s["telemetry"]);
    b.click("#jet-on").await;
    let asked = b.text(".slide-confirm[data-for='jet-on']").await.unwrap_or_default();
    assert!(asked.contains("jet on at 150 bar"), "{asked}");
    drag(&b, slider, 1.0).await;
    until(&url, Duration::from_secs(10), "the jet on once slid", |s| jet(s) > 100.0).await;
    b.click("#jet-off").await;
    until(&url, Duration::from_secs(10), "the jet off", |s| jet(s) < 1.0).await;
    press(&b, true).await;
    until(&url, Duration::from_secs(10), "driving while held", |s| robot_mode(s) == "driving").await;
    // Three holds' worth of time: the page renews it.
    let held = Instant::now();
    while held.elapsed() < Duration::from_secs(3) {
        let s = status(&url).await.expect("status");
        assert_eq!(robot_mode(&s), "driving", "still held after {:?}", held.elapsed());
        tokio::time::sleep(Duration::from_millis(200)).await;
    }
    press(&b, false).await;
    let (_, took) =
        until(&url, Duration::from_secs(5), "stopped when let go", |s| robot_mode(s) != "driving").await;
    eprintln!("let go: stopped after {took:?}");
    b.assert_no_console_errors().await;

    // Held again, then the browser dies with the button down.
    press(&b, true).await;
    until(&url, Duration::from_secs(10), "driving while held again", |s| robot_mode(s) == "driving").await;
    let killed = Instant::now();
    drop(b);
    let (s, _) =
        until(&url, Duration::from_secs(5), "stopped after the browser died", |s| robot_mode(s) != "driving")
            .await;
    let took = killed.elapsed();
    assert!(
        took < Duration::from_millis(1200),
        "the robot drove {took:?} after the browser was killed (hold 1 s)"
    );
    assert_eq!(s["control"]["hand_ended"]["kind"], "manual_drive_expired", "{}", s["control"]);
    eprintln!("browser killed: stopped after {took:?}: {}", s["control"]["hand_ended"]["reason"]);
}

/// Issue 26, finding 2 (found by an operator's trial): after `kill -9` the chips stayed green,
/// the telemetry's age stayed at 0.0 s and a failed e-stop's message vanished after 7 s. Now,
/// with the station gone, every chip says unknown within 2 s, the ages count up, a failed
/// e-stop stays until dismissed; started again, the page comes back by itself and the event
/// log says how long the station was not running.
#[tokio::test]
async fn a_killed_station_is_shown_unknown_and_its_return_is_in_the_event_log() {
    let dir = tempfile::tempdir().unwrap();
    let secret = "browser-dead-station-secret-1";
    let tokens = format!("op:operator:{secret}");
    let data = dir.path().to_str().unwrap().to_owned();
    let start = |http: String| {
        let args = ["--sim", "--speedup", "3", "--tokens", &tokens, "--http", &http, "--data-dir", &data];
        Proc::spawn("station", &args)
    };
    let mut first = start("127.0.0.1:0".into());
    let url = first.line_after("station listening on ").await.trim_end_matches('/').to_owned();
    register_token(&url, secret);
    until(&url, Duration::from_secs(15), "up", |s| link_state(s) == "up").await;
    let b = Browser::start(1366, 768).await;
    b.client.goto(&format!("{url}/#token={secret}")).await.unwrap();
    b.wait_text("#link-state", Duration::from_secs(15), "link up", |t| t == "link up").await;
    b.wait_text("#socket-state", Duration::from_secs(10), "the stream live", |t| t == "station live").await;
    // Some history in the books: the station's last record before it dies.
    tokio::time::sleep(Duration::from_millis(1500)).await;

    first.child.start_kill().unwrap();
    let killed = Instant::now();
    let chips = "return ['#link-state', '#run-state', '#robot-state'].map((c) => { const e = document.querySelector(c); return [e.textContent, e.className]; })";
    let seen = eventually(Duration::from_secs(2), "every chip unknown within 2 s of the kill", || async {
        let v = b.js(chips, json!(null)).await;
        let all = v.as_array().unwrap().iter().all(|c| {
            c[0].as_str().is_some_and(|t| t.contains("unknown"))
                && c[1].as_str().is_some_and(|k| k.contains("quiet"))
        });
        if all { Ok(v) } else { Err(v) }
    })
    .await;
    eprintln!("{:?} after the kill: {seen}", killed.elapsed());
    b.screenshots_at_three_sizes("station-down").await;
    // The ages count up from the last message.
    let ages =
        "return [document.querySelector('#age').textContent, document.querySelector('#stale').textContent]";
    let a1 = b.js(ages, json!(null)).await;
    let later = eventually(Duration::from_secs(5), "the telemetry's age counting up", || async {
        let a2 = b.js(ages, json!(null)).await;
        if f(a2[0].as_str().unwrap()) > f(a1[0].as_str().unwrap()) + 1.0 { Ok(a2) } else { Err(a2) }
    })
    .await;
    assert!(later[1].as_str().is_some_and(|t| t.contains("No connection to the station for")), "{later}");
    // A failed e-stop stays until the operator dismisses it (the toast it was went after 10 s).
    b.click("#estop").await;
    b.wait_text("#estop-failed-text", Duration::from_secs(5), "the failed e-stop said", |t| {
        t.contains("EMERGENCY STOP failed") && t.contains("hardware stop")
    })
    .await;
    let shown_at = Instant::now();
    b.screenshot("console-estop-failed-1366x768.png").await;
    // (Nothing to wait for but time: it must still be there after the toast's 10 s.)
    tokio::time::sleep(Duration::from_secs(11)).await;
    assert!(b.shown("#estop-failed").await, "the failed e-stop still shown after {:?}", shown_at.elapsed());
    b.click("#estop-failed-dismiss").await;
    assert!(!b.shown("#estop-failed").await, "dismissed");

    // Started again on its address: the page comes back by itself, and the log says when the
    // station was not running.
    let port = url.rsplit(':').next().unwrap().to_owned();
    let mut second = start(format!("127.0.0.1:{port}"));
    second.line_after("station listening on ").await;
    b.wait_text("#socket-state", Duration::from_secs(20), "the stream live again", |t| t == "station live")
        .await;
    b.wait_text("#link-state", Duration::from_secs(20), "link up again", |t| t == "link up").await;
    let logged = b
        .wait_text("#events", Duration::from_secs(10), "the time away in the event log", |t| {
            t.contains("station restarted") && t.contains("its last record before was at")
        })
        .await;
    eprintln!("event log: {}", logged.lines().find(|l| l.contains("station restarted")).unwrap_or(""));
    drop(second);
}

/// The console for a whole shift (issue 26): observations, the report, the mission form.
mod coverage;
mod print;
mod shift;
