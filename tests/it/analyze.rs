//! `robot-stub analyze` as an engineer runs it: the binary, its JSON, its errors.

use crate::harness::bin;
use serde_json::Value;

fn analyze(args: &[&str]) -> (i32, String, String) {
    let out = std::process::Command::new(bin("robot-stub")).arg("analyze").args(args).output().expect("runs");
    (
        out.status.code().unwrap_or(-1),
        String::from_utf8_lossy(&out.stdout).into(),
        String::from_utf8_lossy(&out.stderr).into(),
    )
}

fn json(args: &[&str]) -> Value {
    let mut all = args.to_vec();
    all.push("--json");
    let (code, out, err) = analyze(&all);
    assert_eq!(code, 0, "{err}");
    serde_json::from_str(&out).unwrap_or_else(|e| panic!("not JSON ({e}): {out}"))
}

fn close(v: &Value, want: f64, tol: f64, what: &str) {
    let got = v.as_f64().unwrap_or_else(|| panic!("{what} is not a number: {v}"));
    assert!((got - want).abs() <= tol, "{what}: got {got}, want {want} ± {tol}");
}

#[test]
fn reference_point_at_1400_mm() {
    let j = json(&["--diameter-mm", "1400", "--compression-mm", "31.219"]);
    close(&j["traction_n"], 6865.19, 1.0, "traction_n");
    close(&j["normal_force_n"], 2288.40, 0.5, "normal_force_n");
    close(&j["modes_hz"][0], 3.93, 0.02, "modes_hz[0]");
    close(&j["modes_hz"][1], 4.88, 0.02, "modes_hz[1]");
    let g = [0.0, 2648.7, 2648.7, 0.0, 1765.8, 1765.8];
    for (i, w) in g.iter().enumerate() {
        close(&j["gravity_forces_n"][i], *w, 0.1, &format!("gravity_forces_n[{i}]"));
    }
    assert_eq!(j["wheel_forces_n"].as_array().unwrap().len(), 6);
    for key in [
        "tether_load_n",
        "tether_load_on_slope_n",
        "margin_n",
        "reach_m",
        "reach_on_slope_m",
        "step_passable",
    ] {
        assert!(j.get(key).is_some(), "key {key} present");
    }
}

#[test]
fn reference_point_at_1200_mm() {
    let j = json(&["--diameter-mm", "1200", "--compression-mm", "31.219"]);
    close(&j["traction_n"], 5328.4, 1.0, "traction_n at 1200 mm");
    let j = json(&["--diameter-mm", "1200", "--compression-mm", "39.7"]);
    close(&j["traction_n"], 6865.0, 10.0, "traction_n at 1200 mm, 39.7 mm");
}

#[test]
fn reference_tether_reach_and_step() {
    let j = json(&["--tether-m", "1500", "--step-mm", "30"]);
    close(&j["tether_load_n"], 3648.7, 0.1, "tether_load_n");
    close(&j["reach_m"], 3321.5, 0.5, "reach_m");
    close(&j["margin_n"], 6865.19 - 3648.7, 1.0, "margin_n");
    close(&j["step_angle_deg"], 36.870, 0.001, "step_angle_deg");
    assert!(j["step_passable"].is_boolean());
}

#[test]
fn a_profile_reports_where_the_margin_reaches_zero() {
    let climb = concat!(env!("CARGO_MANIFEST_DIR"), "/../domain/profiles/climb.toml");
    let j = json(&["--profile", climb]);
    let stall = j["profile"]["stall_chainage_m"].as_f64().expect("the climb profile stalls");
    assert!(stall > 800.0 && stall < 1700.0, "on the climb: {stall}");
    let level = concat!(env!("CARGO_MANIFEST_DIR"), "/../domain/profiles/level.toml");
    let j = json(&["--profile", level]);
    assert!(j["profile"]["stall_chainage_m"].is_null(), "the level main is drivable: {j}");
}

#[test]
fn out_of_range_input_is_a_clear_error() {
    let (code, out, err) = analyze(&["--diameter-mm", "1500"]);
    assert_eq!(code, 2);
    assert!(out.is_empty());
    assert!(err.contains("diameter 1500.0 mm is outside the robot's range 1200–1400 mm"), "{err}");
    let (code, _, err) = analyze(&["--compression-mm", "70"]);
    assert_eq!(code, 2);
    assert!(err.contains("compression") && err.contains("0–60 mm"), "{err}");
}

#[test]
fn text_output_for_people() {
    let (code, out, _) = analyze(&["--tether-m", "1500"]);
    assert_eq!(code, 0);
    assert!(out.contains("traction F_T") && out.contains("6865.19 N"), "{out}");
    assert!(out.contains("reach Eq. 42") && out.contains("3321.5 m"), "{out}");
}

#[test]
fn bends_friction_and_power_in_the_calculator() {
    // MODEL.md: d = 1.4 m, R = 2.1 m, roll 0, right bend: [1, 1.2887, 0.7113] per frame.
    let j = json(&["--bend-radius-m", "2.1", "--bend-plane", "right"]);
    let r = j["bend_wheel_speed_ratios"].as_array().expect("six ratios");
    for (got, want) in r.iter().zip([1.0, 1.2887, 0.7113, 1.0, 1.2887, 0.7113]) {
        close(got, want, 1e-4, "bend wheel speed ratio");
    }
    let (code, _, err) = analyze(&["--bend-radius-m", "1.5", "--bend-plane", "right"]);
    assert!(code != 0 && err.contains("minimum radius"), "{err}");
    // The bends profile: the stall falls in the second bend, after the tuberculated stretch.
    let bends = concat!(env!("CARGO_MANIFEST_DIR"), "/../domain/profiles/bends.toml");
    let j = json(&["--profile", bends, "--back-tension-n", "150"]);
    let stall = j["profile"]["stall_chainage_m"].as_f64().expect("it stalls");
    let second_bend = 300.0 + 2.0 * std::f64::consts::FRAC_PI_2 + 500.0;
    assert!(stall > second_bend && stall < second_bend + 3.0 * std::f64::consts::FRAC_PI_2, "{stall}");
    // Power: MODEL.md's reference point at 1500 m out: R_loop 8.8667 Ω; headroom positive.
    let j = json(&["--payout-m", "1500", "--speed-m-min", "5", "--arm-rpm", "30"]);
    close(&j["power"]["loop_resistance_ohm"], 8.8667, 1e-4, "loop resistance");
    assert!(j["power"]["robot_voltage_v"].as_f64().unwrap() > 320.0, "{j}");
    assert!(j["power"]["power_headroom_w"].as_f64().unwrap() > 0.0, "{j}");
    // A thin conductor cannot carry it.
    let j = json(&["--payout-m", "1500", "--arm-rpm", "30", "--conductor-mm2", "0.5"]);
    assert!(
        j["power"]["robot_voltage_v"].is_null() && j["power"]["power_headroom_w"].as_f64().unwrap() < 0.0,
        "{j}"
    );
}
