//! Configuration: command-line flags, each also settable from the environment.

use clap::Parser;
use protocol::transport::LinkAddr;
use std::net::SocketAddr;
use std::path::PathBuf;

/// The surface control station of the in-pipe cleaning robot.
#[derive(Parser, Debug, Clone)]
#[command(version, about)]
pub struct Config {
    /// Print the HTTP API's OpenAPI document (as `/api/v1/openapi.json` serves it) and exit.
    #[arg(long)]
    pub print_openapi: bool,
    /// Run the robot simulator embedded in this process (no hardware needed).
    #[arg(long, env = "STATION_SIM", conflicts_with = "link")]
    pub sim: bool,
    /// The robot's link: serial:PATH[@BAUD] or tcp:HOST:PORT.
    #[arg(long, env = "STATION_LINK", required_unless_present_any = ["sim", "print_openapi"])]
    pub link: Option<LinkAddr>,
    /// Address of the HTTP API and dashboard (port 0 picks a free port).
    #[arg(long, env = "STATION_HTTP", default_value = "127.0.0.1:8080")]
    pub http: SocketAddr,
    /// Directory for the database and recordings.
    #[arg(long, env = "STATION_DATA_DIR", default_value = "data")]
    pub data_dir: PathBuf,
    /// Run the clock this many times faster than wall time (simulation; a separate robot-stub
    /// must be given the same --speedup).
    #[arg(long, env = "STATION_SPEEDUP", default_value_t = 1.0, value_parser = parse_speedup)]
    pub speedup: f64,
    /// Station heartbeat period, ms.
    #[arg(long, env = "STATION_HEARTBEAT_MS", default_value_t = 200, value_parser = clap::value_parser!(u64).range(20..=1000))]
    pub heartbeat_ms: u64,
    /// Robot silence after which the link counts as down, ms.
    #[arg(long, env = "STATION_LINK_TIMEOUT_MS", default_value_t = 1000, value_parser = clap::value_parser!(u64).range(100..=30000))]
    pub link_timeout_ms: u64,
    /// The winch drive: tcp:IP:PORT or rtu:PATH[@BAUD] (Modbus, robot-stub/WINCH.md). In
    /// --sim the simulated drive is used.
    #[arg(long, env = "STATION_WINCH")]
    pub winch: Option<crate::winch::WinchAddr>,
    /// The planned pipeline profile (TOML); default: the level 1500 m main.
    #[arg(long, env = "STATION_PROFILE")]
    pub profile: Option<PathBuf>,
    /// The simulator's ground-truth profile, if it differs from the planned one.
    #[arg(long, env = "STATION_SIM_PROFILE", requires = "sim")]
    pub sim_profile: Option<PathBuf>,
    /// A mission to start at once: JSON, a list of steps as `POST /api/v1/missions` takes them
    /// and checked by the same rules (e.g. `[{"kind": "advance", "to_m": 100, "speed_m_min": 5}]`),
    /// unless a run interrupted by a previous station is waiting to be resumed.
    #[arg(long, env = "STATION_MISSION")]
    pub mission: Option<PathBuf>,
    /// API tokens: `name:role:secret` entries separated by commas (roles viewer, operator,
    /// admin; secrets of at least 16 characters). With none in --sim, an operator token is
    /// made, printed once and written to DATA_DIR/operator.token (mode 0600).
    #[arg(long, env = "STATION_TOKENS", hide_env_values = true)]
    pub tokens: Option<String>,
    /// Origins allowed to call the API from another site's page (CORS); none: CORS off.
    #[arg(long = "cors-origin", env = "STATION_CORS_ORIGINS", value_delimiter = ',')]
    pub cors_origins: Vec<String>,
    /// Sustained API requests per second per client (the emergency stop is never limited).
    #[arg(long, env = "STATION_HTTP_RATE", default_value_t = 50, value_parser = clap::value_parser!(u32).range(1..=100_000))]
    pub http_rate: u32,
    /// Telemetry rate of the embedded simulator, Hz.
    #[arg(long, env = "STATION_SIM_TELEMETRY_HZ", default_value_t = 50.0)]
    pub sim_telemetry_hz: f64,
    /// A run's recording goes on in a new file (`run-N.1.mcap`, …) beyond this size, bytes.
    #[arg(long, env = "STATION_RECORDING_ROTATE_BYTES", default_value_t = 256 * 1024 * 1024,
        value_parser = clap::value_parser!(u64).range(65_536..))]
    pub recording_rotate_bytes: u64,
}

fn parse_speedup(s: &str) -> Result<f64, String> {
    let v: f64 = s.parse().map_err(|_| format!("speedup {s:?} is not a number"))?;
    if (0.01..=10_000.0).contains(&v) {
        Ok(v)
    } else {
        Err(format!("speedup must be within 0.01..=10000, got {v}"))
    }
}

impl Config {
    /// A configuration for tests: simulator, ephemeral HTTP port, the given data directory.
    pub fn sim_for_tests(data_dir: PathBuf) -> Config {
        Config::parse_from(
            ["station", "--sim", "--http", "127.0.0.1:0", "--data-dir"]
                .iter()
                .copied()
                .chain([data_dir.to_str().expect("utf-8 path")]),
        )
    }
}
