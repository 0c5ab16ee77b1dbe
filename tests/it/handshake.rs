//! The station against fake robots that speak another version, another schema, or skip the
//! handshake. The fakes are in-test TCP peers built from the protocol crate's codec.

use crate::harness::*;
use futures::{SinkExt, StreamExt};
use protocol::codec::RobotCodec;
use protocol::*;
use station::Station;
use std::time::Duration;
use tokio::net::TcpListener;
use tokio_util::codec::Framed;
use tokio_util::sync::CancellationToken;

/// Start a station in-process against `tcp:addr`.
async fn station_against(
    addr: std::net::SocketAddr,
    dir: &std::path::Path,
) -> (Station, String, CancellationToken) {
    let mut cfg = test_config(dir.to_path_buf());
    cfg.sim = false;
    cfg.link = Some(format!("tcp:{addr}").parse().unwrap());
    let stop = CancellationToken::new();
    let st = Station::start(cfg, stop.clone()).await.unwrap();
    let url = format!("http://{}", st.http_addr);
    (st, url, stop)
}

/// A fake robot that answers every Hello with `ack`, after sending `before` first.
async fn fake_robot(before: Vec<Uplink>, ack: Option<HelloAck>) -> std::net::SocketAddr {
    let listener = TcpListener::bind("127.0.0.1:0").await.unwrap();
    let addr = listener.local_addr().unwrap();
    tokio::spawn(async move {
        loop {
            let Ok((s, _)) = listener.accept().await else {
                return;
            };
            let before = before.clone();
            tokio::spawn(async move {
                let mut f = Framed::new(s, RobotCodec::new());
                for m in before {
                    let _ = f.send(m).await;
                }
                while let Some(Ok(Ok(env))) = f.next().await {
                    if let (Downlink::Hello(_), Some(ack)) = (env.msg, ack) {
                        let _ = f.send(Uplink::HelloAck(ack)).await;
                    }
                }
            });
        }
    });
    addr
}

#[tokio::test]
async fn a_robot_of_another_version_is_refused_naming_both_versions() {
    let dir = tempfile::tempdir().unwrap();
    let addr =
        fake_robot(vec![], Some(HelloAck { version: 99, schema: Fingerprint(0x1234), accepted: false }))
            .await;
    let (st, url, stop) = station_against(addr, dir.path()).await;
    let (s, _) = until(&url, Duration::from_secs(5), "refused", |s| link_state(s) == "refused").await;
    let err = s["link"]["last_error"].as_str().unwrap();
    assert!(
        err.contains(&format!("station speaks v{PROTOCOL_VERSION} (schema {SCHEMA_FINGERPRINT})")),
        "{err}"
    );
    assert!(err.contains("robot speaks v99 (schema 0x0000000000001234)"), "{err}");
    assert_eq!(s["link"]["peer"]["protocol_version"], 99);
    assert_eq!(s["link"]["sessions"], 0);
    stop.cancel();
    st.join().await;
}

/// Issue 14, acceptance 5, and issue 23 (v3): robots of older versions (v1 before `SetBend`,
/// v2 before supersession), answering the v3 Hello as such robots do (their own version and
/// fingerprint, not accepted), are refused by the new station with both versions named.
#[tokio::test]
async fn v1_and_v2_robots_are_refused_by_the_v3_station_naming_both_versions() {
    assert_eq!(PROTOCOL_VERSION, 3);
    for (version, schema, hex) in [
        (1, Fingerprint(0xb891_658f_784a_c86a), "0xb891658f784ac86a"),
        (2, Fingerprint(0x0f84_ee36_d3d8_2d97), "0x0f84ee36d3d82d97"),
    ] {
        assert_ne!(SCHEMA_FINGERPRINT, schema, "v3 changed the schema");
        let dir = tempfile::tempdir().unwrap();
        let addr = fake_robot(vec![], Some(HelloAck { version, schema, accepted: false })).await;
        let (st, url, stop) = station_against(addr, dir.path()).await;
        let (s, _) = until(&url, Duration::from_secs(5), "refused", |s| link_state(s) == "refused").await;
        let err = s["link"]["last_error"].as_str().unwrap();
        assert!(err.contains(&format!("station speaks v3 (schema {SCHEMA_FINGERPRINT})")), "{err}");
        assert!(err.contains(&format!("robot speaks v{version} (schema {hex})")), "{err}");
        assert_eq!(s["link"]["sessions"], 0);
        stop.cancel();
        st.join().await;
    }
}

#[tokio::test]
async fn a_robot_with_the_same_version_but_another_schema_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let addr = fake_robot(
        vec![],
        Some(HelloAck { version: PROTOCOL_VERSION, schema: Fingerprint(7), accepted: true }),
    )
    .await;
    let (st, url, stop) = station_against(addr, dir.path()).await;
    let (s, _) = until(&url, Duration::from_secs(5), "refused", |s| link_state(s) == "refused").await;
    let err = s["link"]["last_error"].as_str().unwrap();
    assert!(err.contains(&format!("robot speaks v{PROTOCOL_VERSION} (schema 0x0000000000000007)")), "{err}");
    assert!(s["telemetry"].is_null());
    stop.cancel();
    st.join().await;
}

#[tokio::test]
async fn telemetry_before_the_handshake_is_not_acted_on() {
    let dir = tempfile::tempdir().unwrap();
    let t = vectors::telemetry();
    // Telemetry first, then silence: no HelloAck ever.
    let addr = fake_robot(vec![Uplink::Telemetry(t), Uplink::Telemetry(t)], None).await;
    let (st, url, stop) = station_against(addr, dir.path()).await;
    let (s, _) = until(&url, Duration::from_secs(5), "down for want of a handshake", |s| {
        s["link"]["last_error"].as_str().is_some_and(|e| e.contains("no handshake reply"))
    })
    .await;
    assert!(s["telemetry"].is_null(), "pre-handshake telemetry was published: {s}");
    assert_eq!(s["link"]["sessions"], 0);
    stop.cancel();
    st.join().await;
}
