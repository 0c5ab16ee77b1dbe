//! Configuration: command-line flags, each also settable from the environment and from a
//! TOML file (`--config station.toml`, one key per flag, the flag's name in snake_case).
//! A flag beats the environment, which beats the file, which beats the default: the file's
//! values become the flags' defaults ([`Config::load_from`]). A key the station does not know
//! is an error naming it. `station config check FILE` validates a file without starting.

use clap::{CommandFactory, FromArgMatches, Parser, ValueEnum};
use protocol::transport::LinkAddr;
use std::ffi::OsString;
use std::net::SocketAddr;
use std::path::{Path, PathBuf};

/// How the log is written (to standard error).
#[derive(ValueEnum, Debug, Clone, Copy, PartialEq, Eq)]
pub enum LogFormat {
    /// Human-readable lines; colour only when standard error is a terminal.
    Text,
    /// One JSON object a line (for the journal or a log shipper).
    Json,
}

/// The surface control station of the in-pipe cleaning robot.
#[derive(Parser, Debug, Clone)]
#[command(
    version,
    about,
    after_help = "Every flag can also be given as a key of the --config file (its name in snake_case, \
        e.g. data_dir = \"/var/lib/station\"); flags and the environment override the file.\n\
        `station config check FILE` validates a configuration file without starting."
)]
pub struct Config {
    /// A subcommand instead of running the station.
    #[command(subcommand)]
    pub command: Option<crate::cli::Command>,
    /// Print the HTTP API's OpenAPI document (as `/api/v1/openapi.json` serves it) and exit.
    #[arg(long)]
    pub print_openapi: bool,
    /// A TOML file holding any of these flags (snake_case keys); flags and environment
    /// override it.
    #[arg(long, env = "STATION_CONFIG")]
    pub config: Option<PathBuf>,
    /// Run the robot simulator embedded in this process (no hardware needed). Exactly one of
    /// --sim and --link.
    #[arg(long, env = "STATION_SIM")]
    pub sim: bool,
    /// The robot's link: serial:PATH[@BAUD] or tcp:HOST:PORT.
    #[arg(long, env = "STATION_LINK")]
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
    /// The simulator's ground-truth profile, if it differs from the planned one (with --sim).
    #[arg(long, env = "STATION_SIM_PROFILE")]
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
    /// A file holding the --tokens entries (one per line, or separated by commas), so that
    /// secrets stay out of the command line and the configuration file.
    #[arg(long, env = "STATION_TOKENS_FILE")]
    pub tokens_file: Option<PathBuf>,
    /// Origins allowed to call the API from another site's page (CORS); none: CORS off.
    #[arg(long = "cors-origin", env = "STATION_CORS_ORIGINS", value_delimiter = ',')]
    pub cors_origins: Vec<String>,
    /// Sustained API requests per second per client (the emergency stop is never limited).
    #[arg(long, env = "STATION_HTTP_RATE", default_value_t = 50, value_parser = clap::value_parser!(u32).range(1..=100_000))]
    pub http_rate: u32,
    /// Telemetry rate of the embedded simulator, Hz (1–100, the robot's `telemetry_rate_hz`).
    #[arg(long, env = "STATION_SIM_TELEMETRY_HZ", default_value_t = 50.0, value_parser = parse_telemetry_hz)]
    pub sim_telemetry_hz: f64,
    /// A run's recording goes on in a new file (`run-N.1.mcap`, …) beyond this size, bytes.
    #[arg(long, env = "STATION_RECORDING_ROTATE_BYTES", default_value_t = 256 * 1024 * 1024,
        value_parser = clap::value_parser!(u64).range(65_536..))]
    pub recording_rotate_bytes: u64,
    /// Log format on standard error: text (colour only on a terminal) or json.
    #[arg(long, env = "STATION_LOG_FORMAT", value_enum, default_value_t = LogFormat::Text)]
    pub log_format: LogFormat,
    /// The store: a PostgreSQL URL (`postgres://USER:PASSWORD@HOST/DB`) to keep the records
    /// there; default: SQLite in DATA_DIR/station.db. (Recordings stay in DATA_DIR.)
    #[arg(long, env = "STATION_DATABASE_URL", hide_env_values = true)]
    pub database_url: Option<String>,
    /// This station's id: tags its rows in a fleet database and names its MQTT topics and its
    /// archive directory (1–63 of a–z, 0–9 and `-`).
    #[arg(long, env = "STATION_ID", default_value = "station", value_parser = parse_station_id)]
    pub station_id: String,
    /// A SCADA's MQTT broker (mqtt://[USER@]HOST:PORT, or mqtts:// for TLS): the station
    /// publishes its state, alarms and events there, and accepts nothing from it (the bridge
    /// subscribes to nothing). The password in --mqtt-password-file (or in the URL, never shown).
    // (Text here, parsed by `mqtt_addr`: clap would echo a bad value, password and all.)
    #[arg(long, env = "STATION_MQTT", hide_env_values = true)]
    pub mqtt: Option<String>,
    /// A file holding the MQTT user's password (its first line; mode 0600).
    #[arg(long, env = "STATION_MQTT_PASSWORD_FILE")]
    pub mqtt_password_file: Option<PathBuf>,
    /// The CA certificates (PEM) an mqtts:// broker's certificate must chain to (default: the
    /// system's roots).
    #[arg(long, env = "STATION_MQTT_CA_FILE")]
    pub mqtt_ca_file: Option<PathBuf>,
    /// `state` messages per second on MQTT (0.1–10).
    #[arg(long, env = "STATION_MQTT_STATE_HZ", default_value_t = 1.0, value_parser = parse_state_hz)]
    pub mqtt_state_hz: f64,
    /// The first level of the MQTT topics (`PREFIX/STATION_ID/state`, …).
    #[arg(long, env = "STATION_MQTT_PREFIX", default_value = "ipcr", value_parser = parse_topic_level)]
    pub mqtt_prefix: String,
    /// The jet head and the deposits (cleaning coverage).
    #[command(flatten)]
    pub jet: jet::JetArgs,
    /// Live in Foxglove.
    #[command(flatten)]
    pub live: parse::LiveArgs,
}

