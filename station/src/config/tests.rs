//! The configuration's tests: flags, the file, the environment, and the secrets it refuses.

use super::*;

/// Every key the file can hold, each with a value unlike its default.
const FULL: &str = r#"
sim = true
link = "tcp:10.0.0.2:7000"
http = "0.0.0.0:9090"
data_dir = "/var/lib/station"
speedup = 2.5
heartbeat_ms = 150
link_timeout_ms = 1500
winch = "tcp:10.0.0.3:502"
profile = "/etc/station/main.toml"
sim_profile = "/etc/station/truth.toml"
mission = "/etc/station/mission.json"
tokens = "ops:operator:0123456789abcdef0123"
tokens_file = "/etc/station/tokens"
cors_origins = ["https://scada.example", "https://ops.example"]
http_rate = 80
sim_telemetry_hz = 25.0
recording_rotate_bytes = 1048576
log_format = "json"
station_id = "crew-7"
database_url = "postgres://station@fleet.example/fleet"
mqtt = "mqtt://scada.example:1884"
mqtt_password_file = "/etc/station/mqtt-password"
mqtt_ca_file = "/etc/station/scada-ca.pem"
mqtt_state_hz = 2.0
mqtt_prefix = "utility"
foxglove = "8766"
jet_nozzles = 3
jet_arm_radius_m = 0.45
jet_footprint_m = 0.05
jet_s0_m = 0.12
sediment_p_req_bar = 25.0
sediment_k_req = 2
tubercles_p_req_bar = 95.0
tubercles_k_req = 3
"#;

fn write(text: &str) -> (tempfile::TempDir, PathBuf) {
    use std::os::unix::fs::PermissionsExt;
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("station.toml");
    std::fs::write(&path, text).unwrap();
    std::fs::set_permissions(&path, std::fs::Permissions::from_mode(0o600)).unwrap();
    (dir, path)
}

fn load(path: &Path, extra: &[&str]) -> Result<Config, ConfigError> {
    let mut args = vec!["station", "--config", path.to_str().unwrap()];
    args.extend_from_slice(extra);
    Config::load_from(args)
}

#[test]
fn every_value_in_the_file_is_what_the_station_runs_with() {
    // The test's file holds every key there is: a new flag fails here until it is added.
    let table: toml::Table = FULL.parse().unwrap();
    for key in Config::file_keys() {
        assert!(table.contains_key(&key), "the round-trip file lacks `{key}`");
    }
    let (_dir, path) = write(FULL);
    let c = load(&path, &[]).unwrap();
    assert!(c.sim);
    assert_eq!(c.link, Some("tcp:10.0.0.2:7000".parse().unwrap()));
    assert_eq!(c.http, "0.0.0.0:9090".parse().unwrap());
    assert_eq!(c.data_dir, PathBuf::from("/var/lib/station"));
    assert_eq!(c.speedup, 2.5);
    assert_eq!(c.heartbeat_ms, 150);
    assert_eq!(c.link_timeout_ms, 1500);
    assert_eq!(c.winch, Some("tcp:10.0.0.3:502".parse().unwrap()));
    assert_eq!(c.profile, Some(PathBuf::from("/etc/station/main.toml")));
    assert_eq!(c.sim_profile, Some(PathBuf::from("/etc/station/truth.toml")));
    assert_eq!(c.mission, Some(PathBuf::from("/etc/station/mission.json")));
    assert_eq!(c.tokens.as_deref(), Some("ops:operator:0123456789abcdef0123"));
    assert_eq!(c.tokens_file, Some(PathBuf::from("/etc/station/tokens")));
    assert_eq!(c.cors_origins, ["https://scada.example", "https://ops.example"]);
    assert_eq!(c.http_rate, 80);
    assert_eq!(c.sim_telemetry_hz, 25.0);
    assert_eq!(c.recording_rotate_bytes, 1_048_576);
    assert_eq!(c.log_format, LogFormat::Json);
    assert_eq!(c.station_id, "crew-7");
    assert_eq!(c.database_url.as_deref(), Some("postgres://station@fleet.example/fleet"));
    assert_eq!(c.mqtt_addr().unwrap(), Some("scada.example:1884".parse().unwrap()));
    assert_eq!(c.mqtt_state_hz, 2.0);
    assert_eq!(c.mqtt_password_file, Some(PathBuf::from("/etc/station/mqtt-password")));
    assert_eq!(c.mqtt_ca_file, Some(PathBuf::from("/etc/station/scada-ca.pem")));
    assert_eq!(c.mqtt_prefix, "utility");
    assert_eq!(c.live.foxglove, Some("127.0.0.1:8766".parse().unwrap()), "a port alone is on loopback");
    assert_eq!(super::parse::parse_live_addr("localhost:8767").map(|a| a.port()), Ok(8767));
    assert!(super::parse::parse_live_addr("nonsense").unwrap_err().contains("neither a port nor HOST:PORT"));
    let head = c.jet.head().unwrap();
    assert_eq!((head.nozzles, head.arm_radius_m, head.footprint_m, head.s0_m), (3, 0.45, 0.05, 0.12));
    assert_eq!((head.sediment.p_req_bar, head.sediment.k_req), (25.0, 2));
    assert_eq!((head.tubercles.p_req_bar, head.tubercles.k_req), (95.0, 3));
    assert_eq!(c.config, Some(path));
}

