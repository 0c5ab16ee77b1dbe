//! MODEL.md's reference values of the coverage section, and the discrete map against the
//! closed form.

use super::*;
use proptest::prelude::*;

fn wall(length_m: f64, diameter_m: f64, deposit: Deposit) -> Vec<Span> {
    vec![Span { from_m: 0.0, to_m: length_m, diameter_m, deposit }]
}

/// Advance at `v_m_min` from 0 to `to_m` with the arm and jet set, at 50 Hz.
fn advance(map: &mut CoverageMap, from_m: f64, to_m: f64, v_m_min: f64, rpm: f64, bar: f64, t0: f64) -> f64 {
    let v = v_m_min / 60.0;
    let dt = 0.02;
    let mut t = t0;
    let mut x = from_m;
    while x <= to_m {
        map.feed(Sample { t_s: t, chainage_m: x, arm_rpm: rpm, jet_bar: bar });
        t += dt;
        x += v * dt;
    }
    t
}

/// The discrete map's fraction over [5, 25) m of a steady advance from 0 to 30 m.
fn discrete(v_m_min: f64, rpm: f64, bar: f64, d: f64, deposit: Deposit) -> f64 {
    let mut map = CoverageMap::new(JetHead::default(), wall(40.0, d, deposit), 0.01).unwrap();
    advance(&mut map, 0.0, 30.0, v_m_min, rpm, bar, 0.0);
    map.fraction(5.0, 25.0)
}

#[test]
fn the_reference_values_of_model_md() {
    let h = JetHead::default();
    let m = |v: f64| v / 60.0;
    // 3 m/min at 20 rpm, 150 bar, sediment, 1.2 m: q = 0.8, c = 0.80, v_full = 2.4 m/min.
    assert!((h.q(m(3.0), 20.0) - 0.8).abs() < 1e-12);
    let c = h.steady_fraction(m(3.0), 20.0, 150.0, 1.2, Deposit::Sediment);
    assert!((c - 0.80).abs() < 1e-12, "{c}");
    assert!((h.v_full_m_s(20.0, Deposit::Sediment) * 60.0 - 2.4).abs() < 1e-12);
    // 5 m/min at 30 rpm: c = 0.72; v_full = 3.6 m/min.
    assert!((h.steady_fraction(m(5.0), 30.0, 150.0, 1.2, Deposit::Sediment) - 0.72).abs() < 1e-12);
    assert!((h.v_full_m_s(30.0, Deposit::Sediment) * 60.0 - 3.6).abs() < 1e-12);
    // 1.5 m/min at 30 rpm, 150 bar, tubercles: q = 2.4, c = 1.0; v_full = 1.8 m/min.
    assert!((h.q(m(1.5), 30.0) - 2.4).abs() < 1e-12);
    assert_eq!(h.steady_fraction(m(1.5), 30.0, 150.0, 1.2, Deposit::Tubercles), 1.0);
    assert!((h.v_full_m_s(30.0, Deposit::Tubercles) * 60.0 - 1.8).abs() < 1e-12);
    // A 1.4 m main, tubercles, 150 bar: 75 bar at the wall < 90: nothing at any speed; 200 bar
    // gives 100 bar and cleans at v <= 1.8 m/min (30 rpm).
    assert!((h.wall_pressure_bar(150.0, 1.4) - 75.0).abs() < 1e-12);
    for v in [0.1, 0.5, 1.0, 1.8, 5.0] {
        assert_eq!(h.steady_fraction(m(v), 30.0, 150.0, 1.4, Deposit::Tubercles), 0.0, "{v} m/min");
    }
    assert!((h.wall_pressure_bar(200.0, 1.4) - 100.0).abs() < 1e-12);
    assert!((h.steady_fraction(m(1.8), 30.0, 200.0, 1.4, Deposit::Tubercles) - 1.0).abs() < 1e-9);
    assert!(h.steady_fraction(m(1.9), 30.0, 200.0, 1.4, Deposit::Tubercles) < 1.0);
    assert!((h.pressure_to_clean_bar(Deposit::Tubercles, 1.4) - 180.0).abs() < 1e-9);
    assert!((h.pressure_to_clean_bar(Deposit::Tubercles, 1.2) - 90.0).abs() < 1e-9);
    // Standoffs: 0.10 m in a 1.2 m main, 0.20 m in a 1.4 m one.
    assert!((h.standoff_m(1.2) - 0.10).abs() < 1e-12 && (h.standoff_m(1.4) - 0.20).abs() < 1e-12);
}

