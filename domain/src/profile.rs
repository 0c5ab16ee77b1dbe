//! Pipeline profiles: ordered sections, each straight (length, inner diameter, slope) or a
//! bend (angle, radius, plane, diameter; its length is R·φ), any of them with the tether's
//! friction there. A change of diameter between two sections is a step of height
//! (d_before − d_after)/2 (positive: the bore narrows and the wheels must climb). The file
//! format is TOML (MODEL.md, "Bends, dirty pipe and power over the tether"):
//!
//! ```toml
//! name = "Level main"
//! [[section]]
//! length_m = 500.0
//! diameter_mm = 1400.0
//! slope_deg = 0.0       # positive climbs away from the entrance
//! [[section]]
//! bend_deg = 90.0       # a bend: its length is bend_radius_m · bend_deg in radians
//! bend_radius_m = 2.1
//! bend_plane = "right"  # left, right (horizontal), crest, sag (vertical)
//! diameter_mm = 1400.0
//! tether_mu = 0.3       # optional: tuberculated cast iron (default: the robot's mu1)
//! deposit = "tubercles" # optional: sediment (default) or tubercles, for the cleaning coverage
//! ```
//!
//! A vertical bend changes the slope along it (a crest by −bend_deg, a sag by +bend_deg); the
//! straight section after it must carry the slope it ends on. A horizontal bend keeps the
//! slope it enters with. The tether's tension along the path follows MODEL.md's
//! dT/ds = ±μ1(s)·N(s) + W sin θ(s), integrated by [`Profile::tether_tension`]: closed form on
//! straights, RK4 in bends; this one function serves the plant, `analyze` and the station.
//!
//! A profile is the plant's ground truth; the station may plan with a different one.

use crate::model::{ModelError, Params};
use serde::{Deserialize, Serialize};
use std::path::Path;

/// One section: straight, or a bend when `bend_deg` is given.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Section {
    /// Length along the pipe, m (a bend's is R·φ: leave it out, or give that).
    #[serde(default)]
    pub length_m: f64,
    /// Inner diameter, mm.
    pub diameter_mm: f64,
    /// Slope, degrees (positive climbs away from the entrance); a bend's follows from the
    /// section before it.
    #[serde(default)]
    pub slope_deg: f64,
    /// A bend's angle, degrees.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub bend_deg: Option<f64>,
    /// A bend's centreline radius, m.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub bend_radius_m: Option<f64>,
    /// A bend's plane.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub bend_plane: Option<BendPlane>,
    /// The tether's friction coefficient on this section's wall (default: the robot's `mu1`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub tether_mu: Option<f64>,
    /// What is on its wall to clean off (default: sediment; MODEL.md, "Cleaning coverage").
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub deposit: Option<crate::coverage::Deposit>,
}

/// The plane of a bend.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum BendPlane {
    /// Horizontal, turning left.
    Left,
    /// Horizontal, turning right.
    Right,
    /// Vertical, centre below the pipe: the slope falls along it.
    Crest,
    /// Vertical, centre above the pipe: the slope rises along it.
    Sag,
}

impl BendPlane {
    /// Where the bend's centre lies around the pipe axis, rad, measured like the wheel angles
    /// (clockwise from the top, looking in the direction of travel): sag 0°, right 90°,
    /// crest 180°, left 270°.
    pub fn centre_angle_rad(self) -> f64 {
        match self {
            BendPlane::Sag => 0.0,
            BendPlane::Right => 90f64.to_radians(),
            BendPlane::Crest => 180f64.to_radians(),
            BendPlane::Left => 270f64.to_radians(),
        }
    }

    /// snake_case name.
    pub const fn name(self) -> &'static str {
        match self {
            BendPlane::Left => "left",
            BendPlane::Right => "right",
            BendPlane::Crest => "crest",
            BendPlane::Sag => "sag",
        }
    }

    /// From its name.
    pub fn parse(s: &str) -> Option<BendPlane> {
        [BendPlane::Left, BendPlane::Right, BendPlane::Crest, BendPlane::Sag]
            .into_iter()
            .find(|p| p.name() == s)
    }
}

