//! Every route of the API, through `oneshot` on the station's router and through a real
//! server on port 0: success, no token (401), too low a role (403), the lease held by someone
//! else (409), bad input (422 naming the field). The table below is written by hand; the test
//! compares it with the OpenAPI document, so a route missing from either fails here, and
//! every method the document does not list for a path must answer 405.

use crate::harness::*;
use axum::body::Body;
use http_body_util::BodyExt;
use reqwest::StatusCode;
use serde_json::{Value, json};
use station::Station;
use std::collections::{BTreeSet, HashMap};
use std::time::Duration;
use tokio_util::sync::CancellationToken;
use tower::ServiceExt;

const VIEWER: &str = "viewer-secret-0123456789";
const OP1: &str = "op1-secret-0123456789";
const OP2: &str = "op2-secret-0123456789";

#[derive(Clone, Copy, PartialEq)]
enum Need {
    Nothing,
    Viewer,
    Operator,
    /// Operator holding the lease.
    Lease,
}

struct Route {
    method: &'static str,
    /// As the OpenAPI document spells it.
    spec: &'static str,
    /// With `{name}`s filled from what earlier routes returned.
    path: &'static str,
    need: Need,
    /// A good body.
    body: Option<Value>,
    /// Bad input: (path or query to use instead, body, the field the 422 names).
    bad: Option<(&'static str, Option<Value>, &'static str)>,
    /// Success is only observable through a real server (the WebSocket upgrade).
    real_only: bool,
}

fn r(method: &'static str, spec: &'static str, path: &'static str, need: Need) -> Route {
    Route { method, spec, path, need, body: None, bad: None, real_only: false }
}

impl Route {
    fn body(mut self, b: Value) -> Route {
        self.body = Some(b);
        self
    }
    fn bad(mut self, path: &'static str, body: Option<Value>, field: &'static str) -> Route {
        self.bad = Some((path, body, field));
        self
    }
}

