//! Power over the tether (MODEL.md, "Power over the tether"): the surface supply holds V_s
//! across two copper conductors over the payout plus a surface run; the robot draws
//! P = P_idle + F_drive·v/η + P_arm; its input voltage is the larger root of
//! V_r² − V_s V_r + P R_loop = 0. No real root: the tether cannot carry that power.

use serde::{Deserialize, Serialize};

/// The supply, the conductors and the robot's draw.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct PowerParams {
    /// Surface supply, V DC.
    pub supply_v: f64,
    /// Cross-section of each of the two conductors, mm².
    pub conductor_mm2: f64,
    /// Resistivity of the conductors, Ω·mm²/m (copper 0.0175).
    pub resistivity_ohm_mm2_m: f64,
    /// Cable from the supply to the pipe entrance, m.
    pub surface_run_m: f64,
    /// The robot's draw standing, W.
    pub idle_w: f64,
    /// Drive efficiency, electrical to mechanical.
    pub drive_efficiency: f64,
    /// The arm's draw per rpm, W.
    pub arm_w_per_rpm: f64,
    /// The lowest input the robot works at, V (it browns out below).
    pub min_input_v: f64,
}

impl Default for PowerParams {
    fn default() -> Self {
        PowerParams {
            supply_v: 400.0,
            conductor_mm2: 6.0,
            resistivity_ohm_mm2_m: 0.0175,
            surface_run_m: 20.0,
            idle_w: 300.0,
            drive_efficiency: 0.85,
            arm_w_per_rpm: 15.0,
            min_input_v: 320.0,
        }
    }
}

impl PowerParams {
    /// Loop resistance with `payout_m` of tether out: R_loop = 2 L_c ρ / A, Ω.
    pub fn loop_ohm(&self, payout_m: f64) -> f64 {
        2.0 * (payout_m.max(0.0) + self.surface_run_m) * self.resistivity_ohm_mm2_m / self.conductor_mm2
    }

    /// The robot's draw: idle, the drive's mechanical power over its efficiency, the arm, W.
    pub fn draw_w(&self, drive_force_n: f64, speed_m_s: f64, arm_rpm: f64) -> f64 {
        self.idle_w
            + (drive_force_n * speed_m_s).abs() / self.drive_efficiency
            + self.arm_w_per_rpm * arm_rpm.abs()
    }

    /// The robot's input voltage drawing `power_w` over `loop_ohm`, V; `None` when the tether
    /// cannot carry that power at any voltage.
    pub fn robot_v(&self, power_w: f64, loop_ohm: f64) -> Option<f64> {
        let disc = self.supply_v * self.supply_v - 4.0 * power_w * loop_ohm;
        (disc >= 0.0).then(|| (self.supply_v + disc.sqrt()) / 2.0)
    }

    /// The most power the tether delivers with the robot's input at `at_v`: V (V_s − V) / R, W.
    pub fn power_at_w(&self, at_v: f64, loop_ohm: f64) -> f64 {
        at_v * (self.supply_v - at_v) / loop_ohm
    }

    /// The most power the robot may draw before its input falls to its minimum, W.
    pub fn headroom_w(&self, payout_m: f64) -> f64 {
        self.power_at_w(self.min_input_v, self.loop_ohm(payout_m))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn model_md_reference_values() {
        let p = PowerParams::default();
        let r = p.loop_ohm(1500.0);
        assert!((r - 8.8667).abs() < 1e-4, "{r}");
        let w = p.draw_w(6865.19, 5.0 / 60.0, 30.0);
        assert!((w - 1423.06).abs() < 0.01, "{w}");
        let v = p.robot_v(w, r).unwrap();
        assert!((v - 365.48).abs() < 0.01, "{v}");
        let most = p.power_at_w(320.0, r);
        assert!((most - 2887.0).abs() < 0.5, "{most}");
        assert_eq!(p.robot_v(p.supply_v * p.supply_v / (4.0 * r) + 1.0, r), None);
    }
}