#[test]
fn a_flag_beats_the_file_and_the_file_beats_the_default() {
    let (_dir, path) = write("speedup = 4.0\nhttp_rate = 70\nsim = true\n");
    let c = load(&path, &["--speedup", "8", "--data-dir", "elsewhere"]).unwrap();
    assert_eq!(c.speedup, 8.0, "the flag");
    assert_eq!(c.http_rate, 70, "the file");
    assert_eq!(c.data_dir, PathBuf::from("elsewhere"), "the flag");
    assert_eq!(c.heartbeat_ms, 200, "the default");
    let c = load(&path, &[]).unwrap();
    assert_eq!(c.speedup, 4.0);
    // --config=PATH is found as well.
    let c = Config::load_from(["station".to_owned(), format!("--config={}", path.display())]).unwrap();
    assert_eq!(c.http_rate, 70);
}

#[test]
fn an_unknown_key_fails_naming_it_and_a_bad_value_names_its_flag_and_limit() {
    let (_dir, path) = write("sim = true\ndata_dri = \"/tmp\"\n");
    let e = load(&path, &[]).unwrap_err().to_string();
    assert!(e.contains("unknown key `data_dri`") && e.contains("data_dir"), "{e}");
    let (_dir, path) = write("sim = true\nheartbeat_ms = 5\n");
    let e = load(&path, &[]).unwrap_err().to_string();
    assert!(e.contains("--heartbeat-ms") && e.contains("20"), "{e}");
    let (_dir, path) = write("sim = true\nprint_openapi = true\n");
    let e = load(&path, &[]).unwrap_err().to_string();
    assert!(e.contains("unknown key `print_openapi`"), "{e}");
    let (_dir, path) = write("sim = true\nhttp = { port = 1 }\n");
    let e = load(&path, &[]).unwrap_err().to_string();
    assert!(e.contains("key `http`"), "{e}");
    let (_dir, path) = write("sim = \n");
    assert!(matches!(load(&path, &[]), Err(ConfigError::Toml { .. })));
}

#[test]
fn tokens_come_from_their_file_one_a_line() {
    let dir = tempfile::tempdir().unwrap();
    let tokens = dir.path().join("tokens");
    std::fs::write(
        &tokens,
        "# the crew\nops:operator:0123456789abcdef0123\n\nview:viewer:fedcba9876543210fedc\n",
    )
    .unwrap();
    use std::os::unix::fs::PermissionsExt;
    std::fs::set_permissions(&tokens, std::fs::Permissions::from_mode(0o600)).unwrap();
    let c = Config::load_from(["station", "--sim", "--tokens-file", tokens.to_str().unwrap()]).unwrap();
    assert_eq!(
        c.tokens_spec().unwrap().as_deref(),
        Some("ops:operator:0123456789abcdef0123,view:viewer:fedcba9876543210fedc")
    );
    let c = Config::load_from(["station", "--sim", "--tokens-file", "/nonexistent/tokens"]).unwrap();
    assert!(c.tokens_spec().unwrap_err().to_string().contains("/nonexistent/tokens"));
}

