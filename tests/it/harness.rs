//! Shared helpers: finding the binaries, spawning them, reading what they print, polling the
//! status endpoint until a condition holds (with a deadline, never a bare sleep).

use serde_json::Value;
use std::path::PathBuf;
use std::process::Stdio;
use std::time::{Duration, Instant};
use tokio::io::{AsyncBufReadExt, BufReader};
use tokio::process::{Child, ChildStdout, Command};

/// A workspace binary next to this test's executable (`target/<profile>/<name>`), or in
/// `E2E_BIN_DIR` when set (the soak runs the release station from the debug tests).
pub fn bin(name: &str) -> PathBuf {
    let dir = match std::env::var_os("E2E_BIN_DIR") {
        Some(d) => PathBuf::from(d),
        None => {
            let exe = std::env::current_exe().expect("test executable path");
            exe.parent().and_then(|d| d.parent()).expect("target/<profile>/deps").to_owned()
        }
    };
    let path = dir.join(name);
    assert!(
        path.exists(),
        "{} is missing: build the binaries first (`cargo build --workspace --bins`, which the README's test command does)",
        path.display()
    );
    path
}

/// A child process that is killed when dropped, with its stdout lines readable.
pub struct Proc {
    /// The process.
    pub child: Child,
    lines: tokio::io::Lines<BufReader<ChildStdout>>,
    /// The lines read so far.
    pub seen: Vec<String>,
}

impl Proc {
    /// Stop the process for `span` (SIGSTOP, then SIGCONT): the kernel does not schedule it,
    /// as a machine busy at a higher priority would leave it.
    pub async fn stop_for(&self, span: Duration) {
        let pid = self.child.id().expect("running").to_string();
        let kill = |sig: &str| {
            let sent = std::process::Command::new("kill").args([sig, &pid]).status().unwrap();
            assert!(sent.success(), "kill {sig} {pid}");
        };
        kill("-STOP");
        // (The fault's length, not a wait for an event.)
        tokio::time::sleep(span).await;
        kill("-CONT");
    }

    /// Spawn `name` with `args`.
    pub fn spawn(name: &str, args: &[&str]) -> Proc {
        Proc::spawn_with(name, args, Stdio::inherit())
    }

    /// Spawn `name` with `args` and its standard input a pipe (`child.stdin`), for
    /// robot-stub's `fault …` commands.
    pub fn spawn_fed(name: &str, args: &[&str]) -> Proc {
        Proc::spawn_with(name, args, Stdio::piped())
    }

    fn spawn_with(name: &str, args: &[&str], stdin: Stdio) -> Proc {
        let mut child = Command::new(bin(name))
            .args(args)
            .stdin(stdin)
            .env("RUST_LOG", std::env::var("CHILD_LOG").unwrap_or_else(|_| "warn".into()))
            .stdout(Stdio::piped())
            .stderr(Stdio::inherit())
            .kill_on_drop(true)
            .spawn()
            .unwrap_or_else(|e| panic!("spawning {name}: {e}"));
        let lines = BufReader::new(child.stdout.take().expect("piped stdout")).lines();
        Proc { child, lines, seen: Vec::new() }
    }

    /// Wait (up to 10 s) for a stdout line starting with `prefix`; returns the rest of it.
    pub async fn line_after(&mut self, prefix: &str) -> String {
        self.line_after_within(prefix, Duration::from_secs(10)).await
    }

    /// [`Proc::line_after`], waiting up to `limit`.
    pub async fn line_after_within(&mut self, prefix: &str, limit: Duration) -> String {
        let read = async {
            while let Some(line) = self.lines.next_line().await.expect("reading stdout") {
                self.seen.push(line.clone());
                if let Some(rest) = line.strip_prefix(prefix) {
                    return rest.trim().to_owned();
                }
            }
            panic!("process exited before printing {prefix:?}");
        };
        tokio::time::timeout(limit, read)
            .await
            .unwrap_or_else(|_| panic!("no line {prefix:?} within {limit:?}"))
    }

