//! `robot-stub analyze`: the engineers' calculator over [`crate::model`].

use crate::model::{Analysis, Inputs, Params};
use crate::profile::Profile;
use crate::profile::ProfileReach;
use clap::Args;
use serde::Serialize;
use std::path::PathBuf;

/// Normal forces, traction, tether load, margin and reach for one configuration.
#[derive(Args, Debug, Clone)]
pub struct AnalyzeArgs {
    /// Pipe inner diameter, mm (1200–1400).
    #[arg(long, default_value_t = 1400.0)]
    pub diameter_mm: f64,
    /// Spring compression Δx of both frames, mm (0–60).
    #[arg(long, default_value_t = 31.219)]
    pub compression_mm: f64,
    /// Roll (attitude) angle φ, degrees.
    #[arg(long, default_value_t = 0.0, allow_negative_numbers = true)]
    pub roll_deg: f64,
    /// Pipe slope θ, degrees (positive climbing).
    #[arg(long, default_value_t = 0.0, allow_negative_numbers = true)]
    pub slope_deg: f64,
    /// Tether length in the pipe L_w, m.
    #[arg(long, default_value_t = 0.0)]
    pub tether_m: f64,
    /// Wheel–wall adhesion μ (default 0.5).
    #[arg(long)]
    pub mu: Option<f64>,
    /// Height of a diameter step to check, mm.
    #[arg(long)]
    pub step_mm: Option<f64>,
    /// A pipeline profile (TOML): also reports where along it the margin reaches zero.
    #[arg(long)]
    pub profile: Option<PathBuf>,
    /// Back-tension held at the winch for the profile scan, N.
    #[arg(long, default_value_t = 50.0)]
    pub back_tension_n: f64,
    /// A bend's centreline radius, m (with `--bend-plane`): reports the six wheels' speed
    /// ratios for rolling without slip.
    #[arg(long, requires = "bend_plane")]
    pub bend_radius_m: Option<f64>,
    /// A bend's plane: left, right, crest or sag.
    #[arg(long, requires = "bend_radius_m")]
    pub bend_plane: Option<String>,
    /// Tether paid out, m: reports the robot's input voltage and the power headroom at the
    /// draw of driving the load there (with `--speed-m-min` and `--arm-rpm`).
    #[arg(long)]
    pub payout_m: Option<f64>,
    /// Drive speed for the power report, m/min.
    #[arg(long, default_value_t = 5.0)]
    pub speed_m_min: f64,
    /// Cleaning arm speed for the power report, rpm.
    #[arg(long, default_value_t = 0.0)]
    pub arm_rpm: f64,
    /// Conductor cross-section for the power report, mm² (default 6).
    #[arg(long)]
    pub conductor_mm2: Option<f64>,
    /// Print one JSON object instead of text.
    #[arg(long)]
    pub json: bool,
}

/// The JSON document.
#[derive(Serialize)]
pub struct Report {
    /// The single-point analysis.
    #[serde(flatten)]
    pub analysis: Analysis,
    /// The profile scan, if a profile was given.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub profile: Option<ProfileReport>,
    /// Wheel speed ratios v_i/v in the bend given, wheels 1–6 (front 1–3, rear 4–6).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub bend_wheel_speed_ratios: Option<[f64; 6]>,
    /// Power over the tether at the payout given.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub power: Option<PowerReport>,
}

/// Power over the tether for one payout and load (MODEL.md, "Power over the tether").
#[derive(Serialize)]
pub struct PowerReport {
    /// Tether paid out, m.
    pub payout_m: f64,
    /// Loop resistance of the two conductors, Ω.
    pub loop_resistance_ohm: f64,
    /// Drive force: the steady load at that payout on the level (F_I + T_w + tether), N.
    pub drive_force_n: f64,
    /// The robot's draw, W.
    pub power_w: f64,
    /// Its input voltage, V (`null`: the tether cannot carry that power).
    pub robot_voltage_v: Option<f64>,
    /// Input voltage above the robot's minimum, V.
    pub voltage_headroom_v: Option<f64>,
    /// The most the robot may draw there before its input falls to the minimum, W.
    pub max_power_w: f64,
    /// That less the draw, W.
    pub power_headroom_w: f64,
}

/// The profile part of the report.
#[derive(Serialize)]
pub struct ProfileReport {
    /// The profile's name.
    pub name: String,
    /// Its length, m.
    pub length_m: f64,
    /// Where the margin first reaches zero, and the smallest margin.
    #[serde(flatten)]
    pub reach: ProfileReach,
}

