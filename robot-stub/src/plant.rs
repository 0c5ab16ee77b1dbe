//! The plant: the robot of MODEL.md driving along a pipeline profile, the tether it drags,
//! and the winch at the entrance. Pure and deterministic: [`Plant::step`] advances it by an
//! explicit time step and does no I/O, so the same inputs give the same run at any speedup.
//!
//! What it models, per step:
//! - the preload linkage of each frame: a slider the screw drive moves at a finite rate; the
//!   spring compression follows from the slider and the local diameter (so a diameter step
//!   changes it, as the paper says), and the wall forces from Eq. 9 and the weight sharing of
//!   Eqs. 14/16 with roll and slope; a wheel whose force reaches zero lifts off;
//! - traction limited by grip (μ Σ F_i over the wheels with a working motor) and by motor
//!   torque, shared equally by the working motors (power balance); wheel slip when the drive
//!   asks for more, and odometry from the wheels, which drifts under slip;
//! - diameter steps by Eqs. 38–40: a frame reaching a narrowing step climbs it only if the
//!   balance holds, otherwise the robot stops there; the bounce/pitch response (Eqs. 25–37)
//!   to each step crossing;
//! - the tether: the length in the pipe, its sliding drag and its weight over the profile,
//!   slack at the entrance when the winch pays out faster than the robot moves (a kink beyond
//!   the limit), elastic stretch and steeply rising tension when it pays out slower;
//! - the winch: speed and tension modes with a line-speed limit and acceleration, brake, the
//!   payout counter and the load cell.

use crate::model::Params;
use crate::profile::Profile;

/// Tether and winch parameters (MODEL.md's simulator defaults).
#[derive(Debug, Clone, PartialEq)]
pub struct TetherParams {
    /// Axial stiffness EA, N.
    pub ea_n: f64,
    /// Tension at the winch with the tether slack (the drum's own drag), N.
    pub tension_floor_n: f64,
    /// Slack beyond which the hose kinks, m.
    pub slack_limit_m: f64,
    /// Hose rating at the winch, N.
    pub tension_limit_n: f64,
    /// Winch line speed limit, m/s (10 m/min).
    pub line_speed_max_m_s: f64,
    /// Winch acceleration, m/s².
    pub line_accel_m_s2: f64,
    /// Tether length on the drum, m.
    pub length_m: f64,
    /// Tether between the drum and the pipe entrance (level wind, sheaves), m: its length
    /// adds to the in-pipe length in the axial stiffness.
    pub surface_run_m: f64,
    /// Natural frequency of the drive's tension loop, rad/s.
    pub tension_loop_rad_s: f64,
    /// The supply and the conductors in the tether (MODEL.md, "Power over the tether").
    pub power: domain::power::PowerParams,
}

impl Default for TetherParams {
    fn default() -> Self {
        TetherParams {
            ea_n: 2.0e6,
            tension_floor_n: 50.0,
            slack_limit_m: 5.0,
            tension_limit_n: 4000.0,
            line_speed_max_m_s: 10.0 / 60.0,
            line_accel_m_s2: 0.05,
            length_m: 1600.0,
            surface_run_m: 20.0,
            tension_loop_rad_s: 1.0,
            power: domain::power::PowerParams::default(),
        }
    }
}

/// What the winch drive is told to do.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub enum WinchMode {
    /// Brake on, drum held.
    #[default]
    Lock,
    /// Run at a line speed (positive pays out).
    Speed(f64),
    /// Hold a tension at the level wind, N.
    Tension(f64),
}

/// Faults injected into the plant (each also settable while running).
#[derive(Debug, Clone, PartialEq, Default)]
pub struct PlantFaults {
    /// Drive motors that have failed (indices 0–5: wheels 1–6).
    pub failed_motors: [bool; 6],
    /// A slippery section: (from, to, μ there).
    pub slippery: Option<(f64, f64, f64)>,
    /// A snag: beyond this chainage the tether is caught and adds this load, (chainage, N).
    pub snag: Option<(f64, f64)>,
    /// The leak sensor is wet.
    pub leak: bool,
}

/// A preload goal for one frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum PreloadGoal {
    /// Hold this spring compression, m.
    Compression(f64),
    /// Hold this mean wall force per wheel (driving), N.
    NormalForce(f64),
}