#[test]
fn the_discrete_map_reproduces_the_reference_fractions_over_20_m() {
    for (v, rpm, bar, d, dep, want) in [
        (3.0, 20.0, 150.0, 1.2, Deposit::Sediment, 0.80),
        (5.0, 30.0, 150.0, 1.2, Deposit::Sediment, 0.72),
        (1.5, 30.0, 150.0, 1.2, Deposit::Tubercles, 1.0),
        (1.0, 30.0, 150.0, 1.4, Deposit::Tubercles, 0.0),
        (1.8, 30.0, 200.0, 1.4, Deposit::Tubercles, 1.0),
        (2.4, 20.0, 150.0, 1.2, Deposit::Sediment, 1.0),
    ] {
        let c = discrete(v, rpm, bar, d, dep);
        assert!(
            (c - want).abs() <= 0.01,
            "{v} m/min, {rpm} rpm, {bar} bar, {d} m, {dep:?}: {c} (want {want})"
        );
    }
}

#[test]
fn sweeps_add_up_standing_reversing_and_over_runs_and_the_jet_off_cleans_nothing() {
    let h = JetHead::default();
    // Tubercles at 3 m/min, 20 rpm: q = 0.8 < k_req = 2: nothing cleaned in one pass...
    let mut map = CoverageMap::new(h, wall(40.0, 1.2, Deposit::Tubercles), 0.01).unwrap();
    let t = advance(&mut map, 0.0, 30.0, 3.0, 20.0, 150.0, 0.0);
    assert!(map.fraction(5.0, 25.0) < 0.01, "{}", map.fraction(5.0, 25.0));
    // ...the pass back adds its sweeps: points swept once each way are cleaned.
    let mut x = 30.0;
    let mut t = t;
    while x >= 0.0 {
        map.feed(Sample { t_s: t, chainage_m: x, arm_rpm: 20.0, jet_bar: 150.0 });
        t += 0.02;
        x -= 0.05 * 0.02;
    }
    let two = map.fraction(5.0, 25.0);
    assert!(two > 0.4, "two passes add up: {two}");
    // Standing still keeps sweeping the same ring until it is clean.
    let mut still = CoverageMap::new(h, wall(10.0, 1.2, Deposit::Tubercles), 0.01).unwrap();
    for k in 0..200 {
        still.feed(Sample { t_s: f64::from(k) * 0.02, chainage_m: 5.0, arm_rpm: 20.0, jet_bar: 150.0 });
    }
    assert_eq!(still.fraction(4.975, 5.025), 1.0);
    assert_eq!(still.fraction(5.04, 6.0), 0.0);
    // The jet off: swept, nothing cleaned, and said so.
    let mut off = CoverageMap::new(h, wall(40.0, 1.2, Deposit::Sediment), 0.01).unwrap();
    advance(&mut off, 0.0, 30.0, 1.0, 20.0, 0.0, 0.0);
    assert_eq!(off.fraction(5.0, 25.0), 0.0);
    assert_eq!(off.cause(5, 25), Cause::JetOff);
    // A gap in the samples longer than MAX_GAP_S sweeps nothing across it.
    let mut gap = CoverageMap::new(h, wall(40.0, 1.2, Deposit::Sediment), 0.01).unwrap();
    gap.feed(Sample { t_s: 0.0, chainage_m: 1.0, arm_rpm: 30.0, jet_bar: 150.0 });
    gap.feed(Sample { t_s: 10.0, chainage_m: 2.0, arm_rpm: 30.0, jet_bar: 150.0 });
    assert_eq!(gap.fraction(0.0, 40.0), 0.0);
}