    /// SIGKILL and reap.
    pub async fn kill(&mut self) {
        self.child.kill().await.expect("kill");
    }
}

/// The viewer token the harness reads status with, on stations it did not give `--sim` alone
/// (add `harness:viewer:{HARNESS_SECRET}` to the tokens of an in-process station).
pub const HARNESS_SECRET: &str = "harness-viewer-secret-0123";

/// Tokens of stations whose token is not [`HARNESS_SECRET`], by base URL.
static TOKENS: std::sync::Mutex<Vec<(String, String)>> = std::sync::Mutex::new(Vec::new());

/// Read `base`'s status with `token` from now on.
pub fn register_token(base: &str, token: &str) {
    TOKENS.lock().unwrap().push((base.to_owned(), token.to_owned()));
}

/// The token the harness uses for `base`.
pub fn token_for(base: &str) -> String {
    let t = TOKENS.lock().unwrap();
    t.iter().rev().find(|(b, _)| b == base).map_or_else(|| HARNESS_SECRET.to_owned(), |(_, t)| t.clone())
}

/// Start the station binary with `args` plus an ephemeral HTTP port; returns the process and
/// its base URL. In `--sim` with no `--tokens` the station makes its operator token, which the
/// harness reads from the data directory; otherwise it adds its own viewer token.
pub async fn station(args: &[&str], data_dir: &std::path::Path) -> (Proc, String) {
    station_within(args, data_dir, Duration::from_secs(10)).await
}

/// [`station`], waiting up to `limit` for it to listen (a station started at the lowest
/// priority beside the suite).
pub async fn station_within(args: &[&str], data_dir: &std::path::Path, limit: Duration) -> (Proc, String) {
    let mut all = vec!["--http", "127.0.0.1:0", "--data-dir", data_dir.to_str().unwrap()];
    all.extend_from_slice(args);
    let own = format!("harness:viewer:{HARNESS_SECRET}");
    let sim_token = args.contains(&"--sim") && !args.contains(&"--tokens");
    if !sim_token && !args.contains(&"--tokens") {
        all.extend(["--tokens", &own]);
    }
    let mut p = Proc::spawn("station", &all);
    let url = p.line_after_within("station listening on ", limit).await.trim_end_matches('/').to_owned();
    if sim_token {
        let t = std::fs::read_to_string(data_dir.join("operator.token")).expect("the sim operator token");
        register_token(&url, t.trim());
    } else {
        // (Over whatever an earlier station on this port left: ports come round.)
        register_token(&url, HARNESS_SECRET);
    }
    (p, url)
}

/// GET `{base}{path}` with the harness's token for `base` (None if the request fails). A
/// token registered for `base` that is refused is one of an earlier station whose port this
/// one got again (ephemeral ports come round in a long run; seen: a handshake test's
/// in-process station read with a finished sim station's token): the harness's own viewer
/// token is tried then.
pub async fn get_as_harness(base: &str, path: &str) -> Option<reqwest::Response> {
    let c = reqwest::Client::new();
    let token = token_for(base);
    let r = c.get(format!("{base}{path}")).bearer_auth(&token).send().await.ok()?;
    if r.status() == reqwest::StatusCode::UNAUTHORIZED && token != HARNESS_SECRET {
        return c.get(format!("{base}{path}")).bearer_auth(HARNESS_SECRET).send().await.ok();
    }
    Some(r)
}

/// GET `{base}/api/v1/status` as JSON (None if the station does not answer).
pub async fn status(base: &str) -> Option<Value> {
    let r = get_as_harness(base, "/api/v1/status").await?;
    if !r.status().is_success() {
        return None;
    }
    r.json().await.ok()
}