/// The winch's state.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct WinchState {
    /// Commanded mode.
    pub mode: WinchMode,
    /// Tether paid out at the level wind, m.
    pub payout_m: f64,
    /// Line speed, m/s (positive paying out).
    pub line_speed_m_s: f64,
    /// Load cell at the level wind, N.
    pub tension_n: f64,
    /// Brake engaged.
    pub brake: bool,
    /// Integral state of the tension loop (a line speed), m/s.
    pub tension_integral_m_s: f64,
    /// Tension beyond the hose rating seen since the last reset.
    pub over_tension: bool,
    /// Slack beyond the kink limit seen since the last reset.
    pub kinked: bool,
}

/// Index of the front and rear frames.
const FRONT: usize = 0;
const REAR: usize = 1;

/// The whole simulated world.
#[derive(Debug, Clone)]
pub struct Plant {
    /// Robot parameters.
    pub params: Params,
    /// Tether and winch parameters.
    pub tether: TetherParams,
    /// Ground truth pipeline.
    pub profile: Profile,
    /// Its diameter steps (derived once).
    steps: Vec<crate::profile::Step>,
    /// Injected faults.
    pub faults: PlantFaults,
    /// Roll of the robot in the pipe φ, rad (set by the scenario; the robot does not roll).
    pub roll_rad: f64,
    /// Chainage of the robot's centre of mass, m.
    pub position_m: f64,
    /// Body speed, m/s.
    pub velocity_m_s: f64,
    /// Commanded speed, m/s.
    pub target_velocity_m_s: f64,
    /// Speed setpoint after the acceleration ramp, m/s (the wheels' rim speed when slipping).
    ref_velocity_m_s: f64,
    /// Wheel rim speed, m/s.
    pub wheel_speed_m_s: f64,
    /// Brake on (drive off).
    pub brake: bool,
    /// Wheel odometry, m.
    pub odometry_m: f64,
    /// Slider position x_A per frame, m.
    slider_m: [f64; 2],
    /// Preload goal per frame.
    pub preload_goal: [PreloadGoal; 2],
    /// Diameter under each frame, m (changes when the frame crosses a step).
    diameter_m: [f64; 2],
    /// Drive force delivered, N.
    pub drive_force_n: f64,
    /// Traction available (grip and torque), N.
    pub traction_n: f64,
    /// Load on the robot's tail from the tether, N.
    pub tail_load_n: f64,
    /// Held in front of a step it cannot climb (the step's chainage).
    pub blocked_at_m: Option<f64>,
    /// Bounce x_C (m), pitch ψ (rad) and their rates.
    vib: [f64; 4],
    /// Base displacement input per frame from step crossings, m, and time left in it, s.
    base: [(f64, f64); 2],
    /// Cleaning arm, rpm.
    pub arm_rpm: f64,
    /// Jet pressure, Pa.
    pub jet_pressure_pa: f64,
    /// The winch.
    pub winch: WinchState,
    /// Simulated time, s.
    pub time_s: f64,
    /// The robot's input fell below its minimum since the last reset (it halted).
    pub browned_out: bool,
    /// The bend the firmware was told of (radius m, centre angle rad): it drives each wheel
    /// at v·R_i/R; `None`: all at v.
    pub bend_told: Option<(f64, f64)>,
    /// Scrub now: the largest mismatch between a wheel's driven and its path's speed, as a
    /// fraction of the speed (0 when rolling clean).
    pub scrub: f64,
    /// The resistance the scrubbing wheels add, N.
    pub scrub_force_n: f64,
}

/// Back-tension the winch holds at power-up, N.
pub const DEFAULT_BACK_TENSION_N: f64 = 150.0;

/// Slider speed of the screw drive, m/s.
const SLIDER_SPEED_M_S: f64 = 0.002;
/// Speed-loop time constant of the drive, s.
const DRIVE_TAU_S: f64 = 0.3;