impl Section {
    /// A straight section.
    pub fn straight(length_m: f64, diameter_mm: f64, slope_deg: f64) -> Section {
        Section { length_m, diameter_mm, slope_deg, ..Default::default() }
    }

    /// A bend of `deg` degrees, radius `radius_m`, in `plane`.
    pub fn bend(deg: f64, radius_m: f64, plane: BendPlane, diameter_mm: f64) -> Section {
        Section {
            length_m: radius_m * deg.to_radians(),
            diameter_mm,
            bend_deg: Some(deg),
            bend_radius_m: Some(radius_m),
            bend_plane: Some(plane),
            ..Default::default()
        }
    }

    /// The bend, if this is one: (angle rad, radius m, plane).
    pub fn bend_of(&self) -> Option<(f64, f64, BendPlane)> {
        Some((self.bend_deg?.to_radians(), self.bend_radius_m?, self.bend_plane?))
    }

    /// Length along the centreline, m.
    pub fn len_m(&self) -> f64 {
        match self.bend_of() {
            Some((phi, r, _)) => r * phi,
            None => self.length_m,
        }
    }
}

/// One section placed on the path: where it starts, its slopes in and out, its friction.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Placed<'a> {
    /// The section.
    pub section: &'a Section,
    /// Chainage of its start, m.
    pub start_m: f64,
    /// Its length, m.
    pub length_m: f64,
    /// Slope where it starts, rad.
    pub slope_in: f64,
    /// Slope where it ends, rad.
    pub slope_out: f64,
}

impl Placed<'_> {
    /// Slope at chainage `x` within it, rad (a vertical bend's changes evenly along it).
    pub fn slope_at(&self, x: f64) -> f64 {
        let f = ((x - self.start_m) / self.length_m.max(1e-9)).clamp(0.0, 1.0);
        self.slope_in + (self.slope_out - self.slope_in) * f
    }

    /// Curvature κ = 1/R, 1/m (0 on a straight).
    pub fn curvature_per_m(&self) -> f64 {
        self.section.bend_of().map_or(0.0, |(_, r, _)| 1.0 / r)
    }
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
    /// A section that contradicts the ones around it, or the robot.
    #[error("section {index}: {message}")]
    Section {
        /// 1-based section number.
        index: usize,
        /// What is wrong, with the numbers.
        message: String,
    },
}

