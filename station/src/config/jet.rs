//! The jet head and what each deposit needs (MODEL.md, "Cleaning coverage"), as flags and
//! configuration keys; their defaults are MODEL.md's.

use domain::coverage::{JetHead, JetHeadError, Need};

/// The cleaning arm's jet head.
#[derive(clap::Args, Debug, Clone, PartialEq)]
pub struct JetArgs {
    /// Nozzles on the cleaning arm, at equal spacing (cleaning coverage; 1–16).
    #[arg(long, env = "STATION_JET_NOZZLES", default_value_t = 2)]
    pub jet_nozzles: u32,
    /// The nozzles' radius from the pipe's axis, m (0.05–1.0): the jet's standoff is D/2 minus it.
    #[arg(long, env = "STATION_JET_ARM_RADIUS_M", default_value_t = 0.50)]
    pub jet_arm_radius_m: f64,
    /// Width of the ring of wall one jet cleans, m (0.005–0.5).
    #[arg(long, env = "STATION_JET_FOOTPRINT_M", default_value_t = 0.060)]
    pub jet_footprint_m: f64,
    /// Standoff up to which the jet keeps its full pressure, m (0.01–1.0).
    #[arg(long, env = "STATION_JET_S0_M", default_value_t = 0.10)]
    pub jet_s0_m: f64,
    /// The least pressure at the wall that removes sediment, bar.
    #[arg(long, env = "STATION_SEDIMENT_P_REQ_BAR", default_value_t = 30.0)]
    pub sediment_p_req_bar: f64,
    /// Effective sweeps a point of wall with sediment needs (1–100).
    #[arg(long, env = "STATION_SEDIMENT_K_REQ", default_value_t = 1)]
    pub sediment_k_req: u32,
    /// The least pressure at the wall that removes tubercles, bar.
    #[arg(long, env = "STATION_TUBERCLES_P_REQ_BAR", default_value_t = 90.0)]
    pub tubercles_p_req_bar: f64,
    /// Effective sweeps a point of wall with tubercles needs (1–100).
    #[arg(long, env = "STATION_TUBERCLES_K_REQ", default_value_t = 2)]
    pub tubercles_k_req: u32,
}

/// The keys of these flags that take whole numbers, and those that take numbers.
pub const INTEGER_KEYS: [&str; 3] = ["jet_nozzles", "sediment_k_req", "tubercles_k_req"];
/// See [`INTEGER_KEYS`].
pub const NUMBER_KEYS: [&str; 5] =
    ["jet_arm_radius_m", "jet_footprint_m", "jet_s0_m", "sediment_p_req_bar", "tubercles_p_req_bar"];

impl JetArgs {
    /// The jet head, checked (the error names the field as the flag does, and its limit).
    pub fn head(&self) -> Result<JetHead, JetHeadError> {
        let head = JetHead {
            nozzles: self.jet_nozzles,
            arm_radius_m: self.jet_arm_radius_m,
            footprint_m: self.jet_footprint_m,
            s0_m: self.jet_s0_m,
            sediment: Need { p_req_bar: self.sediment_p_req_bar, k_req: self.sediment_k_req },
            tubercles: Need { p_req_bar: self.tubercles_p_req_bar, k_req: self.tubercles_k_req },
        };
        head.validate().map_err(|e| JetHeadError { field: flag_of(e.field), ..e })?;
        Ok(head)
    }
}

/// The flag (key) that sets a jet head's field.
fn flag_of(field: &'static str) -> &'static str {
    match field {
        "nozzles" => "jet_nozzles",
        "arm_radius_m" => "jet_arm_radius_m",
        "footprint_m" => "jet_footprint_m",
        "s0_m" => "jet_s0_m",
        "sediment" => "sediment_p_req_bar / sediment_k_req",
        "tubercles" => "tubercles_p_req_bar / tubercles_k_req",
        other => other,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::Parser;

    #[derive(Parser)]
    struct Cli {
        #[command(flatten)]
        jet: JetArgs,
    }

    #[test]
    fn the_defaults_are_model_mds_and_a_bad_one_is_named() {
        let c = Cli::parse_from(["x"]);
        assert_eq!(c.jet.head().unwrap(), JetHead::default());
        let c = Cli::parse_from(["x", "--jet-footprint-m", "2"]);
        assert_eq!(c.jet.head().unwrap_err().to_string(), "jet_footprint_m = 2 is outside 0.005…0.5 m");
    }
}
