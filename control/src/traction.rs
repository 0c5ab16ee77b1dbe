//! The traction monitor: the traction the robot can make now (from its measured wall forces),
//! the load of the tether over the planned profile (Eq. 42 section by section, with the
//! tether's weight where it climbs), the margin, the predicted reach, and a snag detector.
//! All forces come from `domain::model`, the same equations as `robot-stub analyze`.

use domain::model::Params;
use domain::profile::Profile;
use protocol::Telemetry;

/// Measured drive effort this far above the model, while moving, means a snag.
pub const SNAG_EXCESS_N: f64 = 1500.0;

/// What the monitor concludes from one telemetry sample.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TractionState {
    /// Robot chainage used (odometry), m.
    pub chainage_m: f64,
    /// Traction available: μ Σ F_i from the measured wall forces, capped by motor torque, N.
    pub available_n: f64,
    /// Modelled load at the robot: F_I + G sin θ + T_w + tether drag + tether weight, N.
    pub load_n: f64,
    /// The tether's part of it (drag + weight + T_w), N.
    pub tether_load_n: f64,
    /// available − load, N.
    pub margin_n: f64,
    /// Where, ahead on the planned profile, the margin reaches zero at the current preload, m
    /// (`None`: the profile can be driven to its end).
    pub reach_m: Option<f64>,
    /// Measured drive effort Σ T_i / r_d, N.
    pub effort_n: f64,
    /// Effort above the model, N (positive: something holds the robot back).
    pub effort_excess_n: f64,
    /// Mean measured spring compression, m.
    pub compression_m: f64,
}

/// The monitor: the planned profile and the robot's parameters.
#[derive(Debug, Clone)]
pub struct TractionMonitor {
    /// Robot and tether parameters.
    pub params: Params,
    /// The planned pipeline.
    profile: Profile,
    /// Its diameter steps.
    steps: Vec<domain::profile::Step>,
}

impl TractionMonitor {
    /// A monitor for a planned profile.
    pub fn new(params: Params, profile: Profile) -> TractionMonitor {
        TractionMonitor { params, steps: profile.steps(), profile }
    }

    /// The planned pipeline.
    pub fn profile(&self) -> &Profile {
        &self.profile
    }

    /// Its diameter steps.
    pub fn steps(&self) -> &[domain::profile::Step] {
        &self.steps
    }

    /// Evaluate one telemetry sample with the winch tension `t_w` (N).
    pub fn assess(&self, t: &Telemetry, t_w: f64) -> TractionState {
        let p = &self.params;
        let x = f64::from(t.odometry_m).max(0.0);
        let forces: f64 = t.wheels.iter().map(|w| f64::from(w.normal_force_n).max(0.0)).sum();
        let available = (p.mu * forces).min(p.torque_limit_n(6));
        let tether = self.profile.tether_tension(p, x, t_w, 1.0);
        let load = p.f_i_n + p.weight_n() * self.profile.slope_at(x).sin() + tether;
        let effort = t.wheels.iter().map(|w| f64::from(w.torque_nm)).sum::<f64>() / p.r_d_m;
        let compression = t.wheels.iter().map(|w| f64::from(w.compression_m)).sum::<f64>() / 6.0;
        let reach = None; // computed on demand: see `reach_from`
        TractionState {
            chainage_m: x,
            available_n: available,
            load_n: load,
            tether_load_n: tether,
            margin_n: available - load,
            reach_m: reach,
            effort_n: effort,
            effort_excess_n: effort - load,
            compression_m: compression,
        }
    }

    /// The first chainage at or beyond `x` where the margin at compression `dx` reaches zero.
    pub fn reach_from(&self, x: f64, dx: f64, t_w: f64) -> Option<f64> {
        let p = &self.params;
        let dx = dx.clamp(0.0, p.dx_max_m);
        let margin = |c: f64| {
            p.traction_at(&self.profile, c, dx, 0.0).unwrap_or(0.0) - self.profile.load_at(p, c, t_w)
        };
        let end = self.profile.length_m();
        let step = 5.0;
        let mut c = x;
        while c <= end {
            if margin(c) < 0.0 {
                let (mut lo, mut hi) = ((c - step).max(x), c);
                for _ in 0..30 {
                    let mid = 0.5 * (lo + hi);
                    if margin(mid) < 0.0 { hi = mid } else { lo = mid }
                }
                return Some(hi);
            }
            c += step;
        }
        None
    }
}
