//! A run's cleaning coverage as the API serves it (`GET /runs/{id}/coverage`): by metre over
//! what the mission planned to clean and what the robot swept, the planned and cleaned
//! lengths, and the gaps, each with what left it in words.

use super::at;
use domain::coverage::{BIN_M, CoverageMap};
use serde::Serialize;
use utoipa::ToSchema;

/// Cells of the map, m (MODEL.md: at most 10 mm).
pub const CELL_M: f64 = 0.01;

/// The stretches a mission's clean steps plan to clean.
pub fn planned(steps: &[crate::control::mission::Step]) -> Vec<(f64, f64)> {
    use crate::control::mission::Step;
    steps
        .iter()
        .filter_map(|s| match *s {
            Step::Clean { from_m, to_m, .. } => Some((from_m.min(to_m), from_m.max(to_m))),
            _ => None,
        })
        .collect()
}

/// A bin's share under which a planned stretch is a gap.
pub const GAP_BELOW: f64 = 0.95;

/// One metre of wall.
#[derive(Debug, Clone, Serialize, ToSchema, schemars::JsonSchema, PartialEq)]
pub struct CoverageBin {
    /// From, m.
    pub from_m: f64,
    /// To, m.
    pub to_m: f64,
    /// Share of its wall cleaned, 0–1 (of its planned part, when it is planned).
    pub cleaned_fraction: f64,
    /// Whether the mission plans to clean it.
    pub planned: bool,
    /// Whether the robot has been there (false ahead of it in a run in progress, and beyond
    /// where a run ended).
    pub reached: bool,
}

/// A planned stretch left (partly) uncleaned: its metres each under 0.95 cleaned, within one
/// section of wall (one deposit, one diameter), either all reached by the robot or none.
#[derive(Debug, Serialize, ToSchema, PartialEq)]
pub struct CoverageGap {
    /// From, m.
    pub from_m: f64,
    /// To, m.
    pub to_m: f64,
    /// Share of its wall cleaned, 0–1.
    pub cleaned_fraction: f64,
    /// What left it: `not_reached`, `not_swept`, `jet_off`, `pressure_too_low`, `too_fast`,
    /// `ended` (the clean stopped within it), `interrupted` (broken off over it, and went on) or
    /// `underway` (the robot is there, in a run in progress).
    pub cause: &'static str,
    /// The same in words, with the figures and what would clean it.
    pub why: String,
    /// Its deposit: `sediment` or `tubercles`.
    pub deposit: &'static str,
}

/// A run's coverage.
#[derive(Debug, Serialize, ToSchema)]
pub struct CoverageJson {
    /// Width of a cell of the map, m.
    pub cell_m: f64,
    /// Width of a bin here, m.
    pub bin_m: f64,
    /// By metre: what was planned and what was swept.
    pub bins: Vec<CoverageBin>,
    /// Length the mission plans to clean, m.
    pub planned_m: f64,
    /// Of it, cleaned, m.
    pub cleaned_m: f64,
    /// The planned stretches left, by chainage.
    pub gaps: Vec<CoverageGap>,
}

/// The coverage of the run in progress as it changes, once a second: the WebSocket's
/// `coverage` message and the recording's `/coverage` channel (plot `cleaned_m`, or a metre's
/// `cleaned_fraction`, in Foxglove).
#[derive(Debug, Clone, Serialize, ToSchema, schemars::JsonSchema, PartialEq)]
pub struct CoverageNews {
    /// The run.
    #[schemars(with = "i64")]
    pub run_id: crate::ids::RunId,
    /// The robot's chainage, m.
    pub chainage_m: f64,
    /// The farthest it has gone in the run, m.
    pub farthest_m: f64,
    /// Length the mission plans to clean, m.
    pub planned_m: f64,
    /// Of it, cleaned so far, m.
    pub cleaned_m: f64,
    /// The metres whose coverage changed since the last message.
    pub bins: Vec<CoverageBin>,
}

/// The part of `[a, b)` that `planned` (stretches, any order) covers, as stretches.
fn planned_in(planned: &[(f64, f64)], a: f64, b: f64) -> Vec<(f64, f64)> {
    let mut out: Vec<(f64, f64)> =
        planned.iter().map(|&(x, y)| (x.min(y).max(a), x.max(y).min(b))).filter(|(x, y)| y > x).collect();
    out.sort_by(|p, q| p.0.total_cmp(&q.0));
    let mut merged: Vec<(f64, f64)> = Vec::new();
    for (x, y) in out {
        match merged.last_mut() {
            Some(last) if x <= last.1 => last.1 = last.1.max(y),
            _ => merged.push((x, y)),
        }
    }
    merged
}

/// The cleaned length of the stretches, m.
fn cleaned_of(map: &CoverageMap, parts: &[(f64, f64)]) -> f64 {
    parts.iter().map(|&(x, y)| map.fraction(x, y) * (y - x)).sum()
}

/// A planned bin: its index, its planned parts, its cleaned share.
type PlannedBin = (usize, Vec<(f64, f64)>, f64);

/// A metre as [`bin_of`] gives it: the bin, its planned parts, its planned length and the
/// cleaned length of those, m.
pub type BinOf = (CoverageBin, Vec<(f64, f64)>, f64, f64);