/// Every route, in an order where each success leaves the station ready for the next.
fn table() -> Vec<Route> {
    use Need::*;
    vec![
        r("GET", "/api/v1/health", "/api/v1/health", Nothing),
        r("GET", "/api/v1/openapi.json", "/api/v1/openapi.json", Nothing),
        r("GET", "/", "/", Nothing),
        r("GET", "/app.js", "/app.js", Nothing),
        r("GET", "/state.js", "/state.js", Nothing),
        r("GET", "/socket.js", "/socket.js", Nothing),
        r("GET", "/view.js", "/view.js", Nothing),
        r("GET", "/controls.js", "/controls.js", Nothing),
        r("GET", "/missions.js", "/missions.js", Nothing),
        r("GET", "/plots.js", "/plots.js", Nothing),
        r("GET", "/events.js", "/events.js", Nothing),
        r("GET", "/observations.js", "/observations.js", Nothing),
        r("GET", "/mission_form.js", "/mission_form.js", Nothing),
        r("GET", "/alarm_sound.js", "/alarm_sound.js", Nothing),
        r("GET", "/strip.js", "/strip.js", Nothing),
        r("GET", "/style.css", "/style.css", Nothing),
        r("GET", "/common.js", "/common.js", Nothing),
        r("GET", "/report.html", "/report.html", Nothing),
        r("GET", "/report.js", "/report.js", Nothing),
        r("GET", "/vendor/uplot/uPlot.iife.min.js", "/vendor/uplot/uPlot.iife.min.js", Nothing),
        r("GET", "/vendor/uplot/uPlot.min.css", "/vendor/uplot/uPlot.min.css", Nothing),
        r("GET", "/vendor/uplot/LICENSE", "/vendor/uplot/LICENSE", Nothing),
        r("GET", "/api/v1/me", "/api/v1/me", Viewer),
        r("GET", "/api/v1/status", "/api/v1/status", Viewer),
        r("GET", "/api/v1/metrics", "/api/v1/metrics", Viewer),
        r("GET", "/api/v1/control/lease", "/api/v1/control/lease", Viewer),
        r("POST", "/api/v1/control/lease", "/api/v1/control/lease", Operator)
            .body(json!({"reason": "route matrix"}))
            .bad("/api/v1/control/lease", Some(json!({"reason": ""})), "reason"),
        r("GET", "/api/v1/robot/params", "/api/v1/robot/params", Viewer),
        r("PUT", "/api/v1/robot/params/{name}", "/api/v1/robot/params/telemetry_rate_hz", Lease)
            .body(json!({"value": 50.0}))
            .bad("/api/v1/robot/params/telemetry_rate_hz", Some(json!({"value": 100000.0})), "value"),
        r("GET", "/api/v1/analysis", "/api/v1/analysis?diameter_mm=1300", Viewer).bad(
            "/api/v1/analysis?diameter_mm=1500",
            None,
            "diameter_mm",
        ),
        r("GET", "/api/v1/events", "/api/v1/events?severity=warning", Viewer).bad(
            "/api/v1/events?severity=bogus",
            None,
            "severity",
        ),
        r("GET", "/api/v1/audit", "/api/v1/audit", Viewer).bad("/api/v1/audit?from_ms=9&to_ms=1", None, "from_ms"),
        r("POST", "/api/v1/pipelines", "/api/v1/pipelines", Operator)
            .body(json!({"name": "short", "sections": [{"length_m": 50.0, "diameter_mm": 1300.0, "slope_deg": 1.0}]}))
            .bad(
                "/api/v1/pipelines",
                Some(json!({"name": "wide", "sections": [{"length_m": 50.0, "diameter_mm": 1500.0}]})),
                "sections[0].diameter_mm",
            ),
        r("PUT", "/api/v1/job", "/api/v1/job", Operator)
            .body(json!({"client": "route matrix", "asset_id": "WM-17"}))
            .bad("/api/v1/job", Some(json!({"client": ""})), "client"),
        r("GET", "/api/v1/job", "/api/v1/job", Viewer),
        r("GET", "/api/v1/pipelines", "/api/v1/pipelines", Viewer),
        r("GET", "/api/v1/pipelines/{id}", "/api/v1/pipelines/{pipeline}", Viewer).bad(
            "/api/v1/pipelines/abc",
            None,
            "path",
        ),
        r("POST", "/api/v1/missions", "/api/v1/missions", Operator)
            // A clean too fast for its arm (a gap to re-clean), then a long hold.
            .body(json!({"name": "hold", "pipeline_id": "{pipeline}", "steps": [
                {"kind": "clean", "from_m": 0.0, "to_m": 1.0, "speed_m_min": 5.0, "arm_rpm": 10.0, "jet_pressure_bar": 150.0},
                {"kind": "hold", "secs": 3600.0}]}))
            .bad(
                "/api/v1/missions",
                Some(json!({"name": "fast", "pipeline_id": "{pipeline}", "steps": [{"kind": "advance", "to_m": 10.0, "speed_m_min": 7.0}]})),
                "steps[0].speed_m_min",
            ),
        r("GET", "/api/v1/missions", "/api/v1/missions", Viewer),
        r("POST", "/api/v1/pipelines/{id}/coverage", "/api/v1/pipelines/{pipeline}/coverage", Viewer)
            .body(json!({"steps": [{"kind": "clean", "from_m": 0.0, "to_m": 10.0, "speed_m_min": 3.0, "arm_rpm": 20.0, "jet_pressure_bar": 150.0}]}))
            .bad(
                "/api/v1/pipelines/{pipeline}/coverage",
                Some(json!({"steps": [{"kind": "clean", "from_m": 0.0, "to_m": 10.0, "speed_m_min": 3.0, "arm_rpm": 40.0, "jet_pressure_bar": 150.0}]})),
                "steps[0].arm_rpm",
            ),
        r("GET", "/api/v1/missions/{id}", "/api/v1/missions/{mission}", Viewer).bad(
            "/api/v1/missions/abc",
            None,
            "path",
        ),
        r("POST", "/api/v1/missions/{id}/dry-run", "/api/v1/missions/{mission}/dry-run", Viewer).bad(
            "/api/v1/missions/abc/dry-run",
            None,
            "path",
        ),
        r("POST", "/api/v1/missions/{id}/start", "/api/v1/missions/{mission}/start", Lease).bad(
            "/api/v1/missions/abc/start",
            None,
            "path",
        ),
        r("GET", "/api/v1/runs", "/api/v1/runs", Viewer),
        r("GET", "/api/v1/runs/{id}", "/api/v1/runs/{run}", Viewer).bad("/api/v1/runs/abc", None, "path"),
        r("GET", "/api/v1/runs/{id}/history", "/api/v1/runs/{run}/history", Viewer).bad(
            "/api/v1/runs/abc/history",
            None,
            "path",
        ),
        r("GET", "/api/v1/runs/{id}/recordings", "/api/v1/runs/{run}/recordings", Viewer).bad(
            "/api/v1/runs/abc/recordings",
            None,
            "path",
        ),
        r("POST", "/api/v1/runs/{id}/observations", "/api/v1/runs/{run}/observations", Operator)
            .body(json!({"code": "joint", "chainage_m": 1.0, "note": "route matrix"}))
            .bad(
                "/api/v1/runs/{run}/observations",
                Some(json!({"code": "joint", "chainage_m": -1.0})),
                "chainage_m",
            ),
        r("GET", "/api/v1/runs/{id}/observations", "/api/v1/runs/{run}/observations", Viewer).bad(
            "/api/v1/runs/abc/observations",
            None,
            "path",
        ),
        r("GET", "/api/v1/runs/{id}/passes", "/api/v1/runs/{run}/passes", Viewer).bad(
            "/api/v1/runs/abc/passes",
            None,
            "path",
        ),
        r("GET", "/api/v1/runs/{id}/coverage", "/api/v1/runs/{run}/coverage", Viewer).bad(
            "/api/v1/runs/abc/coverage",
            None,
            "path",
        ),
        r("GET", "/api/v1/runs/{id}/report.csv", "/api/v1/runs/{run}/report.csv", Viewer).bad(
            "/api/v1/runs/abc/report.csv",
            None,
            "path",
        ),
        r("GET", "/api/v1/runs/{id}/report.pdf", "/api/v1/runs/{run}/report.pdf", Viewer).bad(
            "/api/v1/runs/abc/report.pdf",
            None,
            "path",
        ),
        r("GET", "/api/v1/recordings/{id}", "/api/v1/recordings/{recording}", Viewer).bad(
            "/api/v1/recordings/abc",
            None,
            "path",
        ),
        r("POST", "/api/v1/runs/{id}/pause", "/api/v1/runs/{run}/pause", Lease).bad(
            "/api/v1/runs/abc/pause",
            None,
            "path",
        ),
        r("POST", "/api/v1/runs/{id}/resume", "/api/v1/runs/{run}/resume", Lease).bad(
            "/api/v1/runs/abc/resume",
            None,
            "path",
        ),
        r("POST", "/api/v1/runs/{id}/abort", "/api/v1/runs/{run}/abort", Lease).bad(
            "/api/v1/runs/abc/abort",
            None,
            "path",
        ),
        r("POST", "/api/v1/runs/{id}/reclean", "/api/v1/runs/{run}/reclean", Operator).bad(
            "/api/v1/runs/abc/reclean",
            None,
            "path",
        ),
        r("POST", "/api/v1/robot/drive", "/api/v1/robot/drive", Lease)
            .body(json!({"velocity_m_min": 1.0}))
            .bad("/api/v1/robot/drive", Some(json!({"velocity_m_min": 9.0})), "velocity_m_min"),
        r("POST", "/api/v1/robot/stop", "/api/v1/robot/stop", Lease),
        r("POST", "/api/v1/robot/preload", "/api/v1/robot/preload", Lease)
            .body(json!({"frame": "front", "compression_mm": 30.0}))
            .bad("/api/v1/robot/preload", Some(json!({"frame": "front", "compression_mm": 80.0})), "compression_mm"),
        r("POST", "/api/v1/robot/arm", "/api/v1/robot/arm", Lease)
            .body(json!({"rpm": 0.0}))
            .bad("/api/v1/robot/arm", Some(json!({"rpm": 40.0})), "rpm"),
        r("POST", "/api/v1/robot/jet", "/api/v1/robot/jet", Lease)
            .body(json!({"on": false}))
            .bad("/api/v1/robot/jet", Some(json!({"on": true, "pressure_bar": 300.0})), "pressure_bar"),
        r("POST", "/api/v1/winch", "/api/v1/winch", Lease)
            .body(json!({"mode": "auto"}))
            .bad("/api/v1/winch", Some(json!({"mode": "manual", "speed_m_min": 50.0})), "speed_m_min"),
        // Any operator's e-stop, while op1 holds the lease (the 409 check does not apply).
        r("POST", "/api/v1/estop", "/api/v1/estop", Operator),
        r("POST", "/api/v1/robot/failsafes/clear", "/api/v1/robot/failsafes/clear", Lease)
            .body(json!({"failsafes": ["emergency_stop"], "reason": "route matrix"}))
            .bad(
                "/api/v1/robot/failsafes/clear",
                Some(json!({"failsafes": ["BOGUS"], "reason": "x"})),
                "failsafes[0]",
            ),
        r("POST", "/api/v1/alarms/{kind}/acknowledge", "/api/v1/alarms/emergency_stop/acknowledge", Viewer),
        r("POST", "/api/v1/alarms/{kind}/clear", "/api/v1/alarms/emergency_stop/clear", Lease)
            .body(json!({"reason": "route matrix"}))
            .bad("/api/v1/alarms/emergency_stop/clear", Some(json!({"reason": ""})), "reason"),
        r("DELETE", "/api/v1/control/lease", "/api/v1/control/lease", Lease),
        Route {
            real_only: true,
            ..r("GET", "/api/v1/ws", "/api/v1/ws?token={viewer}", Viewer).bad(
                "/api/v1/ws?token={viewer}&rate_hz=500",
                None,
                "rate_hz",
            )
        },
    ]
}