#[test]
fn the_readmes_example_holds_every_key_and_loads() {
    let readme = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/../README.md")).unwrap();
    let section = &readme[readme.find("### A configuration file").expect("the README's section")..];
    let start = section.find("```toml\n").expect("its example") + "```toml\n".len();
    let example = &section[start..start + section[start..].find("```").unwrap()];
    let table: toml::Table = example.parse().unwrap();
    for key in Config::file_keys() {
        // (A key that excludes another is shown commented out.)
        assert!(
            table.contains_key(&key) || example.contains(&format!("# {key} = ")),
            "the README's example lacks `{key}`"
        );
    }
    let (_dir, path) = write(example);
    let c = load(&path, &[]).unwrap();
    assert_eq!(c.data_dir, PathBuf::from("/var/lib/station"));
    assert!(!c.sim && c.link.is_some());
}

/// Issue 24, finding 9: `sim_telemetry_hz` took NaN, −50, 0, inf and 1e9; arrays passed
/// for scalar keys (`sim = [true, false]` started the simulator); a number for a string.
#[test]
fn every_value_is_range_checked_and_its_type_exact() {
    for v in ["nan", "-50", "0", "inf", "1e9", "100.5"] {
        let flag = format!("--sim-telemetry-hz={v}");
        let e = Config::load_from(["station", "--sim", flag.as_str()]).unwrap_err().to_string();
        assert!(e.contains("--sim-telemetry-hz") && e.contains("1..=100"), "{v}: {e}");
        let (_dir, path) = write(&format!("sim = true\nsim_telemetry_hz = {v}\n"));
        let e = load(&path, &[]).unwrap_err().to_string();
        assert!(e.contains("--sim-telemetry-hz") && e.contains("1..=100"), "file {v}: {e}");
    }
    let c = Config::load_from(["station", "--sim", "--sim-telemetry-hz", "100"]).unwrap();
    assert_eq!(c.sim_telemetry_hz, 100.0);
    for (text, key, says) in [
        ("sim = [true, false]\n", "sim", "true or false"),
        ("sim = \"yes\"\n", "sim", "true or false"),
        ("sim = true\nspeedup = [2.0, 3.0]\n", "speedup", "a number"),
        ("sim = true\nspeedup = \"fast\"\n", "speedup", "a number"),
        ("sim = true\nheartbeat_ms = 150.5\n", "heartbeat_ms", "a whole number"),
        ("sim = true\ndata_dir = 7\n", "data_dir", "a string"),
        ("sim = true\ndata_dir = [\"a\", \"b\"]\n", "data_dir", "a string"),
        ("sim = true\ncors_origins = [1, 2]\n", "cors_origins", "a list of strings"),
    ] {
        let (_dir, path) = write(text);
        let e = load(&path, &[]).unwrap_err().to_string();
        assert!(e.contains(&format!("key `{key}`")) && e.contains(says), "{text:?}: {e}");
    }
    // One string for a list is a list of one.
    let (_dir, path) = write("sim = true\ncors_origins = \"https://scada.example\"\n");
    assert_eq!(load(&path, &[]).unwrap().cors_origins, ["https://scada.example"]);
}

/// Issue 24, finding 9: `sim` and `link` in the file could not be overridden by flags,
/// though a flag beats the file.
#[test]
fn a_flag_beats_the_files_choice_of_robot() {
    let (_dir, path) = write("sim = true\n");
    let c = load(&path, &["--link", "tcp:10.0.0.2:7000"]).unwrap();
    assert!(!c.sim, "--link over the file's sim");
    assert_eq!(c.link, Some("tcp:10.0.0.2:7000".parse().unwrap()));
    let (_dir, path) = write("link = \"tcp:10.0.0.2:7000\"\n");
    let c = load(&path, &["--sim"]).unwrap();
    assert!(c.sim && c.link.is_none(), "--sim over the file's link");
    // Without a flag, the file's choice stands; both as flags is still refused at start.
    let c = load(&path, &[]).unwrap();
    assert!(!c.sim && c.link.is_some());
    let c = Config::load_from(["station", "--sim", "--link", "tcp:10.0.0.2:7000"]).unwrap();
    assert!(c.sim && c.link.is_some());
}

