//! The robot's statics as `paper/MODEL.md` corrects them: the preload linkage (Eqs. 1–3, 9),
//! weight sharing (Eq. 14, corrected Eq. 16), per-wheel wall forces on a common sliding frame,
//! traction, the tether load (Eq. 42, with and without the tether's own weight on a slope),
//! reach, diameter steps (Eqs. 38–40) and the bounce/pitch modes (Eqs. 25–37).
//!
//! Pure functions of [`Params`] and SI inputs. Geometry outside the robot's range is an
//! error that names the input and its limits, never a NaN. The plant, `robot-stub analyze` and
//! the station's traction monitor all compute from here.

use serde::{Deserialize, Serialize};
use std::f64::consts::PI;

/// The robot, tether and environment parameters (defaults: MODEL.md's parameter set).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct Params {
    /// Robot mass m, kg.
    pub mass_kg: f64,
    /// Gravity g, m/s².
    pub g: f64,
    /// Spring rate k, N/m (101 N/mm).
    pub k_n_m: f64,
    /// Wheel–wall adhesion μ.
    pub mu: f64,
    /// Pivot C to pipe axis H, m.
    pub h_m: f64,
    /// Wheel radius r_d, m.
    pub r_d_m: f64,
    /// Link BC, m.
    pub l_m: f64,
    /// Link CD, m.
    pub l1_m: f64,
    /// Link DB, m.
    pub l2_m: f64,
    /// Spring free length L0, m.
    pub l0_m: f64,
    /// Usable spring compression, m.
    pub dx_max_m: f64,
    /// Front wheel plane to centre of mass at `d_ref`, m.
    pub s1_ref_m: f64,
    /// Rear wheel plane to centre of mass at `d_ref`, m.
    pub s2_ref_m: f64,
    /// Diameter at which `s1_ref`/`s2_ref` hold, m.
    pub d_ref_m: f64,
    /// Smallest pipe the robot fits, m.
    pub d_min_m: f64,
    /// Largest pipe the robot reaches the wall of, m.
    pub d_max_m: f64,
    /// Pitch inertia about the centre of mass J_C, kg·m².
    pub j_c_kg_m2: f64,
    /// Equivalent damping per frame c1, N·s/m.
    pub c1_n_s_m: f64,
    /// Tether–pipe friction μ1.
    pub mu1: f64,
    /// Tether mass per metre u, kg/m.
    pub u_kg_m: f64,
    /// Rolling resistance F_I, N.
    pub f_i_n: f64,
    /// Peak torque of one drive motor at the wheel, N·m.
    pub motor_torque_max_nm: f64,
}

impl Default for Params {
    fn default() -> Self {
        Params {
            mass_kg: 450.0,
            g: 9.81,
            k_n_m: 101_000.0,
            mu: 0.5,
            h_m: 0.240,
            r_d_m: 0.150,
            l_m: 0.450,
            l1_m: 0.350,
            l2_m: 0.105,
            l0_m: 0.300,
            dx_max_m: 0.060,
            s1_ref_m: 0.44,
            s2_ref_m: 0.66,
            d_ref_m: 1.4,
            d_min_m: 1.2,
            d_max_m: 1.4,
            j_c_kg_m2: 120.0,
            c1_n_s_m: 1800.0,
            mu1: 0.06,
            u_kg_m: 3.0,
            f_i_n: 1000.0,
            motor_torque_max_nm: 300.0,
        }
    }
}

/// An input outside what the model (or the robot) can take.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ModelError {
    /// The pipe diameter is outside the robot's range.
    #[error("diameter {value_mm:.1} mm is outside the robot's range {min_mm:.0}–{max_mm:.0} mm")]
    Diameter {
        /// Given, mm.
        value_mm: f64,
        /// Lowest, mm.
        min_mm: f64,
        /// Highest, mm.
        max_mm: f64,
    },
    /// The spring compression is outside its usable range.
    #[error("compression {value_mm:.3} mm is outside 0–{max_mm:.0} mm")]
    Compression {
        /// Given, mm.
        value_mm: f64,
        /// Highest, mm.
        max_mm: f64,
    },
    /// A value that must be finite is not.
    #[error("{field} must be a finite number, got {value}")]
    NotFinite {
        /// Which input.
        field: &'static str,
        /// Given.
        value: f64,
    },
    /// A step higher than the wheel can climb at all (h ≥ r_d, or β + λ ≥ 90°).
    #[error("a {h_mm:.1} mm step is beyond what the wheel can climb (limit {max_mm:.1} mm)")]
    Step {
        /// Given, mm.
        h_mm: f64,
        /// Highest the geometry allows, mm.
        max_mm: f64,
    },
    /// A slope outside ±90°.
    #[error("slope {value_deg:.1}° is outside −90°…90°")]
    Slope {
        /// Given, degrees.
        value_deg: f64,
    },
}