impl Plant {
    /// A robot at the entrance of `profile` with the reference preload (31.219 mm). The winch
    /// starts in tension mode holding [`DEFAULT_BACK_TENSION_N`], so the robot can drive before
    /// anything commands the winch (a station's coordinator takes it over through Modbus).
    pub fn new(params: Params, tether: TetherParams, profile: Profile) -> Plant {
        let d0 = profile.diameter_at(0.0);
        let dx0 = 0.031_219;
        let x_a = params.linkage(d0, dx0).map(|l| l.x_a).unwrap_or(0.5);
        let mut p = Plant {
            params,
            tether,
            steps: profile.steps(),
            profile,
            faults: PlantFaults::default(),
            roll_rad: 0.0,
            position_m: 0.0,
            velocity_m_s: 0.0,
            target_velocity_m_s: 0.0,
            ref_velocity_m_s: 0.0,
            wheel_speed_m_s: 0.0,
            brake: true,
            odometry_m: 0.0,
            slider_m: [x_a; 2],
            preload_goal: [PreloadGoal::Compression(dx0); 2],
            diameter_m: [d0; 2],
            drive_force_n: 0.0,
            traction_n: 0.0,
            tail_load_n: 0.0,
            blocked_at_m: None,
            vib: [0.0; 4],
            base: [(0.0, 0.0); 2],
            arm_rpm: 0.0,
            jet_pressure_pa: 0.0,
            winch: WinchState { mode: WinchMode::Tension(DEFAULT_BACK_TENSION_N), ..Default::default() },
            time_s: 0.0,
            browned_out: false,
            bend_told: None,
            scrub: 0.0,
            scrub_force_n: 0.0,
        };
        p.winch.tension_n = p.tether.tension_floor_n;
        p
    }

    /// The default world: MODEL.md's robot on the level profile.
    pub fn reference() -> Plant {
        Plant::new(Params::default(), TetherParams::default(), Profile::level())
    }

    /// Stop the drive at once and brake; jet and arm off (emergency stop, failsafe).
    pub fn halt(&mut self) {
        self.target_velocity_m_s = 0.0;
        self.ref_velocity_m_s = 0.0;
        self.velocity_m_s = 0.0;
        self.wheel_speed_m_s = 0.0;
        self.brake = true;
        self.jet_pressure_pa = 0.0;
        self.arm_rpm = 0.0;
    }

    /// Command a drive speed (releases the brake unless zero).
    pub fn drive(&mut self, v: f64) {
        self.target_velocity_m_s = v;
        if v != 0.0 {
            self.brake = false;
        }
    }

    /// Spring compression of a frame now, m (0 front, 1 rear).
    pub fn compression_m(&self, frame: usize) -> f64 {
        self.compression_at(self.slider_m[frame], self.diameter_m[frame])
    }

    /// Compression given a slider position and diameter (the linkage closed at fixed x_A).
    fn compression_at(&self, x_a: f64, d: f64) -> f64 {
        let p = &self.params;
        let beta = ((d - 2.0 * p.h_m - 2.0 * p.r_d_m) / (2.0 * p.l_m)).clamp(-1.0, 1.0).asin();
        let gamma = beta - p.angle_bcd();
        let (dx, dy) = (x_a - p.l1_m * gamma.cos(), p.l1_m * gamma.sin());
        (p.l0_m - (dx * dx + dy * dy).sqrt()).clamp(0.0, p.dx_max_m)
    }

    /// Mean wall force per wheel of a frame, Eq. 9, with μ in the sense of motion, N.
    pub fn normal_force_n(&self, frame: usize) -> f64 {
        let mu = if self.wheel_speed_m_s > 0.0 {
            self.params.mu
        } else if self.wheel_speed_m_s < 0.0 {
            -self.params.mu
        } else {
            0.0
        };
        self.params.normal_force(self.diameter_m[frame], self.compression_m(frame), mu).unwrap_or(0.0)
    }

    /// Wall force of each wheel, N (0 when lifted off).
    pub fn wheel_forces_n(&self) -> [f64; 6] {
        let d = 0.5 * (self.diameter_m[FRONT] + self.diameter_m[REAR]);
        let f = [self.normal_force_n(FRONT), self.normal_force_n(REAR)];
        self.params.wheel_forces(d, f, self.roll_rad, self.slope())
    }

    /// Slope under the robot, rad.
    pub fn slope(&self) -> f64 {
        self.profile.slope_at(self.position_m)
    }

    /// Pitch reading: slope plus the pitch oscillation ψ, rad.
    pub fn pitch_rad(&self) -> f64 {
        self.slope() + self.vib[1]
    }