/// A configuration that cannot be used: the file, a key in it, or the flags.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    /// The file could not be read.
    #[error("{path}: {error}")]
    Read {
        /// The file.
        path: PathBuf,
        /// Why.
        error: std::io::Error,
    },
    /// The file is not TOML.
    #[error("{path}: {error}")]
    Toml {
        /// The file.
        path: PathBuf,
        /// Where and why.
        error: Box<toml::de::Error>,
    },
    /// A key the station does not know.
    #[error("{path}: unknown key `{key}` (the keys are the flags' names in snake_case: {known})")]
    UnknownKey {
        /// The file.
        path: PathBuf,
        /// The key.
        key: String,
        /// The keys there are.
        known: String,
    },
    /// A value of a type no flag takes (a table, a date).
    #[error("{path}: key `{key}`: {expected}")]
    BadValue {
        /// The file.
        path: PathBuf,
        /// The key.
        key: String,
        /// What it should be.
        expected: String,
    },
    /// The flags, the environment and the file together (clap's message names the flag).
    #[error("{0}")]
    Args(#[from] clap::Error),
}

/// Flags that are not configuration (the file cannot hold them).
const NOT_IN_FILE: [&str; 4] = ["config", "print_openapi", "help", "version"];

impl Config {
    /// Parse `args` (the program name first) with the environment and, when `--config` (or
    /// `STATION_CONFIG`) names one, the configuration file beneath them.
    pub fn load_from<I, T>(args: I) -> Result<Config, ConfigError>
    where
        I: IntoIterator<Item = T>,
        T: Into<OsString>,
    {
        let args: Vec<OsString> = args.into_iter().map(Into::into).collect();
        let file = config_path(&args).or_else(|| std::env::var_os("STATION_CONFIG").map(PathBuf::from));
        let mut cmd = Config::command();
        if let Some(path) = file {
            cmd = with_file_defaults(cmd, &path)?;
        }
        let matches = cmd.try_get_matches_from(args)?;
        let mut c = Config::from_arg_matches(&matches)?;
        // A flag (or the environment) beats the file, for the robot too: `--link` given over a
        // file's `sim = true` runs with the link, `--sim` over a file's `link` with the
        // simulator (the file's values are the flags' defaults).
        use clap::parser::ValueSource::{CommandLine, DefaultValue, EnvVariable};
        let given = |id: &str| matches!(matches.value_source(id), Some(CommandLine | EnvVariable));
        let from_file = |id: &str| matches!(matches.value_source(id), Some(DefaultValue));
        if given("link") && from_file("sim") {
            c.sim = false;
        }
        if given("sim") && c.sim && from_file("link") {
            c.link = None;
        }
        Ok(c)
    }

    /// The keys a configuration file may hold.
    pub fn file_keys() -> Vec<String> {
        Config::command()
            .get_arguments()
            .map(|a| a.get_id().as_str().to_owned())
            .filter(|k| !NOT_IN_FILE.contains(&k.as_str()))
            .collect()
    }
}

/// `--config PATH` or `--config=PATH` among the arguments.
fn config_path(args: &[OsString]) -> Option<PathBuf> {
    let mut it = args.iter().skip(1);
    while let Some(a) = it.next() {
        let a = a.to_string_lossy();
        if a == "--config" {
            return it.next().map(PathBuf::from);
        }
        if let Some(p) = a.strip_prefix("--config=") {
            return Some(PathBuf::from(p));
        }
    }
    None
}