fn finite(field: &'static str, value: f64) -> Result<f64, ModelError> {
    if value.is_finite() { Ok(value) } else { Err(ModelError::NotFinite { field, value }) }
}

/// The linkage angles for one pipe diameter and spring compression (MODEL.md conventions).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Linkage {
    /// Arm angle β, rad (Eq. 2).
    pub beta: f64,
    /// Angle of CD, γ = β − ∠BCD, rad (Eq. 3).
    pub gamma: f64,
    /// Spring angle α, rad (Eq. 1).
    pub alpha: f64,
    /// Slider position x_A, m.
    pub x_a: f64,
}

impl Params {
    /// The robot's weight G, N.
    pub fn weight_n(&self) -> f64 {
        self.mass_kg * self.g
    }

    /// ∠BCD, rad.
    pub fn angle_bcd(&self) -> f64 {
        let (l, l1, l2) = (self.l_m, self.l1_m, self.l2_m);
        ((l * l + l1 * l1 - l2 * l2) / (2.0 * l * l1)).acos()
    }

    /// Check a diameter against the robot's range.
    pub fn check_diameter(&self, d: f64) -> Result<f64, ModelError> {
        let d = finite("diameter", d)?;
        if d < self.d_min_m - 1e-9 || d > self.d_max_m + 1e-9 {
            return Err(ModelError::Diameter {
                value_mm: d * 1e3,
                min_mm: self.d_min_m * 1e3,
                max_mm: self.d_max_m * 1e3,
            });
        }
        Ok(d)
    }

    /// Check a compression against its usable range.
    pub fn check_compression(&self, dx: f64) -> Result<f64, ModelError> {
        let dx = finite("compression", dx)?;
        if !(0.0..=self.dx_max_m + 1e-12).contains(&dx) {
            return Err(ModelError::Compression { value_mm: dx * 1e3, max_mm: self.dx_max_m * 1e3 });
        }
        Ok(dx)
    }

    /// β for a diameter (Eq. 2), unchecked.
    fn beta_raw(&self, d: f64) -> f64 {
        ((d - 2.0 * self.h_m - 2.0 * self.r_d_m) / (2.0 * self.l_m)).clamp(-1.0, 1.0).asin()
    }

    /// The linkage at diameter `d` and compression `dx` (Eqs. 1–3).
    pub fn linkage(&self, d: f64, dx: f64) -> Result<Linkage, ModelError> {
        let d = self.check_diameter(d)?;
        let dx = self.check_compression(dx)?;
        Ok(self.linkage_at_beta(self.beta_raw(d), dx))
    }

    fn linkage_at_beta(&self, beta: f64, dx: f64) -> Linkage {
        let gamma = beta - self.angle_bcd();
        let spring = self.l0_m - dx;
        let alpha = (self.l1_m * gamma.sin() / spring).clamp(-1.0, 1.0).asin();
        let x_a = spring * alpha.cos() + self.l1_m * gamma.cos();
        Linkage { beta, gamma, alpha, x_a }
    }

    /// Wall force of one wheel from its spring, F_n of Eq. 9, for a wheel of arm angle
    /// `lk.beta`. `mu_signed` is +μ driving forward, −μ reversing, 0 at rest.
    fn eq9(&self, lk: &Linkage, dx: f64, mu_signed: f64) -> f64 {
        (self.l1_m / self.l_m) * self.k_n_m * dx * (lk.alpha + lk.gamma).sin()
            / (lk.beta.cos() + mu_signed * lk.beta.sin())
    }

    /// Mean wall force per wheel F̄ (Eq. 9) while driving (`mu_signed` = ±μ) or at rest (0).
    pub fn normal_force(&self, d: f64, dx: f64, mu_signed: f64) -> Result<f64, ModelError> {
        let lk = self.linkage(d, dx)?;
        Ok(self.eq9(&lk, dx, mu_signed))
    }

    /// Front and rear wheel-plane distances to the centre of mass at diameter `d`, m.
    pub fn s1_s2(&self, d: f64) -> (f64, f64) {
        let shift = self.l_m * (self.beta_raw(d).cos() - self.beta_raw(self.d_ref_m).cos());
        (self.s1_ref_m + shift, self.s2_ref_m - shift)
    }