    /// Bounce x_C of the body, m.
    pub fn bounce_m(&self) -> f64 {
        self.vib[0]
    }

    /// Tether in the pipe L_w, m.
    pub fn tether_in_pipe_m(&self) -> f64 {
        self.position_m.min(self.winch.payout_m).max(0.0)
    }

    /// Tether paid out but not in the pipe (piled at the entrance), m.
    pub fn slack_m(&self) -> f64 {
        (self.winch.payout_m - self.position_m).max(0.0)
    }

    /// Slip ratio 0–1.
    pub fn slip(&self) -> f64 {
        let w = self.wheel_speed_m_s.abs();
        let body = if w < 1e-6 { 0.0 } else { ((w - self.velocity_m_s.abs()) / w).clamp(0.0, 1.0) };
        body.max(self.scrub)
    }

    /// The speed ratio each wheel's path needs here (MODEL.md, "Wheels in a bend": v·R_i/R in
    /// a bend, 1 on a straight), wheels 1–6.
    pub fn wheel_ratios_needed(&self) -> [f64; 6] {
        match self.profile.placed_at(self.position_m).section.bend_of() {
            Some((_, r, plane)) => crate::model::bend_wheel_speed_ratios(
                self.profile.diameter_at(self.position_m),
                r,
                plane.centre_angle_rad(),
                self.roll_rad,
            ),
            None => [1.0; 6],
        }
    }

    /// The speed ratio the firmware drives each wheel at: the bend it was told of, else 1.
    pub fn wheel_ratios_driven(&self) -> [f64; 6] {
        match self.bend_told {
            Some((r, centre)) => crate::model::bend_wheel_speed_ratios(
                self.profile.diameter_at(self.position_m),
                r,
                centre,
                self.roll_rad,
            ),
            None => [1.0; 6],
        }
    }

    /// Motor torque per wheel (equal share among working motors), N·m.
    pub fn wheel_torques_nm(&self) -> [f64; 6] {
        let n = self.faults.failed_motors.iter().filter(|f| !**f).count().max(1) as f64;
        core::array::from_fn(|i| {
            if self.faults.failed_motors[i] { 0.0 } else { self.drive_force_n / n * self.params.r_d_m }
        })
    }

    /// Grip at chainage `x` (a slippery section lowers it).
    fn mu_at(&self, x: f64) -> f64 {
        match self.faults.slippery {
            Some((a, b, mu)) if x >= a && x <= b => mu,
            _ => self.params.mu,
        }
    }

    /// Put the robot at chainage `x` with the tether paid out to it (scenario set-up).
    pub fn place_at(&mut self, x: f64) {
        self.position_m = x;
        self.odometry_m = x;
        self.winch.payout_m = x;
        for f in [FRONT, REAR] {
            let dx = self.compression_m(f);
            let offset = if f == FRONT {
                self.params.s1_s2(self.diameter_m[f]).0
            } else {
                -self.params.s1_s2(self.diameter_m[f]).1
            };
            let d = self.profile.diameter_at(x + offset);
            self.diameter_m[f] = d;
            if let Ok(l) = self.params.linkage(d, dx) {
                self.slider_m[f] = l.x_a;
            }
        }
    }

    /// Diameter under a frame, m.
    pub fn frame_diameter_m(&self, frame: usize) -> f64 {
        self.diameter_m[frame]
    }

    /// Set the winch mode (from its Modbus registers).
    pub fn set_winch(&mut self, mode: WinchMode) {
        self.winch.mode = mode;
    }

    /// Clear the winch's latched faults.
    pub fn reset_winch_faults(&mut self) {
        self.winch.over_tension = false;
        self.winch.kinked = false;
    }

    /// Advance the world by `dt` seconds; `accel` is the drive's acceleration limit (m/s²).
    pub fn step(&mut self, dt: f64, accel: f64) {
        self.time_s += dt;
        self.step_preload(dt);
        self.step_winch(dt);
        self.step_robot(dt, accel);
        self.step_vibration(dt);
        if self.supply_voltage_v() < self.tether.power.min_input_v {
            // Brown-out: the drives drop out (the electronics' reset is the firmware's).
            self.browned_out = true;
            self.halt();
        }
    }