#[test]
fn the_causes_of_a_gap_are_said_with_their_figures() {
    let h = JetHead::default();
    let mut map = CoverageMap::new(h, wall(40.0, 1.2, Deposit::Sediment), 0.01).unwrap();
    advance(&mut map, 0.0, 30.0, 3.0, 20.0, 150.0, 0.0);
    let Cause::TooFast { speed_m_min, arm_rpm, v_full_m_min } = map.cause(5, 25) else {
        panic!("{:?}", map.cause(5, 25))
    };
    assert!(
        (speed_m_min - 3.0).abs() < 0.01
            && (arm_rpm - 20.0).abs() < 1e-3
            && (v_full_m_min - 2.4).abs() < 1e-3
    );
    let said = map.cause(5, 25).words(Deposit::Sediment, 1.2);
    assert_eq!(
        said,
        "too fast for the arm: 3.00 m/min at 20 rpm; sediment is cleaned at 2.40 m/min or slower"
    );
    let mut low = CoverageMap::new(h, wall(40.0, 1.4, Deposit::Tubercles), 0.01).unwrap();
    advance(&mut low, 0.0, 30.0, 1.0, 30.0, 150.0, 0.0);
    let cause = low.cause(5, 25);
    assert_eq!(cause.kind(), "pressure_too_low");
    let mut fast_tub = CoverageMap::new(h, wall(40.0, 1.2, Deposit::Tubercles), 0.01).unwrap();
    advance(&mut fast_tub, 0.0, 30.0, 3.0, 30.0, 150.0, 0.0);
    assert!(
        fast_tub
            .cause(5, 25)
            .words(Deposit::Tubercles, 1.2)
            .ends_with("tubercles are cleaned at 1.80 m/min or slower")
    );
    assert_eq!(
        cause.words(Deposit::Tubercles, 1.4),
        "pressure too low for tubercles at 1400 mm: 75 bar at the wall, it needs 90 bar (a jet of 180 bar)"
    );
    assert_eq!(
        CoverageMap::new(h, wall(40.0, 1.2, Deposit::Sediment), 0.01).unwrap().cause(0, 3),
        Cause::NotReached { farthest_m: 0.0 }
    );
    // Beyond where the robot went: not reached; within it at a speed that cleans: ended there.
    assert_eq!(map.cause(32, 35), Cause::NotReached { farthest_m: map.farthest_m().unwrap() });
    let mut stopped = CoverageMap::new(h, wall(40.0, 1.2, Deposit::Sediment), 0.01).unwrap();
    advance(&mut stopped, 0.0, 10.5, 2.0, 20.0, 150.0, 0.0);
    assert_eq!(stopped.cause(10, 11).kind(), "ended", "{:?}", stopped.cause(10, 11));
    assert!(stopped.cause(10, 11).words(Deposit::Sediment, 1.2).contains("no farther than 10.5 m"));
    // Broken off over it (a link lost for 3 s while the robot went on 0.4 m) and gone on
    // beyond: interrupted, not ended.
    let mut cut = CoverageMap::new(h, wall(40.0, 1.2, Deposit::Sediment), 0.01).unwrap();
    let t = advance(&mut cut, 0.0, 5.3, 2.0, 20.0, 150.0, 0.0);
    let t = advance(&mut cut, 5.7, 12.0, 2.0, 20.0, 150.0, t + 3.0);
    assert!(cut.fraction(5.0, 6.0) < 0.95, "{}", cut.fraction(5.0, 6.0));
    assert_eq!(cut.cause(5, 6), Cause::Interrupted { farthest_m: cut.farthest_m().unwrap() });
    assert!(cut.cause(5, 6).words(Deposit::Sediment, 1.2).contains("broken off"), "{t}");
    // The speed a gap names is the robot's over it, noise or none: each sample's chainage off
    // by up to ±1 mm at 3 m/min (±6 m/min sample to sample) still reads 3.00 m/min.
    let mut noisy = CoverageMap::new(h, wall(40.0, 1.2, Deposit::Sediment), 0.01).unwrap();
    let (mut t, mut i) = (0.0, 0u64);
    while t < 400.0 {
        let noise = ((i * 7919) % 21) as f64 / 10_000.0 - 0.001;
        noisy.feed(Sample { t_s: t, chainage_m: 3.0 / 60.0 * t + noise, arm_rpm: 20.0, jet_bar: 150.0 });
        t += 0.02;
        i += 1;
    }
    match noisy.cause(5, 15) {
        Cause::TooFast { speed_m_min, .. } => assert!((speed_m_min - 3.0).abs() < 0.02, "{speed_m_min}"),
        other => panic!("{other:?}"),
    }
    // The arm turning with the jet off over a stretch it reached: not swept by the jet.
    let mut arm_off = CoverageMap::new(h, wall(40.0, 1.2, Deposit::Sediment), 0.01).unwrap();
    advance(&mut arm_off, 0.0, 10.0, 2.0, 0.0, 150.0, 0.0);
    assert_eq!(arm_off.cause(2, 8), Cause::NotSwept);
}

