//! The statics against MODEL.md's reference values, and the properties it states.

use proptest::prelude::*;
use robot_stub::model::*;

const DX: f64 = 0.031_219;

fn close(got: f64, want: f64, tol: f64, what: &str) {
    assert!((got - want).abs() <= tol, "{what}: got {got}, want {want} ± {tol}");
}

fn at(d: f64, dx: f64) -> Inputs {
    Inputs { diameter_m: d, compression_m: dx, roll_rad: 0.0, slope_rad: 0.0, tether_m: 0.0, step_m: None }
}

#[test]
fn reference_values_at_1400_mm() {
    let p = Params::default();
    let a = p.analyze(&at(1.4, DX)).unwrap();
    close(a.beta_deg, 43.542, 0.001, "β");
    close(a.normal_force_n, 2288.40, 0.5, "F̄");
    close(a.traction_n, 6865.19, 1.0, "F_T");
    close(p.angle_bcd().to_degrees(), 4.623, 0.001, "∠BCD");
}

#[test]
fn reference_values_at_1200_mm() {
    let p = Params::default();
    let a = p.analyze(&at(1.2, DX)).unwrap();
    close(a.beta_deg, 27.818, 0.001, "β");
    close(a.traction_n, 5328.4, 1.0, "F_T");
    let dx = p.compression_for_traction(1.2, 6865.19).unwrap().unwrap();
    close(dx * 1e3, 39.7, 0.05, "Δx for 6865 N at d = 1.2 m");
}

#[test]
fn reference_tether_load_and_reach() {
    let p = Params::default();
    close(p.tether_load(1500.0, 0.0), 3648.7, 0.1, "F_L(1500 m, level)");
    close(p.reach(6865.19, 0.0), 3321.5, 0.1, "L_w,max(level)");
    let a = p.analyze(&Inputs { tether_m: 1500.0, ..at(1.4, DX) }).unwrap();
    close(a.tether_load_n, 3648.7, 0.1, "analysis F_L");
    close(a.margin_n, 6865.19 - 3648.7, 1.0, "margin");
    close(a.reach_m, 3321.5, 0.5, "analysis reach");
    assert_eq!(a.governing_load, "eq42", "level: the two loads coincide");
}

#[test]
fn reference_step_angle() {
    let p = Params::default();
    close(p.step_angle(0.030).unwrap().to_degrees(), 36.870, 0.001, "λ(30 mm)");
    let a = p.analyze(&Inputs { step_m: Some(0.030), ..at(1.4, DX) }).unwrap();
    close(a.step_angle_deg.unwrap(), 36.870, 0.001, "analysis λ");
}

#[test]
fn reference_gravity_forces() {
    let p = Params::default();
    let a = p.analyze(&at(1.4, DX)).unwrap();
    let want = [0.0, 2648.7, 2648.7, 0.0, 1765.8, 1765.8];
    for (i, (g, w)) in a.gravity_forces_n.iter().zip(want).enumerate() {
        close(*g, w, 0.1, &format!("gravity force on wheel {}", i + 1));
    }
}

#[test]
fn reference_modes() {
    let p = Params::default();
    let m = p.modes_hz(1.4, DX).unwrap();
    close(m[0], 3.93, 0.02, "first mode");
    close(m[1], 4.88, 0.02, "second mode");
}

#[test]
fn tether_on_a_slope_governs_when_climbing() {
    let p = Params::default();
    let slope = 3.0f64.to_radians();
    let a = p.analyze(&Inputs { tether_m: 1500.0, slope_rad: slope, ..at(1.4, DX) }).unwrap();
    assert_eq!(a.governing_load, "on_slope");
    close(
        a.tether_load_on_slope_n - a.tether_load_n,
        3.0 * 1500.0 * 9.81 * slope.sin(),
        1e-6,
        "tether weight",
    );
    assert!(a.reach_on_slope_m < a.reach_m);
    // MODEL.md: a full 1600 m tether on a uniform slope limits the robot to about 3.4°.
    let limit = (1..=900)
        .map(|i| (i as f64 * 0.01).to_radians())
        .find(|&s| p.reach_on_slope(a.traction_n, s) < 1600.0)
        .unwrap();
    close(limit.to_degrees(), 3.4, 0.1, "slope limit of a 1600 m tether");
}