    /// Skip `dt` of steady motion at once (the dry run's long steps): the robot keeps its
    /// speed, the tether its stretch; position, odometry and payout advance with the robot.
    /// Only for a stretch with nothing in it (no step, bend, section change or command): the
    /// caller's to check.
    pub fn cruise(&mut self, dt: f64) {
        self.time_s += dt;
        self.position_m += self.velocity_m_s * dt;
        self.odometry_m += self.wheel_speed_m_s * dt;
        self.winch.payout_m = (self.winch.payout_m + self.velocity_m_s * dt).clamp(0.0, self.tether.length_m);
    }

    /// The robot's electrical draw now: idle, the drive's mechanical power over its
    /// efficiency, the arm, W.
    pub fn power_w(&self) -> f64 {
        self.tether.power.draw_w(self.drive_force_n, self.velocity_m_s, self.arm_rpm)
    }

    /// The robot's input voltage: the larger root of V² − V_s V + P R_loop = 0 over the
    /// payout plus the surface run, V (0 when the tether cannot carry the draw).
    pub fn supply_voltage_v(&self) -> f64 {
        let pw = &self.tether.power;
        pw.robot_v(self.power_w(), pw.loop_ohm(self.winch.payout_m)).unwrap_or(0.0)
    }

    fn step_preload(&mut self, dt: f64) {
        for f in [FRONT, REAR] {
            let d = self.diameter_m[f];
            let target = match self.preload_goal[f] {
                PreloadGoal::Compression(c) => c,
                PreloadGoal::NormalForce(n) => {
                    // Invert Eq. 9 at this diameter by bisection on the compression.
                    let p = &self.params;
                    let (mut lo, mut hi) = (0.0, p.dx_max_m);
                    for _ in 0..30 {
                        let mid = 0.5 * (lo + hi);
                        if p.normal_force(d, mid, p.mu).unwrap_or(0.0) < n { lo = mid } else { hi = mid }
                    }
                    0.5 * (lo + hi)
                }
            };
            let err = target - self.compression_m(f);
            if err.abs() > 1e-5 {
                // A shorter spring (more compression) needs the slider nearer D: move x_A down.
                let mv = (SLIDER_SPEED_M_S * dt).min(err.abs() * 1.2);
                self.slider_m[f] -= mv * err.signum();
            }
        }
    }

    /// Axial stiffness of the tether between the drum and the robot, N/m.
    fn tether_stiffness(&self) -> f64 {
        self.tether.ea_n / (self.position_m.max(0.0) + self.tether.surface_run_m)
    }

    fn step_winch(&mut self, dt: f64) {
        let k = self.tether_stiffness();
        let t = &self.tether;
        let w = &mut self.winch;
        let desired = match w.mode {
            WinchMode::Lock => {
                w.tension_integral_m_s = 0.0;
                0.0
            }
            WinchMode::Speed(v) => {
                w.tension_integral_m_s = w.line_speed_m_s;
                v
            }
            WinchMode::Tension(set) => {
                // PI on tension, tuned from the tether's stiffness (which the drive knows from
                // its payout): critically damped at `tension_loop_rad_s`. Above the set
                // tension pay out, below it haul in.
                let wn = t.tension_loop_rad_s;
                let err = w.tension_n - set;
                w.tension_integral_m_s = (w.tension_integral_m_s + wn * wn / k * err * dt)
                    .clamp(-t.line_speed_max_m_s, t.line_speed_max_m_s);
                2.0 * wn / k * err + w.tension_integral_m_s
            }
        }
        .clamp(-t.line_speed_max_m_s, t.line_speed_max_m_s);
        let dv = (desired - w.line_speed_m_s).clamp(-t.line_accel_m_s2 * dt, t.line_accel_m_s2 * dt);
        w.line_speed_m_s += dv;
        w.brake = matches!(w.mode, WinchMode::Lock) && w.line_speed_m_s == 0.0;
        w.payout_m = (w.payout_m + w.line_speed_m_s * dt).clamp(0.0, t.length_m);
    }