/// How requests reach the station.
#[derive(Clone)]
enum Via {
    Oneshot(axum::Router),
    Real(String),
}

impl Via {
    /// One request; no answer of the station may be a 5xx.
    async fn call(
        &self,
        method: &str,
        path: &str,
        token: Option<&str>,
        body: Option<&Value>,
    ) -> (StatusCode, Value) {
        let (status, body) = self.call_any(method, path, token, body).await;
        assert!(!status.is_server_error(), "{method} {path} answered {status}: {body}");
        (status, body)
    }

    async fn call_any(
        &self,
        method: &str,
        path: &str,
        token: Option<&str>,
        body: Option<&Value>,
    ) -> (StatusCode, Value) {
        match self {
            Via::Oneshot(router) => {
                let mut req = axum::http::Request::builder().method(method).uri(path);
                if let Some(t) = token {
                    req = req.header("authorization", format!("Bearer {t}"));
                }
                let req = match body {
                    Some(b) => req.header("content-type", "application/json").body(Body::from(b.to_string())),
                    None => req.body(Body::empty()),
                }
                .unwrap();
                let resp = router.clone().oneshot(req).await.unwrap();
                let status = StatusCode::from_u16(resp.status().as_u16()).unwrap();
                let bytes = resp.into_body().collect().await.unwrap().to_bytes();
                (status, serde_json::from_slice(&bytes).unwrap_or(Value::Null))
            }
            Via::Real(base) => {
                let c = reqwest::Client::new();
                let mut req = c.request(method.parse().unwrap(), format!("{base}{path}"));
                if let Some(t) = token {
                    req = req.bearer_auth(t);
                }
                if let Some(b) = body {
                    req = req.json(b);
                }
                let resp = req.send().await.unwrap();
                let status = resp.status();
                (status, resp.json().await.unwrap_or(Value::Null))
            }
        }
    }
}

/// Fill `{name}`s from the context (in paths and in JSON string values).
fn fill(s: &str, ctx: &HashMap<&str, String>) -> String {
    ctx.iter().fold(s.to_owned(), |acc, (k, v)| acc.replace(&format!("{{{k}}}"), v))
}

