//! Pipeline profiles: the shipped ones, their steps, and bad files.

use robot_stub::model::Params;
use robot_stub::profile::{Profile, ProfileError};

#[test]
fn the_level_profile_has_two_30_mm_steps() {
    let p = Profile::level();
    assert_eq!(p.length_m(), 1500.0);
    let steps = p.steps();
    assert_eq!(steps.len(), 2);
    assert_eq!(steps[0].chainage_m, 500.0);
    assert!((steps[0].height_m - 0.030).abs() < 1e-12, "climb 30 mm at 500 m");
    assert_eq!(steps[1].chainage_m, 1000.0);
    assert!((steps[1].height_m + 0.030).abs() < 1e-12, "drop 30 mm at 1000 m");
    assert!(p.sections.iter().all(|s| s.slope_deg == 0.0));
}

#[test]
fn the_climb_profile_exhausts_the_traction_only_with_the_tethers_weight() {
    let params = Params::default();
    let p = Profile::climb();
    let stall =
        params.profile_reach(&p, 0.031_219, 0.0, 50.0, 1.0).unwrap().stall_chainage_m.expect("stalls");
    assert!(stall > 800.0 && stall < p.length_m(), "{stall}");
    // Without the tether's own weight (Eq. 42 alone) the same robot would go much further.
    let x = stall;
    let weight = params.u_kg_m * params.g * (x - 800.0) * 10f64.to_radians().sin();
    let tether = p.tether_tension(&params, x, 50.0, 1.0);
    let traction = params.traction_at(&p, x, 0.031_219, 0.0).unwrap();
    let eq42_load = params.f_i_n + params.weight_n() * p.slope_at(x).sin() + tether - weight;
    assert!(traction - eq42_load > 0.3 * weight, "the weight term is what ends it");
}

#[test]
fn a_bad_profile_names_the_section_and_field() {
    let text = "name = \"x\"\n[[section]]\nlength_m = 100.0\ndiameter_mm = 1500.0\n";
    match Profile::parse(text, "x.toml") {
        Err(e @ ProfileError::Range { index: 1, field: "diameter_mm", .. }) => {
            assert!(e.to_string().contains("1200–1400 mm"), "{e}")
        }
        other => panic!("{other:?}"),
    }
    let text = "name = \"x\"\n[[section]]\nlength_m = 100.0\ndiameter_mm = 1300.0\nslope = 3\n";
    let e = Profile::parse(text, "x.toml").unwrap_err().to_string();
    assert!(e.contains("x.toml") && e.contains("slope"), "{e}");
    assert!(matches!(Profile::parse("name = \"x\"\nsection = []\n", "x"), Err(ProfileError::Empty)));
}