    /// The tether's pull on the robot's tail for motion in direction `dir`, and the tension
    /// at the winch, N.
    fn tether_forces(&self, dir: f64) -> (f64, f64) {
        let x = self.position_m.max(0.0);
        let stretch = (x - self.winch.payout_m).max(0.0);
        let t_w = self.tether.tension_floor_n + self.tether_stiffness() * stretch;
        let snag = match self.faults.snag {
            Some((at, load)) if x > at => load,
            _ => 0.0,
        };
        // MODEL.md's tension along the path (bends, dirty stretches): the friction adds while
        // the tether slides toward the robot, takes away while it slides back to the winch.
        let tail = if dir > 0.0 {
            self.profile.tether_tension(&self.params, x, t_w, 1.0) + snag
        } else if dir < 0.0 {
            self.profile.tether_tension(&self.params, x, t_w, -1.0)
        } else {
            t_w + snag
        };
        (tail, t_w)
    }

    fn step_robot(&mut self, dt: f64, accel: f64) {
        let p = self.params.clone();
        // Forces along +x (into the pipe): drive, −G sin θ, −tether pull, −F_I sign(v).
        let g_sin = p.weight_n() * self.slope().sin();

        // The speed setpoint ramps at the acceleration limit.
        let dv = (self.target_velocity_m_s - self.ref_velocity_m_s).clamp(-accel * dt, accel * dt);
        self.ref_velocity_m_s += dv;
        if self.brake && self.target_velocity_m_s == 0.0 && self.ref_velocity_m_s == 0.0 {
            self.velocity_m_s = 0.0;
            self.wheel_speed_m_s = 0.0;
            self.drive_force_n = 0.0;
            self.tail_load_n = self.tether_forces(0.0).0;
            self.update_tension();
            return;
        }

        // Available drive force: grip of the wheels with a working motor, and motor torque.
        let forces = self.wheel_forces_n();
        let mu = self.mu_at(self.position_m);
        let grip: f64 = forces
            .iter()
            .zip(self.faults.failed_motors)
            .filter(|(_, failed)| !failed)
            .map(|(f, _)| mu * f)
            .sum();
        let working = self.faults.failed_motors.iter().filter(|f| !**f).count();
        let avail = grip.min(p.torque_limit_n(working));
        self.traction_n = avail;

        let v0 = self.velocity_m_s;
        let dir = if v0 != 0.0 { v0.signum() } else { self.ref_velocity_m_s.signum() };
        let (tail, _) = self.tether_forces(dir);
        self.tail_load_n = tail;
        // Scrub: a wheel driven at another speed than its path in a bend needs slides on the
        // wall; each slipping wheel costs its kinetic friction μ F_i times its mismatch.
        let (needed, driven) = (self.wheel_ratios_needed(), self.wheel_ratios_driven());
        let moving = v0.abs() > 1e-4 || self.ref_velocity_m_s.abs() > 1e-4;
        let mismatch: [f64; 6] = core::array::from_fn(|i| (driven[i] - needed[i]).abs());
        self.scrub = if moving { mismatch.iter().copied().fold(0.0, f64::max) } else { 0.0 };
        self.scrub_force_n =
            if moving { forces.iter().zip(mismatch).map(|(f, m)| mu * f * m.min(1.0)).sum() } else { 0.0 };
        let f_i = p.f_i_n + self.scrub_force_n;
        let wanted = p.mass_kg * (self.ref_velocity_m_s - v0) / DRIVE_TAU_S + g_sin + tail + f_i * dir;
        let force = wanted.clamp(-avail, avail);
        self.drive_force_n = force;
        let slipping = wanted.abs() > avail + 1e-9;

        let net = force - g_sin - tail;
        let mut v = if v0 == 0.0 {
            // Static: rolling resistance (and scrub) holds up to F_I either way.
            if net.abs() <= f_i { 0.0 } else { (net - f_i * net.signum()) / p.mass_kg * dt }
        } else {
            let v1 = v0 + (net - f_i * v0.signum()) / p.mass_kg * dt;
            if v1.signum() != v0.signum() { 0.0 } else { v1 }
        };
        // Standstill detection: the drive brakes the last millimetres per second.
        if self.ref_velocity_m_s == 0.0 && v.abs() < 0.002 {
            v = 0.0;
        }
        // Wheels turn at the setpoint while slipping, with the body otherwise.
        self.wheel_speed_m_s = if slipping { self.ref_velocity_m_s } else { v };

        let mut x = self.position_m + 0.5 * (v0 + v) * dt;
        // Diameter steps, frame by frame (Eq. 40 for a climb).
        self.blocked_at_m = None;
        let (s1, s2) = p.s1_s2(self.diameter_m[FRONT]);
        for (f, offset) in [(FRONT, s1), (REAR, -s2)] {
            let (from, to) = (self.position_m + offset, x + offset);
            for i in 0..self.steps.len() {
                let step = self.steps[i];
                let c = step.chainage_m;
                if !((from < c && to >= c) || (from > c && to <= c)) {
                    continue;
                }
                let forward = to > from;
                let climb = if forward { step.height_m } else { -step.height_m };
                if climb > 0.0 && !self.can_climb(f, climb, g_sin + tail + p.f_i_n) {
                    x = c - offset - if forward { 1e-6 } else { -1e-6 };
                    v = 0.0;
                    self.blocked_at_m = Some(c);
                    self.wheel_speed_m_s = self.ref_velocity_m_s;
                } else {
                    // The slider stays where it is; the compression follows the new bore.
                    self.diameter_m[f] = self.profile.diameter_at(if forward { c + 1e-6 } else { c - 1e-6 });
                    let contact = p.r_d_m * p.step_angle(climb.abs()).map(f64::sin).unwrap_or(0.5);
                    self.base[f] = (climb, (contact / v.abs().max(1e-3)).min(3.0));
                }
            }
        }
        if x < 0.0 {
            x = 0.0;
            v = v.max(0.0);
        }
        self.position_m = x;
        self.velocity_m_s = v;
        self.odometry_m += self.wheel_speed_m_s * dt;
        self.update_tension();
    }