fn fill_json(v: &Value, ctx: &HashMap<&str, String>) -> Value {
    match v {
        Value::String(s) if s.starts_with('{') && s.ends_with('}') => {
            let f = fill(s, ctx);
            f.parse::<i64>().map(Value::from).unwrap_or(Value::String(f))
        }
        Value::Array(a) => Value::Array(a.iter().map(|x| fill_json(x, ctx)).collect()),
        Value::Object(o) => Value::Object(o.iter().map(|(k, x)| (k.clone(), fill_json(x, ctx))).collect()),
        other => other.clone(),
    }
}

/// Wait (up to 5 s) until the station's published state satisfies `cond`.
async fn settle(st: &Station, what: &str, cond: impl Fn(&Station) -> bool) {
    eventually(Duration::from_secs(5), what, || async { if cond(st) { Ok(()) } else { Err(()) } }).await;
}

/// The run's state as the API spells it.
fn run_state(st: &Station) -> Option<String> {
    let m = st.control.snapshot.borrow().mission.clone()?;
    Some(m.state.name().to_owned())
}

async fn station_for_matrix() -> (Station, CancellationToken, tempfile::TempDir) {
    let dir = tempfile::tempdir().unwrap();
    let mut cfg = test_config(dir.path().into());
    cfg.speedup = 4.0;
    cfg.http_rate = 10_000;
    cfg.tokens = Some(format!(
        "eve:viewer:{VIEWER},op1:operator:{OP1},op2:operator:{OP2},harness:viewer:{HARNESS_SECRET}"
    ));
    let stop = CancellationToken::new();
    let st = Station::start(cfg, stop.clone()).await.unwrap();
    let url = format!("http://{}", st.http_addr);
    until(&url, Duration::from_secs(10), "link up", |s| link_state(s) == "up").await;
    (st, stop, dir)
}

async fn matrix(via: Via, st: &Station) {
    let mut ctx: HashMap<&str, String> = HashMap::new();
    ctx.insert("pipeline", st.planned_pipeline.expect("the planned pipeline stored").to_string());
    ctx.insert("viewer", VIEWER.to_owned());
    // op1 holds the lease throughout (taking it again is the route's success case).
    let take = json!({"reason": "route matrix"});
    assert_eq!(via.call("POST", "/api/v1/control/lease", Some(OP1), Some(&take)).await.0, StatusCode::OK);
    for route in table() {
        let path = fill(route.path, &ctx);
        let body = route.body.as_ref().map(|b| fill_json(b, &ctx));
        let m = route.method;
        let what = format!("{m} {path}");
        if route.need != Need::Nothing {
            let no_token = fill(route.path, &ctx).replace(&format!("token={VIEWER}"), "token=");
            let (s, _) = via.call(m, &no_token, None, body.as_ref()).await;
            assert_eq!(s, StatusCode::UNAUTHORIZED, "{what} without a token");
            let (s, _) = via.call(m, &path, Some("not-a-token-at-all"), body.as_ref()).await;
            if !route.real_only {
                assert_eq!(s, StatusCode::UNAUTHORIZED, "{what} with an unknown token");
            }
        }
        if matches!(route.need, Need::Operator | Need::Lease) {
            let (s, b) = via.call(m, &path, Some(VIEWER), body.as_ref()).await;
            assert_eq!(s, StatusCode::FORBIDDEN, "{what} as a viewer: {b}");
        }
        if route.need == Need::Lease || route.path == "/api/v1/control/lease" && m == "POST" {
            let (s, b) = via.call(m, &path, Some(OP2), body.as_ref()).await;
            assert_eq!(
                (s, b["holder"].as_str(), b["code"].as_str()),
                (StatusCode::CONFLICT, Some("op1"), Some("lease_held")),
                "{what} while op1 holds the lease"
            );
        }
        let token = match route.need {
            Need::Nothing => None,
            Need::Viewer => Some(VIEWER),
            Need::Operator if m == "POST" && route.path == "/api/v1/estop" => Some(OP2),
            _ => Some(OP1),
        };
        if let Some((bad_path, bad_body, field)) = &route.bad {
            let bad_body = bad_body.as_ref().map(|b| fill_json(b, &ctx));
            let (s, b) = via.call(m, &fill(bad_path, &ctx), token, bad_body.as_ref()).await;
            assert_eq!(
                (s, b["field"].as_str()),
                (StatusCode::UNPROCESSABLE_ENTITY, Some(*field)),
                "{what}: bad input answers 422 naming {field}: {b}"
            );
        }
        if route.real_only {
            if let Via::Real(base) = &via {
                let ws = base.replace("http://", "ws://");
                let (mut c, _) = tokio_tungstenite::connect_async(format!("{ws}{path}")).await.unwrap();
                use futures::StreamExt;
                let m = tokio::time::timeout(Duration::from_secs(5), c.next()).await.unwrap();
                assert!(m.is_some_and(|m| m.is_ok()), "a WebSocket message");
            }
            continue;
        }
        // A robot's refusal is a 409 with its reason and the failsafes it names: a leak on the
        // robot cannot be cleared while the cabin is wet.
        if route.spec == "/api/v1/robot/failsafes/clear" {
            let faults = st.sim_faults.as_ref().expect("the embedded robot's faults");
            faults.update(|f| f.plant.leak = true);
            settle(st, "the leak latched", |st| {
                st.sim.as_ref().unwrap().borrow().failsafes.contains(protocol::Failsafes::LEAK)
            })
            .await;
            let clear = json!({"failsafes": ["leak"], "reason": "route matrix"});
            let (s, b) = via.call(m, &path, token, Some(&clear)).await;
            assert_eq!(s, StatusCode::CONFLICT, "{what}: a robot refusal is 409: {b}");
            assert_eq!(b["code"], "cause_persists", "{b}");
            assert_eq!(b["failsafes"], json!(["leak"]), "{b}");
            assert!(b["reason"].as_str().is_some_and(|r| r.contains("leak")), "{b}");
            faults.update(|f| f.plant.leak = false);
            settle(st, "the cabin dry", |st| st.link.telemetry.borrow().is_some_and(|t| !t.telemetry.leak))
                .await;
            let (s, b) = via.call("GET", "/api/v1/status", token, None).await;
            assert!(s.is_success());
            let active: Vec<_> =
                b["control"]["alarms"].as_array().unwrap().iter().map(|a| a["kind"].clone()).collect();
            assert!(active.contains(&json!("leak")), "the leak alarm stands while refused: {active:?}");
            let (s, b) =
                via.call("POST", "/api/v1/alarms/leak/clear", token, Some(&json!({"reason": "dried"}))).await;
            assert!(s.is_success(), "the leak cleared once dry: {s} {b}");
        }
        // The run's recording is listed once the store's writer commits it.
        if route.spec == "/api/v1/recordings/{id}" {
            let run_recs = format!("/api/v1/runs/{}/recordings", ctx["run"]);
            let id = eventually(Duration::from_secs(5), "the run's recording listed", || async {
                let (_, b) = via.call("GET", &run_recs, Some(VIEWER), None).await;
                b[0]["id"].as_i64().ok_or(b)
            })
            .await;
            ctx.insert("recording", id.to_string());
        }
        let path = fill(route.path, &ctx);
        let (s, b) = via.call(m, &path, token, body.as_ref()).await;
        assert!(s.is_success(), "{what} succeeds: {s} {b}");
        match route.spec {
            "/api/v1/missions" if m == "POST" => {
                ctx.insert("mission", b["id"].to_string());
            }
            "/api/v1/missions/{id}/start" => {
                ctx.insert("run", b["run_id"].to_string());
                settle(st, "the run running", |st| run_state(st).as_deref() == Some("running")).await;
            }
            "/api/v1/runs/{id}/pause" => {
                settle(st, "run paused", |st| run_state(st).as_deref() == Some("paused")).await
            }
            "/api/v1/runs/{id}/resume" => {
                settle(st, "run running again", |st| run_state(st).as_deref() == Some("running")).await
            }
            "/api/v1/runs/{id}/abort" => {
                settle(st, "run aborted", |st| run_state(st).as_deref() == Some("aborted")).await
            }
            "/api/v1/estop" => {
                settle(st, "the e-stop alarm raised", |st| st.control.snapshot.borrow().blocking.is_some())
                    .await
            }
            _ => {}
        }
        if route.spec == "/api/v1/recordings/{id}" {
            assert!(b.is_null(), "the download is the MCAP file, not JSON");
        }
    }
}

