//! Pipeline profiles: ordered sections of length, inner diameter and slope. A change of
//! diameter between two sections is a step of height (d_before − d_after)/2 (positive: the
//! bore narrows and the wheels must climb). The file format is TOML:
//!
//! ```toml
//! name = "Level main"
//! [[section]]
//! length_m = 500.0
//! diameter_mm = 1400.0
//! slope_deg = 0.0       # positive climbs away from the entrance
//! ```
//!
//! A profile is the plant's ground truth; the station may plan with a different one.

use crate::model::{ModelError, Params};
use serde::{Deserialize, Serialize};
use std::path::Path;

/// One straight section.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Section {
    /// Length along the pipe, m.
    pub length_m: f64,
    /// Inner diameter, mm.
    pub diameter_mm: f64,
    /// Slope, degrees (positive climbs away from the entrance).
    #[serde(default)]
    pub slope_deg: f64,
}

/// A whole pipeline.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Profile {
    /// Human name.
    pub name: String,
    /// Sections from the entrance outwards.
    #[serde(rename = "section")]
    pub sections: Vec<Section>,
}

/// A diameter step at a chainage.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Step {
    /// Where, m from the entrance.
    pub chainage_m: f64,
    /// Height, m: positive where the bore narrows (climb), negative where it widens (drop).
    pub height_m: f64,
}

/// A profile that cannot be used.
#[derive(Debug, thiserror::Error)]
pub enum ProfileError {
    /// The file could not be read.
    #[error("cannot read profile {path}: {source}")]
    Io {
        /// Path.
        path: String,
        /// Cause.
        source: std::io::Error,
    },
    /// The TOML does not parse.
    #[error("profile {path} is not valid: {message}")]
    Parse {
        /// Path.
        path: String,
        /// The parser's message, with line and column.
        message: String,
    },
    /// A value is out of range.
    #[error("section {index}: {field} = {value} is outside {limits}")]
    Range {
        /// 1-based section number.
        index: usize,
        /// Field name.
        field: &'static str,
        /// Given.
        value: f64,
        /// Allowed range, in words.
        limits: String,
    },
    /// No sections.
    #[error("profile has no sections")]
    Empty,
}

/// Slopes a water main may have here, degrees.
pub const MAX_SLOPE_DEG: f64 = 45.0;

impl Profile {
    /// The level 1500 m main with two 30 mm diameter steps (shipped as `profiles/level.toml`).
    pub fn level() -> Profile {
        Profile::parse(include_str!("../profiles/level.toml"), "profiles/level.toml")
            .expect("shipped profile")
    }

    /// The main with a long climb (shipped as `profiles/climb.toml`).
    pub fn climb() -> Profile {
        Profile::parse(include_str!("../profiles/climb.toml"), "profiles/climb.toml")
            .expect("shipped profile")
    }

    /// Read and validate a TOML file.
    pub fn load(path: &Path) -> Result<Profile, ProfileError> {
        let p = path.display().to_string();
        let text =
            std::fs::read_to_string(path).map_err(|source| ProfileError::Io { path: p.clone(), source })?;
        Profile::parse(&text, &p)
    }

    /// Parse and validate TOML text.
    pub fn parse(text: &str, origin: &str) -> Result<Profile, ProfileError> {
        let profile: Profile = toml::from_str(text)
            .map_err(|e| ProfileError::Parse { path: origin.into(), message: e.to_string() })?;
        profile.validate(&Params::default())?;
        Ok(profile)
    }

    /// Check every section against the robot's limits.
    pub fn validate(&self, p: &Params) -> Result<(), ProfileError> {
        if self.sections.is_empty() {
            return Err(ProfileError::Empty);
        }
        for (i, s) in self.sections.iter().enumerate() {
            let range = |field, value: f64, lo: f64, hi: f64, unit: &str| {
                if value.is_finite() && (lo..=hi).contains(&value) {
                    Ok(())
                } else {
                    Err(ProfileError::Range {
                        index: i + 1,
                        field,
                        value,
                        limits: format!("{lo}–{hi} {unit}"),
                    })
                }
            };
            range("length_m", s.length_m, 0.1, 10_000.0, "m")?;
            range("diameter_mm", s.diameter_mm, p.d_min_m * 1e3, p.d_max_m * 1e3, "mm")?;
            range("slope_deg", s.slope_deg, -MAX_SLOPE_DEG, MAX_SLOPE_DEG, "°")?;
        }
        Ok(())
    }

    /// Total length, m.
    pub fn length_m(&self) -> f64 {
        self.sections.iter().map(|s| s.length_m).sum()
    }