#[test]
fn geometry_outside_the_range_is_an_error_naming_the_limit() {
    let p = Params::default();
    for d in [1.1, 1.5, f64::NAN] {
        let e = p.analyze(&at(d, DX)).unwrap_err();
        let text = e.to_string();
        assert!(text.contains("1200") && text.contains("1400") || text.contains("finite"), "{text}");
    }
    let e = p.analyze(&at(1.3, 0.07)).unwrap_err();
    assert!(e.to_string().contains("0–60 mm"), "{e}");
    assert!(p.analyze(&Inputs { step_m: Some(0.2), ..at(1.3, DX) }).is_err());
}

proptest! {
    #[test]
    fn wall_forces_balance_the_weight_for_any_roll(roll in -3.2f64..3.2, d in 1.2f64..=1.4, dx in 0.03f64..0.06) {
        // With every wheel in contact (enough preload), each frame is in equilibrium:
        // Σ F_i sin φ_i = 0 and Σ F_i cos φ_i = −G_f.
        let p = Params::default();
        let f_bar = p.normal_force(d, dx, 0.0).unwrap();
        let (gf, gr) = p.frame_weights(d, 0.0);
        prop_assume!(f_bar > 2.0 / 3.0 * gf.max(gr));
        let f = p.wheel_forces(d, [f_bar; 2], roll, 0.0);
        let ang = wheel_angles(roll);
        for (frame, g) in [(0..3, gf), (3..6, gr)] {
            let sin: f64 = frame.clone().map(|i| f[i] * ang[i].sin()).sum();
            let cos: f64 = frame.map(|i| f[i] * ang[i].cos()).sum();
            prop_assert!(sin.abs() < 1e-6, "lateral residual {}", sin);
            prop_assert!((cos + g).abs() < 1e-6, "vertical residual {}", cos + g);
        }
    }

    #[test]
    fn traction_is_independent_of_slope_while_every_wheel_touches(
        slope in -1.5f64..1.5, roll in -3.2f64..3.2, d in 1.2f64..=1.4, dx in 0.025f64..0.06,
    ) {
        let p = Params::default();
        let base = p.analyze(&Inputs { diameter_m: d, compression_m: dx, roll_rad: roll, slope_rad: 0.0, tether_m: 0.0, step_m: None }).unwrap();
        prop_assume!(base.wheel_forces_n.iter().all(|&f| f > 0.0));
        let a = p.analyze(&Inputs { slope_rad: slope, ..Inputs { diameter_m: d, compression_m: dx, roll_rad: roll, slope_rad: 0.0, tether_m: 0.0, step_m: None } }).unwrap();
        prop_assert!((a.traction_n - base.traction_n).abs() < 1e-6);
    }

    #[test]
    fn any_input_gives_a_number_or_an_error_never_nan(
        d in 0.5f64..2.0, dx in -0.01f64..0.1, roll in -10.0f64..10.0, slope in -2.0f64..2.0,
        tether in 0.0f64..3000.0, step in prop::option::of(0.0f64..0.3),
    ) {
        let p = Params::default();
        if let Ok(a) = p.analyze(&Inputs { diameter_m: d, compression_m: dx, roll_rad: roll, slope_rad: slope, tether_m: tether, step_m: step }) {
            let json = serde_json::to_value(&a).unwrap();
            let mut nan = false;
            fn walk(v: &serde_json::Value, nan: &mut bool) {
                match v {
                    serde_json::Value::Null => *nan = true,
                    serde_json::Value::Array(a) => a.iter().for_each(|x| walk(x, nan)),
                    serde_json::Value::Object(o) => o.values().for_each(|x| walk(x, nan)),
                    _ => {}
                }
            }
            // Options that are None serialise as null too; only check the always-present keys.
            for k in ["normal_force_n", "traction_n", "tether_load_n", "margin_n", "modes_hz", "wheel_forces_n"] {
                walk(&json[k], &mut nan);
            }
            prop_assert!(!nan, "NaN in {:?}", a);
            prop_assert!(a.reach_m >= 0.0);
        }
    }
}