#[test]
fn pieces_put_back_give_the_same_map_and_a_1500_m_map_fits_in_1_mb() {
    let h = JetHead::default();
    let mut map = CoverageMap::new(h, wall(1500.0, 1.2, Deposit::Sediment), 0.01).unwrap();
    assert!(map.memory_bytes() < 1_000_000, "{} bytes", map.memory_bytes());
    advance(&mut map, 10.0, 14.0, 3.0, 20.0, 150.0, 0.0);
    let changed = map.take_changed();
    assert!(changed.contains(&10) && changed.contains(&13) && !changed.contains(&20), "{changed:?}");
    assert!(map.take_changed().is_empty());
    let mut again = CoverageMap::new(h, wall(1500.0, 1.2, Deposit::Sediment), 0.01).unwrap();
    for b in changed {
        assert!(again.add_piece(&map.piece(b)));
    }
    assert_eq!(again.fraction(10.0, 14.0), map.fraction(10.0, 14.0));
    assert_eq!(again.cause(11, 13), map.cause(11, 13));
    assert!(again.fraction(10.5, 13.5) > 0.75);
}

#[test]
fn bad_maps_and_heads_are_refused_naming_the_field() {
    let h = JetHead::default();
    assert_eq!(
        CoverageMap::new(h, wall(10.0, 1.2, Deposit::Sediment), 0.02).unwrap_err(),
        MapError::Cell(0.02)
    );
    let e =
        CoverageMap::new(JetHead { nozzles: 0, ..h }, wall(10.0, 1.2, Deposit::Sediment), 0.01).unwrap_err();
    assert_eq!(e.to_string(), "nozzles = 0 is outside 1…16");
    assert_eq!(Deposit::parse("tubercles"), Some(Deposit::Tubercles));
    assert_eq!(Deposit::parse("rust"), None);
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(48))]
    /// For any speed, arm speed, pressure, deposit and diameter within the robot's limits, the
    /// discrete map over 20 m agrees with the closed form to ±0.01.
    #[test]
    fn the_discrete_map_agrees_with_the_closed_form(
        v in 0.5f64..5.0,
        rpm in 10.0f64..30.0,
        bar in 0.0f64..200.0,
        tubercles in any::<bool>(),
        d in 1.2f64..1.4,
    ) {
        let dep = if tubercles { Deposit::Tubercles } else { Deposit::Sediment };
        let want = JetHead::default().steady_fraction(v / 60.0, rpm, bar, d, dep);
        let got = discrete(v, rpm, bar, d, dep);
        prop_assert!((got - want).abs() <= 0.01, "{} m/min {} rpm {} bar {} m {:?}: {} vs {}", v, rpm, bar, d, dep, got, want);
    }
}