/// Metre `k` of `map` against the `planned` stretches (none if it is neither planned nor
/// swept).
pub fn bin_of(map: &CoverageMap, planned: &[(f64, f64)], k: usize) -> Option<BinOf> {
    let length = map.length_m();
    let (a, b) = (k as f64 * BIN_M, ((k + 1) as f64 * BIN_M).min(length));
    let parts = planned_in(planned, a, b);
    let planned_len: f64 = parts.iter().map(|(x, y)| y - x).sum();
    if planned_len > 0.0 {
        let cleaned = cleaned_of(map, &parts);
        let bin = CoverageBin {
            from_m: a,
            to_m: b,
            cleaned_fraction: at(cleaned / planned_len, 1e-3),
            planned: true,
            reached: map.reached(k),
        };
        Some((bin, parts, planned_len, cleaned))
    } else if map.stat(k).sweeps > 0 {
        let bin = CoverageBin {
            from_m: a,
            to_m: b,
            cleaned_fraction: at(map.fraction(a, b), 1e-3),
            planned: false,
            reached: true,
        };
        Some((bin, parts, 0.0, 0.0))
    } else {
        None
    }
}

/// The coverage of `map` against the `planned` stretches (the mission's clean steps);
/// `underway`: its run goes on (the stretch at the robot is being cleaned, not left).
pub fn coverage(map: &CoverageMap, planned: &[(f64, f64)], underway: bool) -> CoverageJson {
    let n = map.bins();
    let mut bins = Vec::new();
    // Planned bins, with their planned parts, in order: the gaps are runs of them.
    let mut runs: Vec<PlannedBin> = Vec::new();
    let (mut planned_m, mut cleaned_m) = (0.0, 0.0);
    for k in 0..n {
        let Some((bin, parts, planned_len, cleaned)) = bin_of(map, planned, k) else { continue };
        if planned_len > 0.0 {
            planned_m += planned_len;
            cleaned_m += cleaned;
            runs.push((k, parts, cleaned / planned_len));
        }
        bins.push(bin);
    }
    let mut gaps = Vec::new();
    let mut i = 0;
    while i < runs.len() {
        if runs[i].2 >= GAP_BELOW {
            i += 1;
            continue;
        }
        // Within one section of wall: a gap has one deposit and one diameter, so one cause.
        let section = |r: &PlannedBin| *map.span_at((r.0 as f64 + 0.5) * BIN_M);
        let mut j = i;
        while j + 1 < runs.len()
            && runs[j + 1].0 == runs[j].0 + 1
            && runs[j + 1].2 < GAP_BELOW
            && section(&runs[j + 1]) == section(&runs[i])
            && map.reached(runs[j + 1].0) == map.reached(runs[i].0)
        {
            j += 1;
        }
        let parts: Vec<(f64, f64)> = runs[i..=j].iter().flat_map(|r| r.1.iter().copied()).collect();
        let (from, to) = (parts[0].0, parts[parts.len() - 1].1);
        let len: f64 = parts.iter().map(|(x, y)| y - x).sum();
        let span = *map.span_at((from + to) / 2.0);
        let mut cause = map.cause(runs[i].0, runs[j].0 + 1);
        let robot_m = map.farthest_m().unwrap_or(0.0);
        if underway && (from..=to + BIN_M).contains(&robot_m) {
            cause = domain::coverage::Cause::Underway { at_m: robot_m };
        }
        gaps.push(CoverageGap {
            from_m: at(from, 1e-3),
            to_m: at(to, 1e-3),
            cleaned_fraction: at(cleaned_of(map, &parts) / len, 1e-3),
            cause: cause.kind(),
            why: cause.words(span.deposit, span.diameter_m),
            deposit: span.deposit.name(),
        });
        i = j + 1;
    }
    CoverageJson {
        cell_m: map.cell_m(),
        bin_m: BIN_M,
        bins,
        planned_m: at(planned_m, 1e-3),
        cleaned_m: at(cleaned_m, 1e-3),
        gaps,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use domain::coverage::{Deposit, JetHead, Sample, Span};

    #[test]
    fn gaps_are_the_planned_metres_under_095_with_their_cause() {
        let wall = vec![
            Span { from_m: 0.0, to_m: 20.0, diameter_m: 1.2, deposit: Deposit::Sediment },
            Span { from_m: 20.0, to_m: 40.0, diameter_m: 1.4, deposit: Deposit::Tubercles },
        ];
        let mut map = CoverageMap::new(JetHead::default(), wall, 0.01).unwrap();
        // 0–10 m at 2 m/min (all of it), 10–20 m at 3 m/min (80 %), 20–30 m at 1 m/min but
        // 150 bar in a 1.4 m tuberculated main (nothing).
        let (mut t, mut x) = (0.0, 0.0);
        while x < 30.0 {
            let v = if x < 10.0 {
                2.0
            } else if x < 20.0 {
                3.0
            } else {
                1.0
            };
            map.feed(Sample { t_s: t, chainage_m: x, arm_rpm: 20.0, jet_bar: 150.0 });
            t += 0.02;
            x += v / 60.0 * 0.02;
        }
        let c = coverage(&map, &[(0.0, 30.0)], false);
        assert_eq!(c.planned_m, 30.0);
        assert!((c.cleaned_m - 18.0).abs() < 0.3, "{}", c.cleaned_m);
        assert_eq!(c.gaps.len(), 2, "{:?}", c.gaps);
        assert_eq!(
            (c.gaps[0].from_m, c.gaps[0].to_m, c.gaps[0].cause),
            (10.0, 20.0, "too_fast"),
            "{:?}",
            c.gaps
        );
        assert!((c.gaps[0].cleaned_fraction - 0.8).abs() < 0.02, "{:?}", c.gaps[0]);
        assert_eq!((c.gaps[1].from_m, c.gaps[1].to_m, c.gaps[1].cause), (20.0, 30.0, "pressure_too_low"));
        assert!(c.gaps[1].why.contains("a jet of 180 bar"), "{}", c.gaps[1].why);
        assert_eq!(c.bins.len(), 30);
        assert!(c.bins.iter().all(|b| b.planned));
    }
}