    /// Weight carried by the front and rear frames, G_f and G_r (Eq. 14), N.
    pub fn frame_weights(&self, d: f64, slope: f64) -> (f64, f64) {
        let (s1, s2) = self.s1_s2(d);
        let s = s1 + s2;
        let g = self.weight_n() * slope.cos();
        (s2 / s * g, s1 / s * g)
    }

    /// Torque-limited traction of six motors, N.
    pub fn torque_limit_n(&self, motors: usize) -> f64 {
        motors as f64 * self.motor_torque_max_nm / self.r_d_m
    }

    /// Tether load by Eq. 42: μ1 u L_w g cos θ + F_I + G sin θ, N.
    pub fn tether_load(&self, l_w: f64, slope: f64) -> f64 {
        self.mu1 * self.u_kg_m * l_w * self.g * slope.cos() + self.f_i_n + self.weight_n() * slope.sin()
    }

    /// Eq. 42 with the tether lying on the same slope: adds its weight u L_w g sin θ, N.
    pub fn tether_load_on_slope(&self, l_w: f64, slope: f64) -> f64 {
        self.tether_load(l_w, slope) + self.u_kg_m * l_w * self.g * slope.sin()
    }

    /// Longest tether the traction can pull by Eq. 42, m (zero if none; infinite if the
    /// tether costs nothing, i.e. cos θ = 0).
    pub fn reach(&self, traction: f64, slope: f64) -> f64 {
        let per_m = self.mu1 * self.u_kg_m * self.g * slope.cos();
        reach_of(traction - self.f_i_n - self.weight_n() * slope.sin(), per_m)
    }

    /// Reach with the tether on the slope too, m.
    pub fn reach_on_slope(&self, traction: f64, slope: f64) -> f64 {
        let per_m = self.u_kg_m * self.g * (self.mu1 * slope.cos() + slope.sin());
        reach_of(traction - self.f_i_n - self.weight_n() * slope.sin(), per_m)
    }

    /// Contact angle λ of a step of height `h` (Eq. 39), rad.
    pub fn step_angle(&self, h: f64) -> Result<f64, ModelError> {
        let h = finite("step height", h)?;
        if !(0.0..self.r_d_m).contains(&h) {
            return Err(ModelError::Step { h_mm: h * 1e3, max_mm: self.r_d_m * 1e3 });
        }
        Ok((1.0 - h / self.r_d_m).acos())
    }

    /// Radial stiffness of one wheel at fixed slider position, k_r = −dF_n/dy_B (μ = 0), N/m.
    pub fn radial_stiffness(&self, d: f64, dx: f64) -> Result<f64, ModelError> {
        let lk = self.linkage(d, dx)?;
        // Move the wheel axle radially by ±e with the slider held: β changes, and with it the
        // spring length, so Δx changes.
        let force_at = |beta: f64| {
            let gamma = beta - self.angle_bcd();
            let (dxa, dya) = (lk.x_a - self.l1_m * gamma.cos(), -self.l1_m * gamma.sin());
            let spring = (dxa * dxa + dya * dya).sqrt();
            let dx_here = self.l0_m - spring;
            self.eq9(&self.linkage_at_beta(beta, dx_here), dx_here, 0.0)
        };
        let e = 1e-6;
        let y = |beta: f64| self.l_m * beta.sin();
        let (b1, b2) = (lk.beta - e, lk.beta + e);
        Ok(-(force_at(b2) - force_at(b1)) / (y(b2) - y(b1)))
    }

    /// Undamped bounce/pitch frequencies (Eqs. 25–37, corrected), Hz, ascending.
    pub fn modes_hz(&self, d: f64, dx: f64) -> Result<[f64; 2], ModelError> {
        let k1 = 1.5 * self.radial_stiffness(d, dx)?;
        let (l1, l2) = self.s1_s2(d);
        let (m, j) = (self.mass_kg, self.j_c_kg_m2);
        // det(K − ω² M) = 0 with K = k1 [[2, l2−l1], [l2−l1, l1²+l2²]], M = diag(m, J).
        let (a, b, c) = (2.0 * k1, k1 * (l2 - l1), k1 * (l1 * l1 + l2 * l2));
        // (a − ω²m)(c − ω²J) − b² = 0  →  mJ ω⁴ − (aJ + cm) ω² + (ac − b²) = 0
        let qa = m * j;
        let qb = -(a * j + c * m);
        let qc = a * c - b * b;
        let disc = (qb * qb - 4.0 * qa * qc).max(0.0).sqrt();
        let w2 = [(-qb - disc) / (2.0 * qa), (-qb + disc) / (2.0 * qa)];
        Ok(w2.map(|w| w.max(0.0).sqrt() / (2.0 * PI)))
    }
}

