//! The station binary's subcommands (`station --help` lists them with the flags of the
//! station itself): what they take. `main.rs` runs them.

use std::path::PathBuf;

/// What the binary does other than run the station.
#[derive(clap::Subcommand, Debug, Clone)]
pub enum Command {
    /// Configuration files.
    #[command(subcommand)]
    Config(ConfigCommand),
    /// Copy a field station's finished runs (completed or aborted) and their recordings to a
    /// fleet database and an archive. Exit 0 when everything is copied, 1 when a sync stopped
    /// or a file was damaged (run it again to go on), 2 for bad arguments.
    Sync(SyncArgs),
    /// Check a robot against protocol/WIRE.md: plays the station's side over the link, checks
    /// every rule a station can observe, prints a table (rule, section, result, evidence).
    /// Exit 0 only if no rule failed; 1 if one did; 2 if the link could not be opened. It
    /// drives the robot a few centimetres at up to 3 m/min and runs its arm briefly (jet off),
    /// and leaves it stopped.
    Conformance(ConformanceArgs),
}

/// `station config …`.
#[derive(clap::Subcommand, Debug, Clone)]
pub enum ConfigCommand {
    /// Read FILE as `station --config FILE` would (with the environment), check every value
    /// with its flag's rule and print `FILE: ok`, or what is wrong naming the key (exit 1).
    Check {
        /// The configuration file (TOML).
        file: PathBuf,
    },
}

/// `station sync`.
#[derive(clap::Args, Debug, Clone)]
pub struct SyncArgs {
    /// The fleet database: postgres://USER@HOST/DB (the password in STATION_FLEET_URL or
    /// ~/.pgpass rather than on the command line, where `ps` shows it).
    #[arg(long, env = "STATION_FLEET_URL", hide_env_values = true)]
    pub to: String,
    /// The archive for the recordings (a mounted share): files go into ARCHIVE/STATION_ID/.
    #[arg(long, env = "STATION_ARCHIVE")]
    pub archive: PathBuf,
    /// The field station's data directory (its station.db and recordings).
    #[arg(long = "data-dir", env = "STATION_DATA_DIR", default_value = "data")]
    pub data_dir: PathBuf,
}

/// `station conformance`.
#[derive(clap::Args, Debug, Clone)]
pub struct ConformanceArgs {
    /// The robot: serial:PATH[@BAUD] or tcp:HOST:PORT.
    #[arg(long)]
    pub link: protocol::transport::LinkAddr,
    /// Print the report as one JSON document on stdout instead of the table.
    #[arg(long)]
    pub json: bool,
}