/// The tightest bend the robot passes (MODEL.md's default minimum radius), m.
pub const BEND_RADIUS_MIN_M: f64 = 2.0;
/// A straight's slope matches the vertical bend before it within this, degrees.
pub const SLOPE_MATCH_DEG: f64 = 0.01;
/// Tether friction coefficients a section may carry.
pub const TETHER_MU_RANGE: (f64, f64) = (0.0, 1.0);
/// Bend angles a section may have, degrees.
pub const BEND_DEG_MAX: f64 = 180.0;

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

    /// Two right-angle bends with a tuberculated stretch between them (shipped as
    /// `profiles/bends.toml`).
    pub fn two_bends() -> Profile {
        Profile::parse(include_str!("../profiles/bends.toml"), "profiles/bends.toml")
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
            range("diameter_mm", s.diameter_mm, p.d_min_m * 1e3, p.d_max_m * 1e3, "mm")?;
            if let Some(mu) = s.tether_mu {
                range("tether_mu", mu, TETHER_MU_RANGE.0, TETHER_MU_RANGE.1, "")?;
            }
            let section = |message: String| Err(ProfileError::Section { index: i + 1, message });
            match (s.bend_deg, s.bend_radius_m, s.bend_plane) {
                (None, None, None) => {
                    range("length_m", s.length_m, 0.1, 10_000.0, "m")?;
                    range("slope_deg", s.slope_deg, -MAX_SLOPE_DEG, MAX_SLOPE_DEG, "°")?;
                }
                (Some(deg), Some(r), Some(_)) => {
                    range("bend_deg", deg, 1.0, BEND_DEG_MAX, "°")?;
                    if !(r.is_finite() && (BEND_RADIUS_MIN_M..=1000.0).contains(&r)) {
                        return Err(ProfileError::Range {
                            index: i + 1,
                            field: "bend_radius_m",
                            value: r,
                            limits: format!(
                                "{BEND_RADIUS_MIN_M}–1000 m (the robot's minimum radius is {BEND_RADIUS_MIN_M} m)"
                            ),
                        });
                    }
                    let len = r * deg.to_radians();
                    if s.length_m != 0.0 && (s.length_m - len).abs() > 0.01 {
                        return section(format!(
                            "length_m = {} does not match the bend's R·φ = {len:.3} m (leave it out)",
                            s.length_m
                        ));
                    }
                }
                _ => {
                    return section("a bend needs bend_deg, bend_radius_m and bend_plane together".into());
                }
            }
        }
        // A straight after a vertical bend carries the slope the bend ends on; slopes stay
        // within the robot's range along the bends.
        let mut prev: Option<Placed> = None;
        for (i, pl) in self.placed().enumerate() {
            let deg = |r: f64| r.to_degrees();
            if pl.slope_out.to_degrees().abs() > MAX_SLOPE_DEG + 1e-9 {
                return Err(ProfileError::Section {
                    index: i + 1,
                    message: format!(
                        "the bend ends on a slope of {:.2}°, outside ±{MAX_SLOPE_DEG}°",
                        deg(pl.slope_out)
                    ),
                });
            }
            if let Some(b) = prev
                && pl.section.bend_of().is_none()
                && matches!(b.section.bend_plane, Some(BendPlane::Crest | BendPlane::Sag))
                && (deg(pl.slope_in) - deg(b.slope_out)).abs() > SLOPE_MATCH_DEG
            {
                return Err(ProfileError::Section {
                    index: i + 1,
                    message: format!(
                        "slope_deg = {} does not match the {} bend before it, which ends on {:.2}°",
                        pl.section.slope_deg,
                        b.section.bend_plane.map_or("", BendPlane::name),
                        deg(b.slope_out)
                    ),
                });
            }
            prev = Some(pl);
        }
        Ok(())
    }

    /// The sections placed along the path, from the entrance.
    pub fn placed(&self) -> impl Iterator<Item = Placed<'_>> + '_ {
        let mut start = 0.0;
        let mut slope = 0.0f64;
        self.sections.iter().map(move |s| {
            let length_m = s.len_m();
            let slope_in = if s.bend_of().is_some() { slope } else { s.slope_deg.to_radians() };
            let slope_out = match s.bend_of() {
                Some((phi, _, BendPlane::Crest)) => slope_in - phi,
                Some((phi, _, BendPlane::Sag)) => slope_in + phi,
                _ => slope_in,
            };
            let pl = Placed { section: s, start_m: start, length_m, slope_in, slope_out };
            start += length_m;
            slope = slope_out;
            pl
        })
    }

    /// The placed section at chainage `x` (clamped to the ends).
    pub fn placed_at(&self, x: f64) -> Placed<'_> {
        let mut last = None;
        for pl in self.placed() {
            if x < pl.start_m + pl.length_m {
                return pl;
            }
            last = Some(pl);
        }
        last.expect("validated: not empty")
    }

    /// The bends: (start chainage m, end chainage m, the section).
    pub fn bends(&self) -> Vec<(f64, f64, &Section)> {
        self.placed()
            .filter(|p| p.section.bend_of().is_some())
            .map(|p| (p.start_m, p.start_m + p.length_m, p.section))
            .collect()
    }

    /// Total length, m.
    pub fn length_m(&self) -> f64 {
        self.sections.iter().map(Section::len_m).sum()
    }

    /// The section at chainage `x` (clamped to the ends).
    pub fn section_at(&self, x: f64) -> &Section {
        self.placed_at(x).section
    }

    /// Diameter at `x`, m.
    pub fn diameter_at(&self, x: f64) -> f64 {
        self.section_at(x).diameter_mm * 1e-3
    }

    /// Slope at `x`, rad.
    pub fn slope_at(&self, x: f64) -> f64 {
        self.placed_at(x).slope_at(x)
    }

    /// Every diameter step.
    pub fn steps(&self) -> Vec<Step> {
        let mut out = Vec::new();
        let mut start = 0.0;
        for w in self.sections.windows(2) {
            start += w[0].len_m();
            if w[0].diameter_mm != w[1].diameter_mm {
                out.push(Step {
                    chainage_m: start,
                    height_m: (w[0].diameter_mm - w[1].diameter_mm) * 1e-3 / 2.0,
                });
            }
        }
        out
    }

    /// The tension of the tether at chainage `x` with `t_w` at the winch, N, by MODEL.md's
    /// dT/ds = dir·μ1(s)·N(s) + W sin θ(s), T(0) = T_w: `dir` +1 while the tether slides
    /// toward the robot (advancing: the friction adds), −1 while it slides back toward the
    /// winch (retrieval: it takes away; the tension never goes below zero). On a straight N =
    /// W cos θ and the step is exact; in a bend N also carries the tension's pull T κ (at
    /// right angles to the weight in a left/right bend, with it on a crest, against it in a
    /// sag), integrated by RK4 in steps of at most 5° (a level left/right bend in
    /// IEEE 1185's closed form).
    pub fn tether_tension(&self, p: &Params, x: f64, t_w: f64, dir: f64) -> f64 {
        let w = p.u_kg_m * p.g;
        let mut t = t_w;
        for pl in self.placed() {
            if pl.start_m >= x {
                break;
            }
            let mu = pl.section.tether_mu.unwrap_or(p.mu1);
            let dl = (x - pl.start_m).min(pl.length_m);
            match pl.section.bend_of() {
                None => {
                    let th = pl.slope_in;
                    t = (t + (dir * mu * w * th.cos() + w * th.sin()) * dl).max(0.0);
                }
                Some((_, r, BendPlane::Left | BendPlane::Right)) if pl.slope_in == 0.0 => {
                    // Level: IEEE 1185's closed form, T cosh(μφ) ± √(T² + (W R)²) sinh(μφ).
                    let (mu_phi, wr) = (dir * mu * dl / r, w * r);
                    t = (t * mu_phi.cosh() + (t * t + wr * wr).sqrt() * mu_phi.sinh()).max(0.0);
                }
                Some((phi, r, plane)) => {
                    let kappa = 1.0 / r;
                    let rate = |s: f64, t: f64| {
                        let th = pl.slope_at(pl.start_m + s);
                        let (tk, wc) = (t.max(0.0) * kappa, w * th.cos());
                        let n = match plane {
                            BendPlane::Left | BendPlane::Right => tk.hypot(wc),
                            BendPlane::Crest => tk + wc,
                            BendPlane::Sag => (tk - wc).abs(),
                        };
                        dir * mu * n + w * th.sin()
                    };
                    let n = ((dl / pl.length_m * phi).to_degrees() / 5.0).ceil().max(1.0) as usize;
                    let h = dl / n as f64;
                    for i in 0..n {
                        let s = i as f64 * h;
                        let k1 = rate(s, t);
                        let k2 = rate(s + h / 2.0, t + h / 2.0 * k1);
                        let k3 = rate(s + h / 2.0, t + h / 2.0 * k2);
                        let k4 = rate(s + h, t + h * k3);
                        t = (t + h / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4)).max(0.0);
                    }
                }
            }
        }
        t
    }

    /// What the robot must pull at chainage `x` while advancing steadily, with back-tension
    /// `t_w` at the winch: F_I + G sin θ + T(x), N.
    pub fn load_at(&self, p: &Params, x: f64, t_w: f64) -> f64 {
        p.f_i_n + p.weight_n() * self.slope_at(x).sin() + self.tether_tension(p, x, t_w, 1.0)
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
