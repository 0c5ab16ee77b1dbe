//! What a mission's clean steps will clean, before anything moves (MODEL.md's closed form of
//! the coverage, per section of wall each step crosses): each clean step's predicted share of
//! the wall, the highest speed that cleans all of it at its arm speed, and, where the pressure
//! cannot reach the deposit at that diameter, the pressure that would; the mission's predicted
//! cleaned metres. A step that leaves gaps is allowed (it may be wanted); the answer says so.

use crate::control::mission::Step;
use domain::coverage::{JetHead, Span, wall_of};
use domain::limits::JET_BAR;
use domain::profile::Profile;
use serde::Serialize;

/// A clean step's predicted coverage.
#[derive(Debug, Clone, Serialize, utoipa::ToSchema, PartialEq)]
pub struct StepCoverage {
    /// Index of the step in the mission.
    pub step: usize,
    /// From, m.
    pub from_m: f64,
    /// To, m.
    pub to_m: f64,
    /// Predicted share of its wall cleaned, 0–1.
    pub coverage_fraction: f64,
    /// The highest speed that cleans all of it at its arm speed, m/min (the slowest of the
    /// sections it crosses; with the pressure it needs).
    pub v_full_m_min: f64,
    /// The jet pressure its deposits need at these diameters, bar (`null`: the step's is
    /// enough).
    pub jet_needed_bar: Option<f64>,
    /// In words: what it cleans, and what would clean all of it.
    pub said: String,
}

/// The coverage a mission's clean steps predict.
#[derive(Debug, Clone, Default, Serialize, utoipa::ToSchema, PartialEq)]
pub struct CoveragePlan {
    /// Per clean step.
    pub steps: Vec<StepCoverage>,
    /// Length its clean steps cover, m.
    pub planned_clean_m: f64,
    /// Of it, predicted cleaned, m.
    pub predicted_cleaned_m: f64,
}

/// The spans of `wall` inside `[a, b)`, each cut to it.
fn within(wall: &[Span], a: f64, b: f64) -> impl Iterator<Item = Span> + '_ {
    wall.iter()
        .map(move |s| Span { from_m: s.from_m.max(a), to_m: s.to_m.min(b), ..*s })
        .filter(|s| s.to_m > s.from_m)
}

/// Predict each clean step's coverage on `profile` with `head`.
pub fn plan(steps: &[Step], profile: &Profile, head: &JetHead) -> CoveragePlan {
    let wall = wall_of(profile);
    let mut out = CoveragePlan { steps: Vec::new(), planned_clean_m: 0.0, predicted_cleaned_m: 0.0 };
    for (i, s) in steps.iter().enumerate() {
        let Step::Clean { from_m, to_m, speed_m_s, arm_rpm, jet_pa } = *s else { continue };
        let bar = jet_pa / 1e5;
        let (a, b) = (from_m.min(to_m), from_m.max(to_m));
        let (mut cleaned, mut v_full, mut needed) = (0.0, f64::INFINITY, None::<f64>);
        for span in within(&wall, a, b) {
            let len = span.to_m - span.from_m;
            cleaned += len * head.steady_fraction(speed_m_s, arm_rpm, bar, span.diameter_m, span.deposit);
            v_full = v_full.min(head.v_full_m_s(arm_rpm, span.deposit));
            let need = head.pressure_to_clean_bar(span.deposit, span.diameter_m);
            if bar < need {
                needed = Some(needed.map_or(need, |n| n.max(need)));
            }
        }
        if !v_full.is_finite() {
            // A step of no length: what its start's wall would need.
            let at = wall.iter().find(|s| s.to_m > a).or(wall.last());
            v_full = at.map_or(0.0, |s| head.v_full_m_s(arm_rpm, s.deposit));
        }
        let len = b - a;
        let fraction = if len > 0.0 { cleaned / len } else { 0.0 };
        let v_full_m_min = crate::views::at(v_full * 60.0, 1e-3);
        let said = match needed {
            Some(n) if n > JET_BAR.1 => format!(
                "clean {a:.0}–{b:.0} m cleans {:.0} % of the wall: its deposit needs a jet of {n:.0} bar at this diameter, more than the robot's {:.0} bar",
                fraction * 100.0,
                JET_BAR.1
            ),
            Some(n) => format!(
                "clean {a:.0}–{b:.0} m cleans {:.0} % of the wall: {bar:.0} bar does not reach its deposit; a jet of {n:.0} bar at {v_full_m_min:.2} m/min or slower ({arm_rpm:.0} rpm) cleans all of it",
                fraction * 100.0
            ),
            None if fraction < 0.995 => format!(
                "clean {a:.0}–{b:.0} m cleans {:.0} % of the wall at {:.2} m/min; {v_full_m_min:.2} m/min or slower ({arm_rpm:.0} rpm) cleans all of it",
                fraction * 100.0,
                speed_m_s * 60.0
            ),
            None => format!("clean {a:.0}–{b:.0} m cleans all of the wall"),
        };
        out.planned_clean_m += len;
        out.predicted_cleaned_m += cleaned;
        out.steps.push(StepCoverage {
            step: i,
            from_m: a,
            to_m: b,
            coverage_fraction: crate::views::at(fraction, 1e-3),
            v_full_m_min,
            jet_needed_bar: needed.map(|n| crate::views::at(n, 0.1)),
            said,
        });
    }
    out.planned_clean_m = crate::views::at(out.planned_clean_m, 1e-3);
    out.predicted_cleaned_m = crate::views::at(out.predicted_cleaned_m, 1e-3);
    out
}