    /// Eq. 40 for frame `f` climbing a step of `h` against the load `load`.
    fn can_climb(&self, f: usize, h: f64, load: f64) -> bool {
        let p = &self.params;
        let Ok(lambda) = p.step_angle(h) else { return false };
        let d = self.diameter_m[f];
        let dx = self.compression_m(f);
        let Ok(lk) = p.linkage(d, dx) else { return false };
        if lk.beta + lambda >= core::f64::consts::FRAC_PI_2 {
            return false;
        }
        let f_nl = (p.l1_m / p.l_m) * p.k_n_m * dx * (lk.alpha + lk.gamma).sin()
            / ((lambda + lk.beta).cos() + p.mu * (lambda + lk.beta).sin());
        let climbing = 3.0 * (p.mu * f_nl * lambda.cos() - f_nl * lambda.sin());
        let other = 3.0 * p.mu * self.normal_force_n(1 - f);
        climbing + other - load >= 0.0
    }

    fn update_tension(&mut self) {
        let (_, t_w) = self.tether_forces(0.0);
        self.winch.tension_n = t_w;
        if t_w > self.tether.tension_limit_n {
            self.winch.over_tension = true;
        }
        if self.slack_m() > self.tether.slack_limit_m {
            self.winch.kinked = true;
        }
    }

    fn step_vibration(&mut self, dt: f64) {
        let p = &self.params;
        let d = self.diameter_m[FRONT];
        let dx = self.compression_m(FRONT).max(1e-4);
        let k1 = 1.5 * p.radial_stiffness(d, dx).unwrap_or(0.0);
        let (l1, l2) = p.s1_s2(d);
        let c1 = p.c1_n_s_m;
        let mut y = [0.0; 2];
        for (f, b) in self.base.iter_mut().enumerate() {
            if b.1 > 0.0 {
                y[f] = b.0;
                b.1 -= dt;
            }
        }
        let [xc, psi, vxc, vpsi] = self.vib;
        // Spring deflections of the front and rear frames over their moving bases.
        let (df, dr) = (xc - l1 * psi - y[0], xc + l2 * psi - y[1]);
        let (vf, vr) = (vxc - l1 * vpsi, vxc + l2 * vpsi);
        let (ff, fr) = (k1 * df + c1 * vf, k1 * dr + c1 * vr);
        let axc = -(ff + fr) / p.mass_kg;
        let apsi = -(-l1 * ff + l2 * fr) / p.j_c_kg_m2;
        // Semi-implicit Euler: stable for these 4–5 Hz modes at 10 ms steps.
        let vxc = vxc + axc * dt;
        let vpsi = vpsi + apsi * dt;
        self.vib = [xc + vxc * dt, psi + vpsi * dt, vxc, vpsi];
    }
}