/// A Rust `Debug` form in text meant for people: a CamelCase word (`EmergencyStop`,
/// `FailsafeActive`), or a capitalised word opening a struct or tuple (`Rejected {`, `Some(`).
fn debug_form(text: &str) -> Option<String> {
    let words: Vec<(usize, &str)> = text
        .match_indices(|c: char| c.is_alphanumeric())
        .map(|(i, _)| i)
        .filter(|&i| i == 0 || !text[..i].ends_with(|c: char| c.is_alphanumeric()))
        .map(|i| {
            let end = text[i..].find(|c: char| !c.is_alphanumeric()).map_or(text.len(), |e| i + e);
            (i, &text[i..end])
        })
        .collect();
    for (i, w) in words {
        let mut chars = w.chars();
        let first_upper = chars.next().is_some_and(|c| c.is_ascii_uppercase());
        let camel = first_upper
            && w.chars().skip(1).any(|c| c.is_ascii_uppercase())
            && w.chars().any(|c| c.is_ascii_lowercase());
        let after = text[i + w.len()..].trim_start_matches(' ');
        let opens = first_upper && w.len() > 1 && (after.starts_with('{') || after.starts_with('('));
        if camel || opens {
            return Some(w.to_owned());
        }
    }
    None
}

#[test]
fn the_debug_form_detector_finds_debug_text() {
    assert_eq!(debug_form("Rejected { reason: FailsafeActive }").as_deref(), Some("Rejected"));
    assert_eq!(debug_form("EmergencyStop").as_deref(), Some("EmergencyStop"));
    assert_eq!(debug_form("Some(3)").as_deref(), Some("Some"));
    assert_eq!(debug_form("the robot holds latched failsafes: emergency_stop"), None);
    assert_eq!(debug_form("{\"velocity_m_min\":1.0}"), None);
    assert_eq!(debug_form("link up: preload front 31.2 mm (HTTP 200)"), None);
}