/// Compute the report.
pub fn report(a: &AnalyzeArgs) -> anyhow::Result<Report> {
    let mut p = Params::default();
    if let Some(mu) = a.mu {
        anyhow::ensure!(
            mu.is_finite() && (0.05..=1.5).contains(&mu),
            "--mu must be within 0.05–1.5, got {mu}"
        );
        p.mu = mu;
    }
    anyhow::ensure!(
        a.tether_m.is_finite() && a.tether_m >= 0.0,
        "--tether-m must be ≥ 0, got {}",
        a.tether_m
    );
    let inputs = Inputs {
        diameter_m: a.diameter_mm * 1e-3,
        compression_m: a.compression_mm * 1e-3,
        roll_rad: a.roll_deg.to_radians(),
        slope_rad: a.slope_deg.to_radians(),
        tether_m: a.tether_m,
        step_m: a.step_mm.map(|h| h * 1e-3),
    };
    let analysis = p.analyze(&inputs)?;
    let profile = match &a.profile {
        None => None,
        Some(path) => {
            let prof = Profile::load(path)?;
            let reach =
                p.profile_reach(&prof, inputs.compression_m, inputs.roll_rad, a.back_tension_n, 1.0)?;
            Some(ProfileReport { name: prof.name.clone(), length_m: prof.length_m(), reach })
        }
    };
    let bend_wheel_speed_ratios = match (a.bend_radius_m, &a.bend_plane) {
        (Some(r), Some(plane)) => {
            let plane = crate::profile::BendPlane::parse(plane).ok_or_else(|| {
                anyhow::anyhow!("--bend-plane must be left, right, crest or sag, got {plane:?}")
            })?;
            anyhow::ensure!(
                r.is_finite() && r >= crate::profile::BEND_RADIUS_MIN_M,
                "--bend-radius-m must be at least the robot's minimum radius {} m, got {r}",
                crate::profile::BEND_RADIUS_MIN_M
            );
            Some(crate::model::bend_wheel_speed_ratios(
                inputs.diameter_m,
                r,
                plane.centre_angle_rad(),
                inputs.roll_rad,
            ))
        }
        _ => None,
    };
    let power = match a.payout_m {
        None => None,
        Some(payout) => {
            anyhow::ensure!(payout.is_finite() && payout >= 0.0, "--payout-m must be ≥ 0, got {payout}");
            let mut pw = crate::power::PowerParams::default();
            if let Some(mm2) = a.conductor_mm2 {
                anyhow::ensure!(mm2.is_finite() && mm2 > 0.0, "--conductor-mm2 must be > 0, got {mm2}");
                pw.conductor_mm2 = mm2;
            }
            let level = Profile {
                name: "level".into(),
                sections: vec![crate::profile::Section::straight(
                    payout.max(0.1),
                    inputs.diameter_m * 1e3,
                    0.0,
                )],
            };
            let drive = level.load_at(&p, payout, a.back_tension_n);
            let r = pw.loop_ohm(payout);
            let power_w = pw.draw_w(drive, a.speed_m_min / 60.0, a.arm_rpm);
            let v = pw.robot_v(power_w, r);
            let max_power_w = pw.power_at_w(pw.min_input_v, r);
            Some(PowerReport {
                payout_m: payout,
                loop_resistance_ohm: r,
                drive_force_n: drive,
                power_w,
                robot_voltage_v: v,
                voltage_headroom_v: v.map(|v| v - pw.min_input_v),
                max_power_w,
                power_headroom_w: max_power_w - power_w,
            })
        }
    };
    Ok(Report { analysis, profile, bend_wheel_speed_ratios, power })
}

/// Text for people.
pub fn text(a: &AnalyzeArgs, r: &Report) -> String {
    let x = &r.analysis;
    let w = |f: &[f64]| f.iter().map(|v| format!("{v:8.1}")).collect::<Vec<_>>().join(" ");
    let mut s = format!(
        "pipe {:.0} mm, compression {:.3} mm, roll {:.1}°, slope {:.1}°, tether {:.0} m\n\
         arm angle β                 {:9.3} °\n\
         normal force F̄ (driving)    {:9.2} N   (at rest {:.2} N)\n\
         wheel forces front 1–3      {}  N\n\
         wheel forces rear 4–6       {}  N\n\
         traction F_T                {:9.2} N   (motor limit {:.0} N)\n\
         tether load Eq. 42          {:9.2} N\n\
         tether load, tether on slope{:9.2} N   (governs: {})\n\
         margin                      {:9.2} N\n\
         reach Eq. 42                {:9.1} m\n\
         reach, tether on slope      {:9.1} m\n\
         bounce/pitch modes          {:9.2} Hz, {:.2} Hz\n",
        a.diameter_mm,
        a.compression_mm,
        a.roll_deg,
        a.slope_deg,
        a.tether_m,
        x.beta_deg,
        x.normal_force_n,
        x.normal_force_at_rest_n,
        w(&x.wheel_forces_n[..3]),
        w(&x.wheel_forces_n[3..]),
        x.traction_n,
        x.torque_limit_n,
        x.tether_load_n,
        x.tether_load_on_slope_n,
        x.governing_load,
        x.margin_n,
        x.reach_m,
        x.reach_on_slope_m,
        x.modes_hz[0],
        x.modes_hz[1],
    );
    if let (Some(l), Some(m), Some(ok)) = (x.step_angle_deg, x.step_margin_n, x.step_passable) {
        s += &format!(
            "step angle λ                {l:9.3} °\nstep balance Eq. 40         {m:9.2} N   ({})\n",
            if ok { "passes" } else { "does NOT pass" }
        );
    }
    if let Some(b) = &r.bend_wheel_speed_ratios {
        s += &format!(
            "bend wheel speed ratios 1–6  {}\n",
            b.iter().map(|v| format!("{v:.4}")).collect::<Vec<_>>().join(" ")
        );
    }
    if let Some(p) = &r.power {
        s += &format!(
            "power at {:.0} m out           {:.0} W drawn, loop {:.3} Ω, input {}, headroom {:.0} W\n",
            p.payout_m,
            p.power_w,
            p.loop_resistance_ohm,
            p.robot_voltage_v.map_or("none (the tether cannot carry it)".into(), |v| format!("{v:.1} V")),
            p.power_headroom_w
        );
    }
    if let Some(p) = &r.profile {
        s += &format!("profile {:?}, {:.0} m: ", p.name, p.length_m);
        s += &match p.reach.stall_chainage_m {
            Some(c) => format!("margin reaches zero at {c:.1} m\n"),
            None => format!(
                "drivable to the end (smallest margin {:.0} N at {:.0} m)\n",
                p.reach.min_margin_n, p.reach.min_margin_at_m
            ),
        };
    }
    s
}