/// Gaps closer than this are cleaned as one, m.
pub const MERGE_GAPS_M: f64 = 2.0;
/// The transit speed of a re-clean's advance, m/min.
const TRANSIT_M_MIN: f64 = 5.0;
/// Its return, m/min (as the console's return).
const RETURN_M_MIN: f64 = 3.0;

/// A re-clean of `gaps` (from–to, m) on `wall`: an advance to the first at transit speed, a
/// clean step over each (gaps closer than [`MERGE_GAPS_M`] merged) with the arm at its top
/// speed, at 90 % of the speed that cleans all of it and with a pressure that reaches its
/// deposit (10 % over what it needs, at least 150 bar, within the robot's limits), then the
/// return. A gap that no pressure the robot has can clean is refused, naming it.
pub fn reclean(gaps: &[(f64, f64)], wall: &[Span], head: &JetHead) -> Result<Vec<Step>, String> {
    let mut merged: Vec<(f64, f64)> = Vec::new();
    let mut sorted = gaps.to_vec();
    sorted.sort_by(|a, b| a.0.total_cmp(&b.0));
    for (a, b) in sorted {
        match merged.last_mut() {
            Some(last) if a - last.1 < MERGE_GAPS_M => last.1 = last.1.max(b),
            _ => merged.push((a, b)),
        }
    }
    let rpm = domain::limits::ARM_RPM.1;
    let mut steps = Vec::new();
    if let Some(&(a, _)) = merged.first()
        && a > 0.0
    {
        steps.push(Step::Advance { to_m: a, speed_m_s: TRANSIT_M_MIN / 60.0 });
    }
    for (a, b) in merged {
        let (mut v, mut bar) = (f64::INFINITY, 150.0_f64);
        for span in within(wall, a, b) {
            let need = head.pressure_to_clean_bar(span.deposit, span.diameter_m);
            if need > JET_BAR.1 {
                return Err(format!(
                    "the gap {a:.1}–{b:.1} m cannot be cleaned: its {} at {:.0} mm needs a jet of {need:.0} bar, more than the robot's {:.0} bar",
                    span.deposit.name(),
                    span.diameter_m * 1000.0,
                    JET_BAR.1
                ));
            }
            bar = bar.max(((need * 1.1) / 10.0).ceil() * 10.0).min(JET_BAR.1);
            v = v.min(head.v_full_m_s(rpm, span.deposit) * 60.0 * 0.9);
        }
        let v = ((v * 10.0).floor() / 10.0).clamp(0.1, domain::limits::MAX_SPEED_M_MIN);
        steps.push(Step::Clean { from_m: a, to_m: b, speed_m_s: v / 60.0, arm_rpm: rpm, jet_pa: bar * 1e5 });
    }
    steps.push(Step::Return { speed_m_s: RETURN_M_MIN / 60.0 });
    Ok(steps)
}

#[cfg(test)]
mod tests {
    use super::*;
    use domain::coverage::Deposit;
    use domain::profile::Section;