/// Every event and audit row of the matrix: kinds and actions are snake_case words, and no
/// text holds a Rust `Debug` form. The e-stop is one command, audited once under the token.
async fn the_books_hold_words_not_debug_text(via: &Via) {
    // The store's writer commits every 50 ms: wait for the matrix's last rows.
    let (events, audit) = eventually(Duration::from_secs(5), "the matrix's rows committed", || async {
        let (_, events) = via.call("GET", "/api/v1/events", Some(VIEWER), None).await;
        let (_, audit) = via.call("GET", "/api/v1/audit", Some(VIEWER), None).await;
        let leak_cleared =
            events.as_array().unwrap().iter().any(|e| e["kind"] == "leak" && e["phase"] == "cleared");
        let released = audit.as_array().unwrap().iter().any(|a| a["action"] == "release_lease");
        if leak_cleared && released { Ok((events, audit)) } else { Err((leak_cleared, released)) }
    })
    .await;
    let (events, audit) = (events.as_array().unwrap(), audit.as_array().unwrap());
    assert!(events.len() > 5 && audit.len() > 20, "{} events, {} audit rows", events.len(), audit.len());
    let snake = |w: &str| {
        !w.is_empty() && w.chars().all(|c| c.is_ascii_lowercase() || c.is_ascii_digit() || c == '_')
    };
    for e in events {
        for f in ["kind", "phase", "severity", "source"] {
            assert!(snake(e[f].as_str().unwrap()), "event {f} is not a snake_case word: {e}");
        }
        assert_eq!(debug_form(e["reason"].as_str().unwrap()), None, "event reason: {e}");
    }
    for a in audit {
        assert!(snake(a["action"].as_str().unwrap()), "audit action: {a}");
        for f in ["detail", "result"] {
            assert_eq!(debug_form(a[f].as_str().unwrap()), None, "audit {f}: {a}");
        }
    }
    let estops = |who: &str| {
        audit
            .iter()
            .filter(|a| {
                a["action"] == "emergency_stop"
                    && a["who"] == who
                    && a["result"] != "refused: this needs the operator role; the token has viewer"
            })
            .count()
    };
    assert_eq!(estops("op2"), 1, "the e-stop audited once under the token's name");
    assert_eq!(estops("control"), 1, "one EmergencyStop sent to the robot");
}

#[tokio::test]
async fn every_route_through_oneshot() {
    let (st, stop, _dir) = station_for_matrix().await;
    let via = Via::Oneshot(st.router.clone());
    matrix(via.clone(), &st).await;
    the_books_hold_words_not_debug_text(&via).await;
    // The router holds the store: drop it, or the store's writer never ends.
    drop(via);
    stop.cancel();
    st.join().await;
}

#[tokio::test]
async fn every_route_through_a_real_server() {
    let (st, stop, _dir) = station_for_matrix().await;
    let via = Via::Real(format!("http://{}", st.http_addr));
    matrix(via.clone(), &st).await;
    the_books_hold_words_not_debug_text(&via).await;
    stop.cancel();
    st.join().await;
}

#[tokio::test]
async fn the_openapi_document_lists_every_route_the_router_serves() {
    let dir = tempfile::tempdir().unwrap();
    let stop = CancellationToken::new();
    let mut cfg = test_config(dir.path().into());
    cfg.http_rate = 10_000;
    let st = Station::start(cfg, stop.clone()).await.unwrap();
    let via = Via::Oneshot(st.router.clone());
    let (s, doc) = via.call("GET", "/api/v1/openapi.json", None, None).await;
    assert_eq!(s, StatusCode::OK);
    let methods = ["get", "put", "post", "delete", "patch"];
    let mut spec = BTreeSet::new();
    for (path, item) in doc["paths"].as_object().unwrap() {
        for m in methods {
            if let Some(op) = item.get(m) {
                spec.insert((m.to_uppercase(), path.clone()));
                assert!(
                    op["responses"].as_object().is_some_and(|r| !r.is_empty()),
                    "{m} {path} has responses"
                );
            }
        }
    }
    let table: BTreeSet<_> = table().iter().map(|r| (r.method.to_owned(), r.spec.to_owned())).collect();
    let missing: Vec<_> = table.difference(&spec).collect();
    let extra: Vec<_> = spec.difference(&table).collect();
    assert!(missing.is_empty(), "served but not in the OpenAPI document: {missing:?}");
    assert!(extra.is_empty(), "in the OpenAPI document but not tested here: {extra:?}");
    // Request bodies have schemas.
    let drive =
        &doc["paths"]["/api/v1/robot/drive"]["post"]["requestBody"]["content"]["application/json"]["schema"];
    assert!(drive.is_object(), "POST /robot/drive documents its body");
    // The router serves exactly those methods: any other on a listed path is 405.
    let concrete = |p: &str| p.replace("{id}", "1").replace("{name}", "wheel_mu").replace("{kind}", "leak");
    for path in doc["paths"].as_object().unwrap().keys() {
        for m in methods {
            let listed = spec.contains(&(m.to_uppercase(), path.clone()));
            let (s, _) = via.call(&m.to_uppercase(), &concrete(path), None, None).await;
            if listed {
                assert!(
                    s != StatusCode::NOT_FOUND && s != StatusCode::METHOD_NOT_ALLOWED,
                    "{m} {path} is routed: {s}"
                );
            } else {
                assert_eq!(
                    s,
                    StatusCode::METHOD_NOT_ALLOWED,
                    "{m} {path} is not in the document, so not served"
                );
            }
        }
    }
    // And a path the document does not have is not served.
    assert_eq!(via.call("GET", "/api/v1/nothing-here", None, None).await.0, StatusCode::NOT_FOUND);
    drop(via);
    stop.cancel();
    st.join().await;
}