/// Every key of the file becomes its flag's default.
fn with_file_defaults(mut cmd: clap::Command, path: &Path) -> Result<clap::Command, ConfigError> {
    let text =
        std::fs::read_to_string(path).map_err(|error| ConfigError::Read { path: path.into(), error })?;
    let table: toml::Table =
        text.parse().map_err(|error| ConfigError::Toml { path: path.into(), error: Box::new(error) })?;
    refuse_readable_secrets(path, &table)?;
    let known = Config::file_keys();
    for (key, value) in table {
        if !known.contains(&key) {
            return Err(ConfigError::UnknownKey { path: path.into(), key, known: known.join(", ") });
        }
        let bad = |expected: &str| ConfigError::BadValue {
            path: path.into(),
            key: key.clone(),
            expected: expected.into(),
        };
        let scalar = |v: &toml::Value| -> Option<String> {
            match v {
                toml::Value::String(s) => Some(s.clone()),
                toml::Value::Integer(i) => Some(i.to_string()),
                toml::Value::Float(f) => Some(f.to_string()),
                toml::Value::Boolean(b) => Some(b.to_string()),
                _ => None,
            }
        };
        // Types exact: what the flag takes, no more (`sim = [true, false]` is no boolean).
        let want = kind_of(&key);
        let fits = |v: &toml::Value| match want {
            Kind::Bool => v.is_bool(),
            Kind::Integer => v.is_integer(),
            Kind::Number => v.is_integer() || v.is_float(),
            Kind::Text | Kind::List => v.is_str(),
        };
        let values: Vec<String> = match &value {
            toml::Value::Array(items) if want == Kind::List => items
                .iter()
                .map(|v| scalar(v).filter(|_| fits(v)).ok_or_else(|| bad("a list of strings")))
                .collect::<Result<_, _>>()?,
            v if fits(v) => vec![scalar(v).ok_or_else(|| bad(want.expected()))?],
            _ => return Err(bad(want.expected())),
        };
        cmd = cmd.mut_arg(key.as_str(), |a| a.default_values(values));
    }
    Ok(cmd)
}

/// Whether a file's mode lets others than its owner read it (its group, or every user).
fn world_readable(path: &Path) -> bool {
    use std::os::unix::fs::PermissionsExt;
    std::fs::metadata(path).is_ok_and(|m| m.permissions().mode() & 0o044 != 0)
}

/// A URL with a password in it (`scheme://user:password@host…`).
fn has_password(url: &str) -> bool {
    url.split_once("://")
        .and_then(|(_, rest)| rest.split(['/', '?']).next())
        .and_then(|auth| auth.rsplit_once('@'))
        .is_some_and(|(userinfo, _)| userinfo.contains(':'))
}

/// A configuration file that others than its owner may read holds no secret: inline tokens, a password in
/// `database_url` or `mqtt`. (The packaged file is a 0644 conffile: secrets go to the tokens
/// credential, a 0600 file, or the environment.)
fn refuse_readable_secrets(path: &Path, table: &toml::Table) -> Result<(), ConfigError> {
    if !world_readable(path) {
        return Ok(());
    }
    let secret = |key: &str| match table.get(key) {
        Some(toml::Value::String(v)) if key == "tokens" => !v.trim().is_empty(),
        Some(toml::Value::String(v)) => has_password(v),
        _ => false,
    };
    for key in ["tokens", "database_url", "mqtt"] {
        if secret(key) {
            return Err(ConfigError::BadValue {
                path: path.into(),
                key: key.into(),
                expected: format!(
                    "holds a secret, and others than its owner may read this file: {} (or chmod 600 the file)",
                    if key == "tokens" {
                        "put the tokens in tokens_file (mode 0600) or the service's `tokens` credential"
                    } else {
                        "give the password in the environment (STATION_DATABASE_URL, STATION_MQTT) or a file of mode 0600"
                    }
                ),
            });
        }
    }
    Ok(())
}

/// What a key of the file must hold.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Kind {
    Bool,
    Integer,
    Number,
    Text,
    List,
}

impl Kind {
    fn expected(self) -> &'static str {
        match self {
            Kind::Bool => "expected true or false",
            Kind::Integer => "expected a whole number",
            Kind::Number => "expected a number",
            Kind::Text => "expected a string",
            Kind::List => "expected a list of strings (or one string)",
        }
    }
}

/// The kind of each key, from the flag it stands for.
fn kind_of(key: &str) -> Kind {
    match key {
        "sim" => Kind::Bool,
        "heartbeat_ms" | "link_timeout_ms" | "http_rate" | "recording_rotate_bytes" => Kind::Integer,
        "speedup" | "sim_telemetry_hz" | "mqtt_state_hz" => Kind::Number,
        k if jet::INTEGER_KEYS.contains(&k) => Kind::Integer,
        k if jet::NUMBER_KEYS.contains(&k) => Kind::Number,
        "cors_origins" => Kind::List,
        _ => Kind::Text,
    }
}