/// The one wait helper of the tests: poll `probe` every 20 ms until it yields a value, and
/// return it; panic naming `what` (and the last thing seen, from `probe`'s `Err`) after
/// `limit`. Never a bare sleep: the wait ends on the event itself.
pub async fn eventually<T, E: std::fmt::Debug, Fut: std::future::Future<Output = Result<T, E>>>(
    limit: Duration,
    what: &str,
    mut probe: impl FnMut() -> Fut,
) -> T {
    let start = Instant::now();
    let mut last = None;
    while start.elapsed() < limit {
        match probe().await {
            Ok(v) => return v,
            Err(seen) => last = Some(seen),
        }
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    panic!("not {what} within {limit:?}; last seen: {last:?}");
}

/// Poll the status until `cond` holds (through [`eventually`]); panics with the last status
/// after `limit`. Returns the status that satisfied it and the time it took.
/// Read `/status` every 100 ms for `span` of wall time and `check` each document: a condition
/// that must hold throughout, not one waited for.
pub async fn throughout(url: &str, span: Duration, check: impl Fn(&Value)) {
    let start = Instant::now();
    while start.elapsed() < span {
        if let Some(s) = status(url).await {
            check(&s);
        }
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
}

pub async fn until(
    base: &str,
    limit: Duration,
    what: &str,
    cond: impl Fn(&Value) -> bool,
) -> (Value, Duration) {
    let start = Instant::now();
    let s = eventually(limit, what, || async {
        match status(base).await {
            Some(s) if cond(&s) => Ok(s),
            Some(s) => Err(Brief(brief(&s), s)),
            None => Err(Brief("the station did not answer".into(), Value::Null)),
        }
    })
    .await;
    (s, start.elapsed())
}

/// A status as a failing wait prints it: the fields a reader looks at first, on one line,
/// then the whole document on one line (short enough to be read in a CI log's tail).
struct Brief(String, Value);

impl std::fmt::Debug for Brief {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}\n  whole status: {}", self.0, self.1)
    }
}

/// The status's link, run, alarms, robot and winch, on one line.
pub fn brief(s: &Value) -> String {
    let kinds = |v: &Value| -> Vec<String> {
        v.as_array()
            .map(|a| a.iter().map(|x| x["kind"].as_str().or(x.as_str()).unwrap_or("?").to_owned()).collect())
            .unwrap_or_default()
    };
    let (t, w, m) = (&s["telemetry"], &s["winch"], &s["control"]["mission"]);
    format!(
        "link {} | run {} {} | alarms {:?} | robot mode {} at {} m, {} m/min, failsafes {:?} | \
         winch {} (told {} {} m/min {} N): line {} m/min, payout {} m, tension {} N, faults {}, age {} ms",
        link_state(s),
        m["state"],
        m["reason"],
        kinds(&s["control"]["alarms"]),
        t["mode"],
        t["odometry_m"],
        t["speed_m_min"],
        kinds(&t["failsafes"]),
        w["mode"],
        w["commanded"],
        w["commanded_speed_m_min"],
        w["commanded_tension_n"],
        w["line_speed_m_min"],
        w["payout_m"],
        w["tension_n"],
        w["faults"],
        w["age_ms"],
    )
}

/// The link state of a status document.
pub fn link_state(s: &Value) -> &str {
    s["link"]["state"].as_str().unwrap_or("?")
}

/// The robot time of a status document's telemetry.
pub fn robot_time(s: &Value) -> Option<f64> {
    s["telemetry"]["robot_time_s"].as_f64()
}

/// `Config::sim_for_tests` with the harness's viewer token, so [`status`] can read it.
pub fn test_config(data_dir: PathBuf) -> station::Config {
    let mut cfg = station::Config::sim_for_tests(data_dir);
    cfg.tokens = Some(format!("harness:viewer:{HARNESS_SECRET}"));
    cfg
}