#[tokio::test]
async fn request_size_and_rate_limits_spare_the_emergency_stop() {
    let dir = tempfile::tempdir().unwrap();
    let mut cfg = test_config(dir.path().into());
    cfg.http_rate = 1;
    cfg.tokens = Some(format!("op1:operator:{OP1},harness:viewer:{HARNESS_SECRET}"));
    let stop = CancellationToken::new();
    let st = Station::start(cfg, stop.clone()).await.unwrap();
    let via = Via::Real(format!("http://{}", st.http_addr));
    // A body over 64 KiB is refused before it is parsed.
    let big = json!({"reason": "x".repeat(100 * 1024)});
    assert_eq!(
        via.call("POST", "/api/v1/control/lease", Some(OP1), Some(&big)).await.0,
        StatusCode::PAYLOAD_TOO_LARGE
    );
    // One request a second, a burst of two: the next ones are 429 with Retry-After…
    let mut statuses = Vec::new();
    for _ in 0..4 {
        statuses.push(via.call("GET", "/api/v1/control/lease", Some(OP1), None).await.0);
    }
    assert!(statuses.contains(&StatusCode::TOO_MANY_REQUESTS), "{statuses:?}");
    // …while the emergency stop still goes through.
    let (s, b) = via.call("POST", "/api/v1/estop", Some(OP1), None).await;
    assert_eq!(s, StatusCode::OK, "{b}");
    // CORS is off: no Access-Control-Allow-Origin for another site's page.
    let Via::Real(base) = &via else { unreachable!() };
    let resp = reqwest::Client::new()
        .get(format!("{base}/api/v1/health"))
        .header("origin", "http://elsewhere.example")
        .send()
        .await
        .unwrap();
    assert!(resp.headers().get("access-control-allow-origin").is_none());
    stop.cancel();
    st.join().await;
}

/// Issue 11, finding 1: a different `Authorization: Bearer bogus-N` on every request got 803 164
/// answers 401 and none 429 (the limiter was keyed on the raw header, one new bucket each).
#[tokio::test]
async fn a_new_bogus_token_on_every_request_is_limited_by_address_and_spares_the_operators() {
    let dir = tempfile::tempdir().unwrap();
    let mut cfg = test_config(dir.path().into());
    cfg.http_rate = 5;
    cfg.tokens = Some(format!("op1:operator:{OP1},harness:viewer:{HARNESS_SECRET}"));
    let stop = CancellationToken::new();
    let st = Station::start(cfg, stop.clone()).await.unwrap();
    let base = format!("http://{}", st.http_addr);
    let c = reqwest::Client::new();
    let mut by_status = std::collections::BTreeMap::new();
    for i in 0..300 {
        let r =
            c.get(format!("{base}/api/v1/status")).bearer_auth(format!("bogus-{i}")).send().await.unwrap();
        *by_status.entry(r.status().as_u16()).or_insert(0) += 1;
    }
    eprintln!("300 requests, each with a new bogus token: {by_status:?}");
    assert!(by_status.get(&429).copied().unwrap_or(0) >= 150, "limited by address: {by_status:?}");
    // The operator's token has its own allowance: the flood from that address does not starve it.
    let r = c.get(format!("{base}/api/v1/status")).bearer_auth(OP1).send().await.unwrap();
    assert_eq!(r.status(), 200, "the operator is served");
    stop.cancel();
    st.join().await;
}