impl Config {
    /// The tokens spec: `--tokens`, else the contents of `--tokens-file`.
    pub fn tokens_spec(&self) -> anyhow::Result<Option<String>> {
        match (&self.tokens, &self.tokens_file) {
            (Some(_), Some(_)) => anyhow::bail!("give --tokens or --tokens-file, not both"),
            (Some(t), None) => Ok(Some(t.clone())),
            (None, Some(path)) => {
                if world_readable(path) {
                    anyhow::bail!(
                        "--tokens-file {}: others than its owner may read it; chmod 600 it (or give it as the service's `tokens` credential)",
                        path.display()
                    );
                }
                let text = std::fs::read_to_string(path)
                    .map_err(|e| anyhow::anyhow!("--tokens-file {}: {e}", path.display()))?;
                let entries: Vec<&str> =
                    text.lines().map(str::trim).filter(|l| !l.is_empty() && !l.starts_with('#')).collect();
                Ok(Some(entries.join(",")))
            }
            (None, None) => Ok(None),
        }
    }

    /// `--database-url`'s scheme checked (only the scheme is named: the rest may hold a
    /// password).
    pub fn check_database_url(&self) -> anyhow::Result<()> {
        match &self.database_url {
            Some(u)
                if !(u.starts_with("sqlite:")
                    || u.starts_with("postgres://")
                    || u.starts_with("postgresql://")) =>
            {
                let scheme = u.split_once(':').map_or("none", |(s, _)| s);
                anyhow::bail!("--database-url: scheme `{scheme}`; give postgres://… (or sqlite://PATH)")
            }
            _ => Ok(()),
        }
    }

    /// The broker of `--mqtt`, parsed; an error never shows the password.
    pub fn mqtt_addr(&self) -> anyhow::Result<Option<crate::mqtt::MqttAddr>> {
        match &self.mqtt {
            None => Ok(None),
            Some(text) => text.parse().map(Some).map_err(|e| anyhow::anyhow!("--mqtt: {e}")),
        }
    }

    /// The MQTT password (`--mqtt-password-file`'s first line, else the URL's) and the TLS CA
    /// (`--mqtt-ca-file`), checked: a password file others than its owner may read is refused.
    pub fn mqtt_secrets(&self) -> anyhow::Result<(Option<String>, Option<Vec<u8>>)> {
        let addr = self.mqtt_addr()?;
        let Some(addr) = &addr else {
            if self.mqtt_password_file.is_some() || self.mqtt_ca_file.is_some() {
                anyhow::bail!("--mqtt-password-file and --mqtt-ca-file are for --mqtt: give the broker too");
            }
            return Ok((None, None));
        };
        let password = match &self.mqtt_password_file {
            Some(path) => {
                if world_readable(path) {
                    anyhow::bail!(
                        "--mqtt-password-file {}: others than its owner may read it; chmod 600 it",
                        path.display()
                    );
                }
                if addr.username.is_none() {
                    anyhow::bail!("--mqtt-password-file: give the user in --mqtt (mqtt://USER@HOST:PORT)");
                }
                let text = std::fs::read_to_string(path)
                    .map_err(|e| anyhow::anyhow!("--mqtt-password-file {}: {e}", path.display()))?;
                Some(text.lines().next().unwrap_or("").to_owned())
            }
            None => addr.password().map(str::to_owned),
        };
        let ca = match &self.mqtt_ca_file {
            Some(_) if !addr.tls => {
                anyhow::bail!("--mqtt-ca-file is for a TLS broker: give --mqtt mqtts://…")
            }
            Some(path) => {
                let pem = std::fs::read(path)
                    .map_err(|e| anyhow::anyhow!("--mqtt-ca-file {}: {e}", path.display()))?;
                if !pem.windows(27).any(|w| w == b"-----BEGIN CERTIFICATE-----") {
                    anyhow::bail!("--mqtt-ca-file {}: no PEM certificate in it", path.display());
                }
                Some(pem)
            }
            None => None,
        };
        Ok((password, ca))
    }

    /// A configuration for tests: simulator, ephemeral HTTP port, the given data directory.
    pub fn sim_for_tests(data_dir: PathBuf) -> Config {
        let dir = data_dir.to_str().expect("utf-8 path");
        Config::parse_from(["station", "--sim", "--http", "127.0.0.1:0", "--data-dir", dir])
    }
}

pub mod jet;
pub mod parse;
use parse::{parse_speedup, parse_state_hz, parse_station_id, parse_telemetry_hz, parse_topic_level};
#[cfg(test)]
mod tests;