/// The records of a station that was stopped cleanly during run 1: the run `stopped`, its
/// recording closed and opening with its summary, no link loss logged, the robot's stop
/// confirmed (audited by the control task as done).
pub async fn stopped_cleanly(db: &std::path::Path) {
    use station::ids::{RecordingState, RunId, RunState};
    let (store, _) = station::store::Store::open(db).await.unwrap();
    let runs = store.runs().await.unwrap();
    assert_eq!(runs[0].state, RunState::Stopped, "the run says the station stopped it");
    let recs = store.recordings(RunId(1)).await.unwrap();
    assert_eq!(recs[0].state, RecordingState::Closed, "{recs:?}");
    let bytes = std::fs::read(&recs[0].path).unwrap();
    mcap::Summary::read(&bytes).unwrap().expect("the MCAP opens with its summary and footer");
    let events = store.events(0, i64::MAX, "info").await.unwrap();
    assert!(
        !events.iter().any(|e| e.kind == "link_loss"),
        "no link loss logged for a clean shutdown: {events:?}"
    );
    let audit = store.audit(0, i64::MAX).await.unwrap();
    assert!(
        audit.iter().any(|a| a.who == "control" && a.action == "stop" && a.result == "done"),
        "the robot confirmed its stop: {audit:?}"
    );
}

/// A figure of the station's `/metrics`: the value on the line starting `line_start`.
pub async fn metric(url: &str, line_start: &str) -> f64 {
    let text =
        get_as_harness(url, "/api/v1/metrics").await.expect("the station's /metrics").text().await.unwrap();
    text.lines()
        .find_map(|l| l.strip_prefix(line_start)?.trim().parse().ok())
        .unwrap_or_else(|| panic!("no {line_start} in\n{text}"))
}

/// `n` WebSocket clients of `/api/v1/ws` (the harness's token for `url`), each reading
/// everything the station sends as fast as it comes; each task ends with the messages it read.
pub async fn ws_readers(url: &str, n: usize) -> Vec<tokio::task::JoinHandle<u64>> {
    use futures::StreamExt;
    let ws_addr = url.trim_start_matches("http://").to_owned();
    let mut v = Vec::new();
    for _ in 0..n {
        let (mut ws, _) =
            tokio_tungstenite::connect_async(format!("ws://{ws_addr}/api/v1/ws?token={}", token_for(url)))
                .await
                .expect("a WebSocket client");
        v.push(tokio::spawn(async move {
            let mut n = 0u64;
            while let Some(Ok(_)) = ws.next().await {
                n += 1;
            }
            n
        }));
    }
    v
}

/// Renews `token`'s motion by hand as a console with its Drive button held does: the WebSocket
/// message `{"type": "hold"}` every 200 ms, for as long as the returned task runs (abort it, or
/// drop the guard, to let go). For tests that drive by hand for longer than a hold.
pub struct Holding(tokio::task::JoinHandle<()>);

impl Drop for Holding {
    fn drop(&mut self) {
        self.0.abort();
    }
}

/// Start holding (see [`Holding`]) on the station at `url` with `token`.
pub async fn hold_by_hand(url: &str, token: &str) -> Holding {
    use futures::SinkExt;
    let addr = url.trim_start_matches("http://").to_owned();
    let (mut ws, _) =
        tokio_tungstenite::connect_async(format!("ws://{addr}/api/v1/ws?token={token}&rate_hz=1"))
            .await
            .expect("a WebSocket to hold with");
    Holding(tokio::spawn(async move {
        use futures::StreamExt;
        let mut tick = tokio::time::interval(Duration::from_millis(200));
        loop {
            tokio::select! {
                _ = tick.tick() => {
                    let hold = tokio_tungstenite::tungstenite::Message::Text(r#"{"type":"hold","hold_s":2}"#.into());
                    if ws.send(hold).await.is_err() {
                        return;
                    }
                }
                m = ws.next() => if m.is_none() { return },
            }
        }
    }))
}