/// Issue 24, finding 8: inline tokens and a password in `database_url` in a 0644 file
/// passed without a word; a bad token entry echoed its secret.
#[test]
fn secrets_in_a_file_everyone_reads_are_refused_and_never_echoed() {
    use std::os::unix::fs::PermissionsExt;
    for (text, key) in [
        ("sim = true\ntokens = \"ops:operator:0123456789abcdef0123\"\n", "tokens"),
        ("sim = true\ndatabase_url = \"postgres://fleet:hunter2secret@db/fleet\"\n", "database_url"),
        ("sim = true\nmqtt = \"mqtt://scada:hunter2secret@broker:1883\"\n", "mqtt"),
    ] {
        let (_dir, path) = write(text);
        std::fs::set_permissions(&path, std::fs::Permissions::from_mode(0o644)).unwrap();
        let e = load(&path, &[]).unwrap_err().to_string();
        assert!(e.contains(&format!("key `{key}`")) && e.contains("others than its owner may read"), "{e}");
        assert!(!e.contains("hunter2secret") && !e.contains("0123456789abcdef0123"), "{e}");
        // Its group may not read it either.
        std::fs::set_permissions(&path, std::fs::Permissions::from_mode(0o640)).unwrap();
        assert!(load(&path, &[]).is_err(), "0640: {text}");
        // At 0600 it is the owner's business.
        std::fs::set_permissions(&path, std::fs::Permissions::from_mode(0o600)).unwrap();
        assert!(load(&path, &[]).is_ok(), "{text}");
    }
    // A password-less URL is no secret.
    let (_dir, path) = write("sim = true\ndatabase_url = \"postgres://station@fleet/fleet\"\n");
    std::fs::set_permissions(&path, std::fs::Permissions::from_mode(0o644)).unwrap();
    assert!(load(&path, &[]).is_ok());
    // A tokens file everyone reads.
    let dir = tempfile::tempdir().unwrap();
    let tokens = dir.path().join("tokens");
    std::fs::write(&tokens, "ops:operator:0123456789abcdef0123\n").unwrap();
    std::fs::set_permissions(&tokens, std::fs::Permissions::from_mode(0o644)).unwrap();
    let c = Config::load_from(["station", "--sim", "--tokens-file", tokens.to_str().unwrap()]).unwrap();
    let e = c.tokens_spec().unwrap_err().to_string();
    assert!(e.contains("others than its owner may read it") && !e.contains("0123456789abcdef0123"), "{e}");
    // Bad entries are named by place and name, never by their secret.
    for spec in ["0123456789abcdef0123", "ops:0123456789abcdef0123:operator", "ops:0123456789abcdef0123"] {
        let Err(e) = crate::http::auth::Tokens::parse(spec) else { panic!("{spec} taken") };
        assert!(!e.contains("0123456789abcdef0123") && e.contains("token entry 1"), "{spec}: {e}");
    }
}

/// Found by the attacker's probe: a bad `--mqtt` value was echoed whole by clap, password
/// and all.
#[test]
fn a_bad_broker_address_never_echoes_its_password() {
    for bad in ["mqtt://u:MQSECRETPW@h:notaport", "ftp://u:MQSECRETPW@h:1883", "mqtt://u:MQSECRETPW@:1883"] {
        let c = Config::load_from(["station", "--sim", "--mqtt", bad]).unwrap();
        let e = c.mqtt_addr().unwrap_err().to_string();
        assert!(e.starts_with("--mqtt: ") && !e.contains("MQSECRETPW"), "{e}");
    }
}