    /// The section at chainage `x` (clamped to the ends).
    pub fn section_at(&self, x: f64) -> &Section {
        let mut start = 0.0;
        for s in &self.sections {
            if x < start + s.length_m {
                return s;
            }
            start += s.length_m;
        }
        self.sections.last().expect("validated: not empty")
    }

    /// Diameter at `x`, m.
    pub fn diameter_at(&self, x: f64) -> f64 {
        self.section_at(x).diameter_mm * 1e-3
    }

    /// Slope at `x`, rad.
    pub fn slope_at(&self, x: f64) -> f64 {
        self.section_at(x).slope_deg.to_radians()
    }

    /// Every diameter step.
    pub fn steps(&self) -> Vec<Step> {
        let mut out = Vec::new();
        let mut start = 0.0;
        for w in self.sections.windows(2) {
            start += w[0].length_m;
            if w[0].diameter_mm != w[1].diameter_mm {
                out.push(Step {
                    chainage_m: start,
                    height_m: (w[0].diameter_mm - w[1].diameter_mm) * 1e-3 / 2.0,
                });
            }
        }
        out
    }

    /// The tether lying on the floor from the entrance to chainage `x`: its sliding drag
    /// Σ μ1 u g ΔL cos θ and its weight term u g Δz, N.
    pub fn tether_drag_and_weight(&self, p: &Params, x: f64) -> (f64, f64) {
        let (mut drag, mut weight, mut start) = (0.0, 0.0, 0.0);
        for s in &self.sections {
            if start >= x {
                break;
            }
            let dl = (x - start).min(s.length_m);
            let th = s.slope_deg.to_radians();
            drag += p.mu1 * p.u_kg_m * p.g * dl * th.cos();
            weight += p.u_kg_m * p.g * dl * th.sin();
            start += s.length_m;
        }
        (drag, weight)
    }

    /// What the robot must pull at chainage `x` while advancing steadily, with back-tension
    /// `t_w` at the winch: F_I + G sin θ + T_w + drag + the tether's weight, N.
    pub fn load_at(&self, p: &Params, x: f64, t_w: f64) -> f64 {
        let (drag, weight) = self.tether_drag_and_weight(p, x);
        p.f_i_n + p.weight_n() * self.slope_at(x).sin() + t_w + drag + weight
    }
}

/// Where the margin along a profile first reaches zero.
#[derive(Debug, Clone, Copy, Serialize)]
pub struct ProfileReach {
    /// The first chainage where traction no longer covers the load, m; `None` if the whole
    /// profile can be driven.
    pub stall_chainage_m: Option<f64>,
    /// The smallest margin met on the way, N.
    pub min_margin_n: f64,
    /// Where that was, m.
    pub min_margin_at_m: f64,
}

impl Params {
    /// Traction at chainage `x` of `profile` with compression `dx` on both frames, N.
    pub fn traction_at(&self, profile: &Profile, x: f64, dx: f64, roll: f64) -> Result<f64, ModelError> {
        let d = profile.diameter_at(x);
        let f_bar = self.normal_force(d, dx, self.mu)?;
        let f = self.wheel_forces(d, [f_bar; 2], roll, profile.slope_at(x));
        Ok((self.mu * f.iter().sum::<f64>()).min(self.torque_limit_n(6)))
    }

    /// Scan a profile in steps of `step_m` for the first chainage where the margin (traction
    /// minus the steady load with back-tension `t_w`, the tether lying on the profile) is
    /// negative.
    pub fn profile_reach(
        &self,
        profile: &Profile,
        dx: f64,
        roll: f64,
        t_w: f64,
        step_m: f64,
    ) -> Result<ProfileReach, ModelError> {
        let margin = |x: f64| -> Result<f64, ModelError> {
            Ok(self.traction_at(profile, x, dx, roll)? - profile.load_at(self, x, t_w))
        };
        let end = profile.length_m();
        let mut best = (f64::INFINITY, 0.0);
        let mut x = 0.0;
        while x <= end {
            let m = margin(x)?;
            if m < best.0 {
                best = (m, x);
            }
            if m < 0.0 {
                // Refine between the last good point and here.
                let (mut lo, mut hi) = ((x - step_m).max(0.0), x);
                for _ in 0..40 {
                    let mid = 0.5 * (lo + hi);
                    if margin(mid)? < 0.0 { hi = mid } else { lo = mid }
                }
                return Ok(ProfileReach { stall_chainage_m: Some(hi), min_margin_n: m, min_margin_at_m: x });
            }
            x += step_m;
        }
        Ok(ProfileReach { stall_chainage_m: None, min_margin_n: best.0, min_margin_at_m: best.1 })
    }
}