/// Issue 11, finding 12: a 413 was plain text (and a chunked body beyond the limit got 422);
/// an unknown field was named `x.x`; names took NUL, ESC and bidirectional overrides up to
/// 60 KB; every viewer's `GET /robot/params` sent six `GetParam`s to the robot.
#[tokio::test]
async fn the_smaller_edges_oversized_bodies_unknown_fields_control_characters_and_parameter_reads() {
    let dir = tempfile::tempdir().unwrap();
    let mut cfg = test_config(dir.path().into());
    cfg.tokens = Some(format!("op1:operator:{OP1},eve:viewer:{VIEWER},harness:viewer:{HARNESS_SECRET}"));
    let stop = CancellationToken::new();
    let st = Station::start(cfg, stop.clone()).await.unwrap();
    let base = format!("http://{}", st.http_addr);
    until(&base, Duration::from_secs(10), "link up", |s| link_state(s) == "up").await;
    let via = Via::Real(base.clone());
    let c = reqwest::Client::new();

    // Beyond the body limit, declared or chunked: 413 in JSON naming the limit.
    let big = json!({"reason": "x".repeat(100 * 1024)}).to_string();
    let declared = c
        .post(format!("{base}/api/v1/control/lease"))
        .bearer_auth(OP1)
        .header("content-type", "application/json")
        .body(big.clone())
        .send()
        .await
        .unwrap();
    assert_eq!(declared.status(), StatusCode::PAYLOAD_TOO_LARGE);
    let b: Value = declared.json().await.expect("a JSON body");
    assert_eq!((b["field"].as_str(), b["max"].as_u64()), (Some("body"), Some(64 * 1024)), "{b}");
    // The same body chunked (no length declared), by hand over a socket.
    let chunked = {
        use tokio::io::{AsyncReadExt, AsyncWriteExt};
        let mut sock = tokio::net::TcpStream::connect(st.http_addr).await.unwrap();
        let head = format!(
            "POST /api/v1/control/lease HTTP/1.1\r\nhost: x\r\nauthorization: Bearer {OP1}\r\n\
             content-type: application/json\r\ntransfer-encoding: chunked\r\nconnection: close\r\n\r\n"
        );
        sock.write_all(head.as_bytes()).await.unwrap();
        for chunk in big.as_bytes().chunks(4096) {
            let framed = [format!("{:x}\r\n", chunk.len()).as_bytes(), chunk, b"\r\n"].concat();
            if sock.write_all(&framed).await.is_err() {
                break; // the station answered and closed early
            }
        }
        let _ = sock.write_all(b"0\r\n\r\n").await;
        let mut answer = Vec::new();
        let _ = tokio::time::timeout(Duration::from_secs(10), sock.read_to_end(&mut answer)).await;
        String::from_utf8_lossy(&answer).into_owned()
    };
    assert!(chunked.starts_with("HTTP/1.1 413"), "{chunked}");
    let body = chunked.split_once("\r\n\r\n").map_or("", |(_, b)| b);
    // (The body may itself be chunked: find the JSON object in it.)
    let json_text = &body[body.find('{').unwrap_or(0)..=body.rfind('}').unwrap_or(0)];
    let b: Value = serde_json::from_str(json_text).unwrap_or_else(|e| panic!("{e}: {chunked}"));
    assert_eq!(b["max"].as_u64(), Some(64 * 1024), "{b}");

    // An unknown field is named once.
    let (s, b) =
        via.call("POST", "/api/v1/control/lease", Some(OP1), Some(&json!({"reason": "r", "x": 1}))).await;
    assert_eq!((s, b["field"].as_str()), (StatusCode::UNPROCESSABLE_ENTITY, Some("x")), "{b}");

    // Control characters, bidirectional overrides and very long names are refused, naming
    // the field and the limit.
    for (name, why) in [
        ("bad\u{0}name", "control characters"),
        ("esc\u{1b}[31m", "control characters"),
        ("evil\u{202e}txt.exe", "bidirectional"),
    ] {
        let (s, b) = via
            .call(
                "POST",
                "/api/v1/pipelines",
                Some(OP1),
                Some(&json!({"name": name, "sections": [{"length_m": 10.0, "diameter_mm": 1400.0}]})),
            )
            .await;
        assert_eq!(
            (s, b["field"].as_str()),
            (StatusCode::UNPROCESSABLE_ENTITY, Some("name")),
            "{name:?}: {b}"
        );
        assert!(b["error"].as_str().unwrap().contains(why), "{b}");
    }
    let (s, b) =
        via.call("POST", "/api/v1/control/lease", Some(OP1), Some(&json!({"reason": "r".repeat(501)}))).await;
    assert_eq!((s, b["field"].as_str()), (StatusCode::UNPROCESSABLE_ENTITY, Some("reason")), "{b}");
    assert!(b["error"].as_str().unwrap().contains("500 characters"), "{b}");

    // A viewer's reloads of the parameters send the robot nothing after the first read, within
    // one link session (a new session reads them again: on a loaded machine the link may be
    // re-established meanwhile, and then the reloads are tried again, at most three times).
    // The link publishes its command counters with each heartbeat it sends, so each count is
    // read once a heartbeat has been sent after what it counts (CI saw the first read's six
    // commands counted only after the reloads).
    let sum = |text: &str, name: &str| -> f64 {
        text.lines()
            .filter(|l| l.starts_with(name))
            .filter_map(|l| l.rsplit(' ').next()?.parse::<f64>().ok())
            .sum()
    };
    let metrics = || async {
        let text = c
            .get(format!("{base}/api/v1/metrics"))
            .bearer_auth(VIEWER)
            .send()
            .await
            .unwrap()
            .text()
            .await
            .unwrap();
        let tx = text
            .lines()
            .filter(|l| l.starts_with("station_link_frames_total") && l.contains("\"tx\""))
            .filter_map(|l| l.rsplit(' ').next()?.parse::<f64>().ok())
            .sum::<f64>();
        (sum(&text, "station_commands_total"), sum(&text, "station_link_sessions_total"), tx)
    };
    // The counts as published after a heartbeat sent from now on.
    let settled = || async {
        let (_, _, tx) = metrics().await;
        eventually(Duration::from_secs(10), "a heartbeat published the link's counters", || async {
            let m = metrics().await;
            if m.2 > tx { Ok(m) } else { Err(m) }
        })
        .await
    };
    let mut tries = 0;
    loop {
        tries += 1;
        let (s, first) = via.call("GET", "/api/v1/robot/params", Some(VIEWER), None).await;
        assert_eq!(s, StatusCode::OK, "{first}");
        let (before, session, _) = settled().await;
        assert!(session >= 1.0, "no link session counted");
        for _ in 0..5 {
            let (s, again) = via.call("GET", "/api/v1/robot/params", Some(VIEWER), None).await;
            assert_eq!(s, StatusCode::OK, "{again}");
            if session == metrics().await.1 {
                assert_eq!(again, first, "a reload within one session changed the parameters");
            }
        }
        let (after, session_after, _) = settled().await;
        if session_after == session {
            assert_eq!(after, before, "five reloads sent the robot commands");
            break;
        }
        assert!(tries < 3, "the link was re-established during each of three tries");
    }
    stop.cancel();
    st.join().await;
}
