//! The tether's tension along the path (MODEL.md, "Bends, dirty pipe and power over the
//! tether"): the reference values, the straight-pipe sum it must give back, the closed form of
//! a horizontal bend, and the profile rules for bends.

use domain::model::{Params, bend_wheel_speed_ratios};
use domain::profile::{BendPlane, Profile, ProfileError, Section};
use proptest::prelude::*;

fn profile(sections: Vec<Section>) -> Profile {
    let p = Profile { name: "t".into(), sections };
    p.validate(&Params::default()).expect("valid");
    p
}

#[test]
fn model_md_bend_reference_values() {
    let params = Params::default();
    let p = profile(vec![
        Section::straight(600.0, 1400.0, 0.0),
        Section::bend(90.0, 2.1, BendPlane::Right, 1400.0),
    ]);
    let entering = p.tether_tension(&params, 600.0, 50.0, 1.0);
    let leaving = p.tether_tension(&params, p.length_m(), 50.0, 1.0);
    assert!((entering - 1109.48).abs() < 0.01, "entering {entering}");
    assert!((leaving - 1219.29).abs() < 0.01, "leaving {leaving}");
    // IEEE 1185's closed form for a horizontal bend (used on the level; RK4 on a slope, which
    // a bend on a 0.001° slope checks against it).
    let (mu_phi, wr) = (params.mu1 * std::f64::consts::FRAC_PI_2, params.u_kg_m * params.g * 2.1);
    let closed = entering * mu_phi.cosh() + (entering * entering + wr * wr).sqrt() * mu_phi.sinh();
    assert!((leaving - closed).abs() < 1e-6, "{leaving} against the closed form {closed}");
    let sloped = profile(vec![
        Section::straight(600.0, 1400.0, 0.001),
        Section::bend(90.0, 2.1, BendPlane::Right, 1400.0),
    ]);
    let rk = sloped.tether_tension(&params, sloped.length_m(), 50.0, 1.0);
    let rise = params.u_kg_m * params.g * 600.0 * 0.001f64.to_radians().sin();
    assert!((rk - closed - rise).abs() < 0.05, "RK4 {rk} against the closed form {closed} + {rise}");
    let r = bend_wheel_speed_ratios(1.4, 2.1, BendPlane::Right.centre_angle_rad(), 0.0);
    for (got, want) in r.iter().zip([1.0, 1.2887, 0.7113, 1.0, 1.2887, 0.7113]) {
        assert!((got - want).abs() < 1e-4, "{r:?}");
    }
}

#[test]
fn a_tuberculated_stretch_and_a_retrieval() {
    let params = Params::default();
    let mut dirty = Section::straight(100.0, 1400.0, 0.0);
    dirty.tether_mu = Some(0.3);
    let p = profile(vec![Section::straight(100.0, 1400.0, 0.0), dirty]);
    let w = params.u_kg_m * params.g;
    let t = p.tether_tension(&params, 200.0, 150.0, 1.0);
    assert!((t - (150.0 + w * 100.0 * (0.06 + 0.3))).abs() < 1e-9, "{t}");
    // Hauled back, the friction takes away from the winch's pull, never below zero.
    let back = p.tether_tension(&params, 200.0, 1500.0, -1.0);
    assert!((back - (1500.0 - w * 100.0 * 0.36)).abs() < 1e-9, "{back}");
    assert_eq!(p.tether_tension(&params, 200.0, 10.0, -1.0), 0.0);
}

#[test]
fn vertical_bends_change_the_slope_and_the_next_straight_must_match() {
    let params = Params::default();
    let p = profile(vec![
        Section::straight(50.0, 1400.0, 0.0),
        Section::bend(10.0, 20.0, BendPlane::Sag, 1400.0),
        Section::straight(50.0, 1400.0, 10.0),
        Section::bend(10.0, 20.0, BendPlane::Crest, 1400.0),
        Section::straight(50.0, 1400.0, 0.0),
    ]);
    let mid = 50.0 + 20.0 * 5f64.to_radians();
    assert!((p.slope_at(mid).to_degrees() - 5.0).abs() < 1e-9);
    assert!((p.slope_at(100.0).to_degrees() - 10.0).abs() < 1e-9);
    let bad = Profile {
        name: "t".into(),
        sections: vec![
            Section::straight(50.0, 1400.0, 0.0),
            Section::bend(10.0, 20.0, BendPlane::Sag, 1400.0),
            Section::straight(50.0, 1400.0, 0.0),
        ],
    };
    match bad.validate(&params) {
        Err(e @ ProfileError::Section { index: 3, .. }) => assert!(e.to_string().contains("sag"), "{e}"),
        other => panic!("{other:?}"),
    }
    let tight = Profile {
        name: "t".into(),
        sections: vec![
            Section::straight(50.0, 1400.0, 0.0),
            Section::bend(90.0, 1.5, BendPlane::Left, 1400.0),
        ],
    };
    match tight.validate(&params) {
        Err(e @ ProfileError::Range { index: 2, field: "bend_radius_m", .. }) => {
            assert!(e.to_string().contains("minimum radius"), "{e}")
        }
        other => panic!("{other:?}"),
    }
}

#[test]
fn the_toml_spells_bends_as_model_md_does() {
    let text = r#"
name = "two bends"
[[section]]
length_m = 300.0
diameter_mm = 1400.0
[[section]]
bend_deg = 90.0
bend_radius_m = 2.1
bend_plane = "right"
diameter_mm = 1400.0
[[section]]
length_m = 200.0
diameter_mm = 1400.0
tether_mu = 0.3
"#;
    let p = Profile::parse(text, "t.toml").unwrap();
    assert!((p.length_m() - (500.0 + 2.1 * std::f64::consts::FRAC_PI_2)).abs() < 1e-9);
    assert_eq!(p.bends().len(), 1);
    let e = Profile::parse(&text.replace("\"right\"", "\"up\""), "t.toml").unwrap_err().to_string();
    assert!(e.contains("bend_plane") || e.contains("unknown variant"), "{e}");
}

proptest! {
    /// On any straight profile the integrated tension is the sum formula used before bends:
    /// T_w + Σ μ1 u g ΔL cos θ + u g Δz.
    #[test]
    fn straight_pipe_tension_is_the_sum_formula(
        sections in prop::collection::vec((1.0f64..400.0, -30.0f64..30.0, prop::option::of(0.0f64..0.5)), 1..8),
        t_w in 0.0f64..2000.0,
        frac in 0.0f64..1.0,
    ) {
        let params = Params::default();
        let p = profile(sections.iter().map(|&(l, s, mu)| Section { tether_mu: mu, ..Section::straight(l, 1400.0, s) }).collect());
        let x = frac * p.length_m();
        let (mut sum, mut start) = (t_w, 0.0);
        for &(l, s, mu) in &sections {
            let dl = (x - start).clamp(0.0, l);
            let th = s.to_radians();
            sum += mu.unwrap_or(params.mu1) * params.u_kg_m * params.g * dl * th.cos() + params.u_kg_m * params.g * dl * th.sin();
            start += l;
            // (A steep enough descent can take the tension to zero; the sum has no floor.)
            sum = sum.max(0.0);
        }
        let t = p.tether_tension(&params, x, t_w, 1.0);
        prop_assert!((t - sum).abs() < 1e-6 * (1.0 + sum), "integrated {} against the sum {}", t, sum);
    }
}
