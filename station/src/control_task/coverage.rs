//! The run's cleaning coverage, live (MODEL.md, "Cleaning coverage"): the control task feeds
//! the run's map from every telemetry sample, and once a second hands on the metres that
//! changed: to the store (what a restart keeps, so a `kill -9` loses at most that second), to
//! the recording's `/coverage` channel and to the WebSocket.

use super::alarm_log::Recent;
use crate::control::mission::Step;
use crate::ids::RunId;
use crate::store::CoverageRow;
use crate::views::coverage::{CELL_M, CoverageNews, bin_of, planned};
use domain::coverage::{BIN_M, CoverageMap, JetHead, Sample, wall_of};
use domain::profile::Profile;

/// How often the changed metres are handed on, s of the station's clock.
pub(super) const EVERY_S: f64 = 1.0;

/// The latest seconds of news (a WebSocket client that falls further behind re-reads
/// `GET /runs/{id}/coverage`).
pub type CoverageFeed = Recent<CoverageNews, 30>;

/// The map of the run in progress.
pub(super) struct Live {
    /// Its run.
    pub(super) run: RunId,
    /// This map's segment of the run's rows (the station clock's ms when it began).
    segment: i64,
    map: CoverageMap,
    planned: Vec<(f64, f64)>,
    /// Per metre: its planned length and the cleaned length of that, as last handed on, m.
    told: Vec<(f64, f64)>,
    /// Per metre: its share and reach as last sent (none: never sent).
    shown: Vec<Option<(f64, bool)>>,
    /// The robot's reach as last handed on, m.
    told_farthest_m: f64,
    planned_m: f64,
    cleaned_m: f64,
    chainage_m: f64,
    /// When the changes were last handed on (station clock, s).
    pub(super) last_s: f64,
}

impl Live {
    /// The map of run `run` on `profile`, for `steps`, with what earlier maps of the run
    /// stored (a restart into it); none if the wall cannot be mapped (said in the log).
    pub(super) fn new(
        run: RunId,
        segment: i64,
        head: JetHead,
        profile: &Profile,
        steps: &[Step],
        earlier: &[CoverageRow],
    ) -> Option<Live> {
        let mut map = CoverageMap::new(head, wall_of(profile), CELL_M)
            .map_err(|e| tracing::warn!("run {run}: no coverage map: {e}"))
            .ok()?;
        CoverageRow::restore(&mut map, earlier);
        let planned = planned(steps);
        let mut told = vec![(0.0, 0.0); map.bins()];
        for (k, t) in told.iter_mut().enumerate() {
            if let Some((_, _, p, c)) = bin_of(&map, &planned, k) {
                *t = (p, c);
            }
        }
        let planned_m = told.iter().map(|t| t.0).sum();
        let cleaned_m = told.iter().map(|t| t.1).sum();
        // Restored metres are this map's from the start: written again as they change.
        map.take_changed();
        let told_farthest_m = map.farthest_m().unwrap_or(0.0);
        Some(Live {
            run,
            segment,
            map,
            planned,
            shown: vec![None; told.len()],
            told_farthest_m,
            told,
            planned_m,
            cleaned_m,
            chainage_m: 0.0,
            last_s: f64::NEG_INFINITY,
        })
    }

    /// One telemetry sample: the robot at `chainage_m`, the arm and the jet as measured.
    pub(super) fn feed(&mut self, t_s: f64, chainage_m: f64, arm_rpm: f64, jet_bar: f64) {
        self.chainage_m = chainage_m;
        self.map.feed(Sample { t_s, chainage_m, arm_rpm, jet_bar });
    }

    /// The metres changed since last asked: the rows to store (those whose sweeps changed),
    /// and the news, every time (the metres whose share or reach changed; none if none did).
    pub(super) fn take(&mut self, at_ms: i64) -> (Vec<CoverageRow>, CoverageNews) {
        let changed = self.map.take_changed();
        let farthest_m = self.map.farthest_m().unwrap_or(0.0);
        let rows: Vec<CoverageRow> = changed
            .iter()
            .map(|&k| CoverageRow::of(self.run, self.segment, &self.map.piece(k), farthest_m, at_ms))
            .collect();
        // Besides the metres swept, those the robot passed since the last time (their reach).
        let passed = ((self.told_farthest_m / BIN_M).floor().max(0.0) as usize).saturating_sub(1)
            ..((farthest_m / BIN_M).floor().max(0.0) as usize + 1).min(self.map.bins());
        let mut candidates: std::collections::BTreeSet<usize> = changed.into_iter().collect();
        candidates.extend(passed);
        self.told_farthest_m = farthest_m;
        let mut bins = Vec::new();
        for k in candidates {
            let Some((bin, _, p, c)) = bin_of(&self.map, &self.planned, k) else { continue };
            let (p0, c0) = std::mem::replace(&mut self.told[k], (p, c));
            self.planned_m += p - p0;
            self.cleaned_m += c - c0;
            let shown = Some((bin.cleaned_fraction, bin.reached));
            if self.shown[k] != shown {
                self.shown[k] = shown;
                bins.push(bin);
            }
        }
        let news = CoverageNews {
            run_id: self.run,
            chainage_m: crate::views::at(self.chainage_m, 1e-3),
            farthest_m: crate::views::at(farthest_m, 1e-3),
            planned_m: crate::views::at(self.planned_m, 1e-3),
            cleaned_m: crate::views::at(self.cleaned_m, 1e-3),
            bins,
        };
        (rows, news)
    }
}