fn reach_of(spare: f64, per_m: f64) -> f64 {
    if spare <= 0.0 {
        0.0
    } else if per_m <= 0.0 {
        f64::INFINITY
    } else {
        spare / per_m
    }
}

/// The wall angles of the six wheels for roll φ (rad): φ, φ−120°, φ+120°, front then rear.
pub fn wheel_angles(roll: f64) -> [f64; 6] {
    let t = 2.0 * PI / 3.0;
    [roll, roll - t, roll + t, roll, roll - t, roll + t]
}

/// Wheel speed ratios in a bend of centreline radius `r_m` whose centre lies at `centre_rad`
/// around the pipe axis (see [`crate::profile::BendPlane::centre_angle_rad`]), pipe diameter
/// `d`, roll `roll`: wheel i runs on R_i = R − (d/2) cos(φ_i − ψ_b) and rolls without slip at
/// v·R_i/R (MODEL.md, "Wheels in a bend"). Wheels 1–6, front then rear.
pub fn bend_wheel_speed_ratios(d: f64, r_m: f64, centre_rad: f64, roll: f64) -> [f64; 6] {
    wheel_angles(roll).map(|phi| (r_m - d / 2.0 * (phi - centre_rad).cos()) / r_m)
}

/// Everything `robot-stub analyze` reports for one configuration.
#[derive(Debug, Clone, Serialize)]
pub struct Analysis {
    /// Mean wall force per wheel F̄ (Eq. 9, driving forward), N.
    pub normal_force_n: f64,
    /// The same at rest (μ = 0), N.
    pub normal_force_at_rest_n: f64,
    /// Wall force per wheel, front 1–3 then rear 4–6, N (0 for a wheel that lifted off).
    pub wheel_forces_n: [f64; 6],
    /// The weight-induced part of each wheel's force, (2/3) G_f [max cos φ_j − cos φ_i], N.
    pub gravity_forces_n: [f64; 6],
    /// Weight on the front and rear frames (Eq. 14), N.
    pub frame_weights_n: [f64; 2],
    /// Traction μ Σ F_i, capped by motor torque, N.
    pub traction_n: f64,
    /// Traction limit of the motors, N.
    pub torque_limit_n: f64,
    /// Eq. 42, N.
    pub tether_load_n: f64,
    /// Eq. 42 plus the tether's weight on the slope, N.
    pub tether_load_on_slope_n: f64,
    /// Which load governs: "eq42" or "on_slope".
    pub governing_load: &'static str,
    /// Traction minus the governing load, N.
    pub margin_n: f64,
    /// Longest tether by Eq. 42, m.
    pub reach_m: f64,
    /// Longest tether with its weight on the slope, m.
    pub reach_on_slope_m: f64,
    /// Step contact angle λ, degrees (when a step height was given).
    pub step_angle_deg: Option<f64>,
    /// Eq. 40's balance at the step, N (≥ 0 passes).
    pub step_margin_n: Option<f64>,
    /// Eq. 40 holds.
    pub step_passable: Option<bool>,
    /// Undamped bounce/pitch frequencies, Hz.
    pub modes_hz: [f64; 2],
    /// Arm angle β, degrees.
    pub beta_deg: f64,
}

/// The inputs of one analysis.
#[derive(Debug, Clone, Copy)]
pub struct Inputs {
    /// Pipe inner diameter, m.
    pub diameter_m: f64,
    /// Spring compression Δx (both frames), m.
    pub compression_m: f64,
    /// Roll φ, rad.
    pub roll_rad: f64,
    /// Slope θ, rad.
    pub slope_rad: f64,
    /// Tether in the pipe L_w, m.
    pub tether_m: f64,
    /// Step height, m, if any.
    pub step_m: Option<f64>,
}

