//! The robot's body, first version: a kinematic robot in a straight, level 1.4 m pipe. It
//! follows a commanded velocity within an acceleration limit and reports constant wall forces
//! for the reference preload of MODEL.md. The paper's physics replaces it (issue 3); the
//! firmware talks to it only through this small surface.

/// Reference mean wall force per wheel at d = 1.4 m, Δx = 31.219 mm (MODEL.md).
pub const REFERENCE_NORMAL_FORCE_N: f64 = 2288.40;
/// Reference spring compression, m.
pub const REFERENCE_COMPRESSION_M: f64 = 0.031_219;
/// Wheel radius r_d, m.
pub const WHEEL_RADIUS_M: f64 = 0.150;
/// Rolling resistance F_I, N.
pub const ROLLING_RESISTANCE_N: f64 = 1000.0;

/// Kinematic state of the robot.
#[derive(Debug, Clone, Default)]
pub struct Plant {
    /// Chainage of the robot from the pipe entrance, m.
    pub position_m: f64,
    /// Body speed, m/s.
    pub velocity_m_s: f64,
    /// Speed the drive is ramping toward, m/s.
    pub target_velocity_m_s: f64,
    /// Cleaning arm speed, rpm (follows the target at once in this version).
    pub arm_rpm: f64,
    /// Jet pressure, Pa.
    pub jet_pressure_pa: f64,
    /// Spring compression target per frame (front, rear), m.
    pub compression_m: [f64; 2],
}

impl Plant {
    /// A robot standing at the entrance with the reference preload.
    pub fn new() -> Plant {
        Plant { compression_m: [REFERENCE_COMPRESSION_M; 2], ..Plant::default() }
    }

    /// Advance by `dt` seconds with acceleration limit `accel` (m/s²).
    pub fn step(&mut self, dt: f64, accel: f64) {
        let dv = (self.target_velocity_m_s - self.velocity_m_s).clamp(-accel * dt, accel * dt);
        let v0 = self.velocity_m_s;
        self.velocity_m_s += dv;
        self.position_m += 0.5 * (v0 + self.velocity_m_s) * dt;
        if self.position_m < 0.0 {
            // The entrance is a wall for the robot.
            self.position_m = 0.0;
            self.velocity_m_s = self.velocity_m_s.max(0.0);
        }
    }

    /// Stop the drive at once (emergency stop, failsafe): brake, jet off, arm off.
    pub fn halt(&mut self) {
        self.velocity_m_s = 0.0;
        self.target_velocity_m_s = 0.0;
        self.jet_pressure_pa = 0.0;
        self.arm_rpm = 0.0;
    }

    /// Wall force per wheel from the compression, scaled linearly around the reference.
    pub fn normal_force_n(&self, frame: usize) -> f64 {
        REFERENCE_NORMAL_FORCE_N * self.compression_m[frame] / REFERENCE_COMPRESSION_M
    }

    /// Motor torque per wheel needed to overcome rolling resistance while moving, N·m.
    pub fn wheel_torque_nm(&self) -> f64 {
        if self.velocity_m_s == 0.0 {
            0.0
        } else {
            ROLLING_RESISTANCE_N.copysign(self.velocity_m_s) * WHEEL_RADIUS_M / 6.0
        }
    }
}