    #[test]
    fn each_clean_step_is_predicted_in_words_with_the_speed_or_pressure_that_cleans_it() {
        let mut tub = Section::straight(30.0, 1400.0, 0.0);
        tub.deposit = Some(Deposit::Tubercles);
        let profile = Profile { name: "p".into(), sections: vec![Section::straight(30.0, 1200.0, 0.0), tub] };
        let m = |v: f64| v / 60.0;
        let steps = [
            Step::Advance { to_m: 1.0, speed_m_s: m(5.0) },
            Step::Clean { from_m: 0.0, to_m: 20.0, speed_m_s: m(3.0), arm_rpm: 20.0, jet_pa: 1.5e7 },
            Step::Clean { from_m: 30.0, to_m: 40.0, speed_m_s: m(1.0), arm_rpm: 30.0, jet_pa: 1.5e7 },
        ];
        let p = plan(&steps, &profile, &JetHead::default());
        assert_eq!(p.steps.len(), 2);
        assert_eq!((p.steps[0].step, p.steps[0].coverage_fraction, p.steps[0].v_full_m_min), (1, 0.8, 2.4));
        assert_eq!(
            p.steps[0].said,
            "clean 0–20 m cleans 80 % of the wall at 3.00 m/min; 2.40 m/min or slower (20 rpm) cleans all of it"
        );
        assert_eq!((p.steps[1].coverage_fraction, p.steps[1].jet_needed_bar), (0.0, Some(180.0)));
        assert!(
            p.steps[1].said.contains("a jet of 180 bar at 1.80 m/min or slower (30 rpm)"),
            "{}",
            p.steps[1].said
        );
        assert_eq!((p.planned_clean_m, p.predicted_cleaned_m), (30.0, 16.0));
    }

    #[test]
    fn a_reclean_cleans_each_gap_at_settings_that_clean_it_or_names_the_one_it_cannot() {
        let mut tub = Section::straight(30.0, 1400.0, 0.0);
        tub.deposit = Some(Deposit::Tubercles);
        let profile = Profile { name: "p".into(), sections: vec![Section::straight(30.0, 1200.0, 0.0), tub] };
        let wall = wall_of(&profile);
        let head = JetHead::default();
        let steps = reclean(&[(15.0, 20.0), (21.0, 25.0), (35.0, 40.0)], &wall, &head).unwrap();
        assert_eq!(steps.len(), 4, "{steps:?}");
        assert_eq!(steps[0], Step::Advance { to_m: 15.0, speed_m_s: 5.0 / 60.0 });
        let Step::Clean { from_m, to_m, speed_m_s, arm_rpm, jet_pa } = steps[1] else { panic!() };
        assert_eq!((from_m, to_m, arm_rpm, jet_pa), (15.0, 25.0, 30.0, 1.5e7), "gaps 1 m apart merged");
        assert!((speed_m_s * 60.0 - 3.2).abs() < 1e-9, "90 % of 3.6 m/min: {}", speed_m_s * 60.0);
        let Step::Clean { speed_m_s, jet_pa, .. } = steps[2] else { panic!() };
        assert_eq!(jet_pa, 2.0e7, "180 bar needed, 10 % over, within 200");
        assert!((speed_m_s * 60.0 - 1.6).abs() < 1e-9, "{}", speed_m_s * 60.0);
        for s in &steps[1..3] {
            let Step::Clean { from_m, to_m, speed_m_s, arm_rpm, jet_pa } = *s else { panic!() };
            let d = profile.diameter_at((from_m + to_m) / 2.0);
            let dep = profile.section_at((from_m + to_m) / 2.0).deposit.unwrap_or_default();
            assert_eq!(head.steady_fraction(speed_m_s, arm_rpm, jet_pa / 1e5, d, dep), 1.0, "{s:?}");
        }
        assert_eq!(steps[3], Step::Return { speed_m_s: 3.0 / 60.0 });
        let weak = JetHead { tubercles: domain::coverage::Need { p_req_bar: 110.0, k_req: 2 }, ..head };
        let e = reclean(&[(35.0, 40.0)], &wall, &weak).unwrap_err();
        assert_eq!(
            e,
            "the gap 35.0–40.0 m cannot be cleaned: its tubercles at 1400 mm needs a jet of 220 bar, more than the robot's 200 bar"
        );
    }
}