impl Params {
    /// Wall forces of the six wheels with mean forces `f_bar` per frame, roll and slope; a
    /// wheel whose force would be ≤ 0 has lifted off and gets 0.
    pub fn wheel_forces(&self, d: f64, f_bar: [f64; 2], roll: f64, slope: f64) -> [f64; 6] {
        let (gf, gr) = self.frame_weights(d, slope);
        let ang = wheel_angles(roll);
        core::array::from_fn(|i| {
            let (fb, g) = if i < 3 { (f_bar[0], gf) } else { (f_bar[1], gr) };
            (fb - 2.0 / 3.0 * g * ang[i].cos()).max(0.0)
        })
    }

    /// Run the whole analysis.
    pub fn analyze(&self, x: &Inputs) -> Result<Analysis, ModelError> {
        let d = self.check_diameter(x.diameter_m)?;
        let dx = self.check_compression(x.compression_m)?;
        let roll = finite("roll", x.roll_rad)?;
        let slope = finite("slope", x.slope_rad)?;
        if slope.abs() > PI / 2.0 {
            return Err(ModelError::Slope { value_deg: slope.to_degrees() });
        }
        let l_w = finite("tether length", x.tether_m)?.max(0.0);
        let lk = self.linkage(d, dx)?;
        let f_bar = self.eq9(&lk, dx, self.mu);
        let wheels = self.wheel_forces(d, [f_bar; 2], roll, slope);
        let (gf, gr) = self.frame_weights(d, slope);
        let ang = wheel_angles(roll);
        let max_front = ang[..3].iter().map(|a| a.cos()).fold(f64::MIN, f64::max);
        let gravity = core::array::from_fn(|i| {
            let g = if i < 3 { gf } else { gr };
            2.0 / 3.0 * g * (max_front - ang[i].cos())
        });
        let torque_limit = self.torque_limit_n(6);
        let traction = (self.mu * wheels.iter().sum::<f64>()).min(torque_limit);
        let load = self.tether_load(l_w, slope);
        let load_slope = self.tether_load_on_slope(l_w, slope);
        let (governing, governing_load) =
            if load_slope > load { ("on_slope", load_slope) } else { ("eq42", load) };
        let (step_angle, step_margin) = match x.step_m {
            None => (None, None),
            Some(h) => {
                let lambda = self.step_angle(h)?;
                if lk.beta + lambda >= PI / 2.0 {
                    let max_lambda = PI / 2.0 - lk.beta;
                    return Err(ModelError::Step {
                        h_mm: h * 1e3,
                        max_mm: self.r_d_m * (1.0 - max_lambda.cos()) * 1e3,
                    });
                }
                let f_nl = (self.l1_m / self.l_m) * self.k_n_m * dx * (lk.alpha + lk.gamma).sin()
                    / ((lambda + lk.beta).cos() + self.mu * (lambda + lk.beta).sin());
                let climbing = 3.0 * (self.mu * f_nl * lambda.cos() - f_nl * lambda.sin());
                let other_frame = 3.0 * self.mu * f_bar;
                (Some(lambda), Some(climbing + other_frame - governing_load))
            }
        };
        Ok(Analysis {
            normal_force_n: f_bar,
            normal_force_at_rest_n: self.eq9(&lk, dx, 0.0),
            wheel_forces_n: wheels,
            gravity_forces_n: gravity,
            frame_weights_n: [gf, gr],
            traction_n: traction,
            torque_limit_n: torque_limit,
            tether_load_n: load,
            tether_load_on_slope_n: load_slope,
            governing_load: governing,
            margin_n: traction - governing_load,
            reach_m: self.reach(traction, slope),
            reach_on_slope_m: self.reach_on_slope(traction, slope),
            step_angle_deg: step_angle.map(f64::to_degrees),
            step_margin_n: step_margin,
            step_passable: step_margin.map(|m| m >= 0.0),
            modes_hz: self.modes_hz(d, dx)?,
            beta_deg: lk.beta.to_degrees(),
        })
    }

    /// The compression that gives `traction` at diameter `d` (driving forward, level, all
    /// wheels in contact), by bisection; `None` if out of the usable range.
    pub fn compression_for_traction(&self, d: f64, traction: f64) -> Result<Option<f64>, ModelError> {
        let d = self.check_diameter(d)?;
        let t = |dx: f64| self.normal_force(d, dx, self.mu).map(|f| 6.0 * self.mu * f);
        if t(self.dx_max_m)? < traction {
            return Ok(None);
        }
        let (mut lo, mut hi) = (0.0, self.dx_max_m);
        for _ in 0..60 {
            let mid = 0.5 * (lo + hi);
            if t(mid)? < traction { lo = mid } else { hi = mid }
        }
        Ok(Some(0.5 * (lo + hi)))
    }
}
