//! Cleaning coverage (MODEL.md, "Cleaning coverage"): which points of wall the jet head has
//! cleaned. The arm carries `n` nozzles at radius `r_arm`; each jet cleans a ring of wall of
//! width `w` (its footprint) around the robot's chainage, with the impact pressure at the wall
//! `p_wall = p_jet · min(1, s0 / s)`, `s = D/2 − r_arm`. Each time the arm turns 1/n of a
//! revolution one sweep passes over the half-open ring `[x − w/2, x + w/2)`; it is effective
//! where the section's deposit needs no more than `p_wall`, and a point is cleaned once it has
//! had its deposit's `k_req` effective sweeps. Sweeps add up.
//!
//! Two forms side by side: the closed form of a steady advance ([`JetHead::steady_fraction`],
//! [`JetHead::v_full_m_s`]), and the discrete map ([`CoverageMap`]) fed with measured samples
//! (time, chainage, arm speed, jet pressure), cells of wall of at most 10 mm. Sans-IO: the
//! station feeds it from telemetry, the planner from the simulated mission.

use crate::profile::Profile;
use serde::{Deserialize, Serialize};

/// What is on the wall to be cleaned off.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Deposit {
    /// Loose sediment and slime (the default).
    #[default]
    Sediment,
    /// Tubercles on cast iron: hard, needing more pressure and more sweeps.
    Tubercles,
}

impl Deposit {
    /// Every deposit.
    pub const ALL: [Deposit; 2] = [Deposit::Sediment, Deposit::Tubercles];

    /// snake_case name.
    pub const fn name(self) -> &'static str {
        match self {
            Deposit::Sediment => "sediment",
            Deposit::Tubercles => "tubercles",
        }
    }

    /// From its name.
    pub fn parse(s: &str) -> Option<Deposit> {
        Deposit::ALL.into_iter().find(|d| d.name() == s)
    }
}

/// What a deposit needs to come off.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Need {
    /// The least pressure at the wall that removes it, bar.
    pub p_req_bar: f64,
    /// Effective sweeps a point of wall needs.
    pub k_req: u32,
}

/// The jet head, with MODEL.md's defaults.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct JetHead {
    /// Nozzles on the arm, at equal spacing.
    pub nozzles: u32,
    /// Radius of the nozzles from the pipe's axis, m.
    pub arm_radius_m: f64,
    /// Width of the ring of wall one jet cleans, m.
    pub footprint_m: f64,
    /// Standoff up to which the jet keeps its full pressure, m.
    pub s0_m: f64,
    /// What sediment needs.
    pub sediment: Need,
    /// What tubercles need.
    pub tubercles: Need,
}

impl Default for JetHead {
    fn default() -> JetHead {
        JetHead {
            nozzles: 2,
            arm_radius_m: 0.50,
            footprint_m: 0.060,
            s0_m: 0.10,
            sediment: Need { p_req_bar: 30.0, k_req: 1 },
            tubercles: Need { p_req_bar: 90.0, k_req: 2 },
        }
    }
}

/// A jet head that cannot be used, naming the field and its limit.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{field} = {value} is outside {limit}")]
pub struct JetHeadError {
    /// The field, as the configuration names it.
    pub field: &'static str,
    /// Its value.
    pub value: f64,
    /// What it must be.
    pub limit: &'static str,
}

impl JetHead {
    /// Check every field.
    pub fn validate(&self) -> Result<(), JetHeadError> {
        let bad = |field, value: f64, ok: bool, limit| {
            if ok { Ok(()) } else { Err(JetHeadError { field, value, limit }) }
        };
        bad("nozzles", f64::from(self.nozzles), (1..=16).contains(&self.nozzles), "1…16")?;
        bad("arm_radius_m", self.arm_radius_m, (0.05..=1.0).contains(&self.arm_radius_m), "0.05…1.0 m")?;
        bad("footprint_m", self.footprint_m, (0.005..=0.5).contains(&self.footprint_m), "0.005…0.5 m")?;
        bad("s0_m", self.s0_m, (0.01..=1.0).contains(&self.s0_m), "0.01…1.0 m")?;
        for (field, n) in [("sediment", self.sediment), ("tubercles", self.tubercles)] {
            bad(field, n.p_req_bar, (0.0..=1000.0).contains(&n.p_req_bar), "p_req_bar 0…1000 bar")?;
            bad(field, f64::from(n.k_req), (1..=100).contains(&n.k_req), "k_req 1…100")?;
        }
        Ok(())
    }

    /// What `deposit` needs.
    pub fn need(&self, deposit: Deposit) -> Need {
        match deposit {
            Deposit::Sediment => self.sediment,
            Deposit::Tubercles => self.tubercles,
        }
    }

    /// The jet's standoff from the wall in a main of inner diameter `diameter_m`, m.
    pub fn standoff_m(&self, diameter_m: f64) -> f64 {
        diameter_m / 2.0 - self.arm_radius_m
    }

    /// The impact pressure at the wall, bar, for the jet at `p_jet_bar`.
    pub fn wall_pressure_bar(&self, p_jet_bar: f64, diameter_m: f64) -> f64 {
        let s = self.standoff_m(diameter_m);
        if s <= self.s0_m { p_jet_bar.max(0.0) } else { p_jet_bar.max(0.0) * self.s0_m / s }
    }

    /// The least jet pressure that removes `deposit` in a main of `diameter_m`, bar.
    pub fn pressure_to_clean_bar(&self, deposit: Deposit, diameter_m: f64) -> f64 {
        let s = self.standoff_m(diameter_m);
        let need = self.need(deposit).p_req_bar;
        if s <= self.s0_m { need } else { need * s / self.s0_m }
    }

    /// Sweeps per metre of advance over a point's neighbourhood: `q = n ω w / v` (∞ standing).
    pub fn q(&self, v_m_s: f64, arm_rpm: f64) -> f64 {
        f64::from(self.nozzles) * (arm_rpm.max(0.0) / 60.0) * self.footprint_m / v_m_s.abs()
    }

    /// The cleaned fraction of the wall of a steady advance at `v_m_s` with the arm at
    /// `arm_rpm` and the jet at `p_jet_bar`: `clamp(q − k_req + 1, 0, 1)`, or 0 where the wall
    /// pressure does not reach the deposit's.
    pub fn steady_fraction(
        &self,
        v_m_s: f64,
        arm_rpm: f64,
        p_jet_bar: f64,
        diameter_m: f64,
        deposit: Deposit,
    ) -> f64 {
        let need = self.need(deposit);
        if p_jet_bar <= 0.0
            || arm_rpm <= 0.0
            || self.wall_pressure_bar(p_jet_bar, diameter_m) < need.p_req_bar
        {
            return 0.0;
        }
        (self.q(v_m_s, arm_rpm) - f64::from(need.k_req) + 1.0).clamp(0.0, 1.0)
    }

    /// The highest speed that cleans all of the wall with the arm at `arm_rpm`: `n ω w / k_req`,
    /// m/s (the pressure must reach the deposit as well).
    pub fn v_full_m_s(&self, arm_rpm: f64, deposit: Deposit) -> f64 {
        f64::from(self.nozzles) * (arm_rpm.max(0.0) / 60.0) * self.footprint_m
            / f64::from(self.need(deposit).k_req)
    }
}

/// A stretch of wall of one diameter and one deposit.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Span {
    /// Where it starts, m.
    pub from_m: f64,
    /// Where it ends, m.
    pub to_m: f64,
    /// Inner diameter, m.
    pub diameter_m: f64,
    /// Its deposit.
    pub deposit: Deposit,
}

/// The wall of a profile, section by section.
pub fn wall_of(profile: &Profile) -> Vec<Span> {
    profile
        .placed()
        .map(|p| Span {
            from_m: p.start_m,
            to_m: p.start_m + p.length_m,
            diameter_m: p.section.diameter_mm / 1000.0,
            deposit: p.section.deposit.unwrap_or_default(),
        })
        .collect()
}

/// One measured instant.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Sample {
    /// Time, s (any origin; increasing).
    pub t_s: f64,
    /// The robot's chainage, m.
    pub chainage_m: f64,
    /// The arm's speed, rpm.
    pub arm_rpm: f64,
    /// The jet's pressure, bar.
    pub jet_bar: f64,
}

/// The longest gap between two samples that is still swept across, s: beyond it nothing is
/// known of what happened in between, and nothing is counted (a link outage is not cleaning).
pub const MAX_GAP_S: f64 = 2.0;

/// Length of a bin of the diagnostics and of the persisted pieces, m.
pub const BIN_M: f64 = 1.0;

/// What the sweeps over one bin were like: the station says from it why a stretch was left.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct BinStat {
    /// Sweeps centred in the bin (the arm turning), jet on or off.
    pub sweeps: u32,
    /// Of those, sweeps with the jet on.
    pub jet_sweeps: u32,
    /// Of those, sweeps whose pressure at the wall reached what the deposit there needs.
    pub strong_sweeps: u32,
    /// Sum of the impact pressure at the wall over the jet's sweeps, bar (its mean: /
    /// `jet_sweeps`).
    pub wall_sum_bar: f32,
    /// The robot's travel (signed) from each jet sweep to the next one centred in the bin, m,
    /// and the time it took, s: their ratio is its speed there, in which the samples' noise
    /// does not add up.
    pub travel_m: f32,
    /// (See `travel_m`.)
    pub travel_s: f32,
    /// Sum of the arm's speed over the jet's sweeps, rpm.
    pub rpm_sum: f32,
}

impl BinStat {
    /// Add another's sweeps to these.
    fn add(&mut self, o: &BinStat) {
        self.sweeps += o.sweeps;
        self.jet_sweeps += o.jet_sweeps;
        self.strong_sweeps += o.strong_sweeps;
        self.wall_sum_bar += o.wall_sum_bar;
        self.travel_m += o.travel_m;
        self.travel_s += o.travel_s;
        self.rpm_sum += o.rpm_sum;
    }
}

/// Why a stretch of wall is not cleaned, in figures.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Cause {
    /// The robot has not been there (yet, in a run in progress).
    NotReached {
        /// The farthest it went, m (0 before it moved).
        farthest_m: f64,
    },
    /// No sweep passed over it: the arm did not turn there.
    NotSwept,
    /// The arm turned over it with the jet off.
    JetOff,
    /// The jet reached the wall below what the deposit needs (in most of its sweeps there).
    PressureTooLow {
        /// Mean pressure at the wall, bar.
        wall_bar: f64,
        /// What the deposit needs at the wall, bar.
        need_bar: f64,
        /// The jet pressure that would reach it, bar.
        jet_needed_bar: f64,
    },
    /// Swept at the speed and pressure it needs, but the clean ended (or turned) within it.
    Ended {
        /// The farthest the robot went, m.
        farthest_m: f64,
    },
    /// Swept at the speed and pressure it needs, but not all of it: the clean was broken off
    /// over it (a stop, a lost link, a restart) and went on beyond it.
    Interrupted {
        /// The farthest the robot went, m.
        farthest_m: f64,
    },
    /// Being cleaned: the robot is at it (a run in progress; said by whoever knows the run
    /// goes on).
    Underway {
        /// Where the robot is, m.
        at_m: f64,
    },
    /// Swept at the pressure it needs, but too few times: the robot went too fast for the arm.
    TooFast {
        /// Its mean speed there, m/min.
        speed_m_min: f64,
        /// The arm's mean speed there, rpm.
        arm_rpm: f64,
        /// The highest speed that cleans it all at that arm speed, m/min.
        v_full_m_min: f64,
    },
}

impl Cause {
    /// snake_case kind.
    pub fn kind(&self) -> &'static str {
        match self {
            Cause::NotReached { .. } => "not_reached",
            Cause::NotSwept => "not_swept",
            Cause::Ended { .. } => "ended",
            Cause::Interrupted { .. } => "interrupted",
            Cause::Underway { .. } => "underway",
            Cause::JetOff => "jet_off",
            Cause::PressureTooLow { .. } => "pressure_too_low",
            Cause::TooFast { .. } => "too_fast",
        }
    }

    /// In words, with the figures and what would clean it.
    pub fn words(&self, deposit: Deposit, diameter_m: f64) -> String {
        let d = deposit.name();
        let is = if deposit == Deposit::Tubercles { "are" } else { "is" };
        match *self {
            Cause::NotReached { farthest_m } => {
                format!("not reached: the robot has gone no farther than {farthest_m:.1} m")
            }
            Cause::NotSwept => "not swept: the arm did not turn over it".into(),
            Cause::Ended { farthest_m } => {
                format!("the clean ended within it (the robot went no farther than {farthest_m:.1} m)")
            }
            Cause::Interrupted { farthest_m } => format!(
                "interrupted: swept at a speed and pressure that clean it, but the clean was broken off over it (a stop, a lost link or a restart) and went on, to {farthest_m:.1} m"
            ),
            Cause::Underway { at_m } => format!("being cleaned: the run goes on, the robot at {at_m:.1} m"),
            Cause::JetOff => "jet off: the arm turned over it with the jet off".into(),
            Cause::PressureTooLow { wall_bar, need_bar, jet_needed_bar } => format!(
                "pressure too low for {d} at {:.0} mm: {wall_bar:.0} bar at the wall, it needs {need_bar:.0} bar (a jet of {jet_needed_bar:.0} bar)",
                diameter_m * 1000.0
            ),
            Cause::TooFast { speed_m_min, arm_rpm, v_full_m_min } => format!(
                "too fast for the arm: {speed_m_min:.2} m/min at {arm_rpm:.0} rpm; {d} {is} cleaned at {v_full_m_min:.2} m/min or slower"
            ),
        }
    }
}

/// A coverage map that cannot be made.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum MapError {
    /// Cells wider than MODEL.md allows.
    #[error("cell_m = {0} is outside 0.001…0.01 m")]
    Cell(f64),
    /// The wall is empty or too long.
    #[error("the wall's length {0} m is outside 0…5000 m")]
    Length(f64),
    /// The jet head's fields.
    #[error(transparent)]
    Head(#[from] JetHeadError),
}

/// The discrete map: effective sweeps per cell of wall, fed with samples.
#[derive(Debug, Clone)]
pub struct CoverageMap {
    head: JetHead,
    cell_m: f64,
    wall: Vec<Span>,
    /// Effective sweeps per cell (saturating).
    cells: Vec<u8>,
    /// Per bin of [`BIN_M`].
    stats: Vec<BinStat>,
    /// Bins changed since [`CoverageMap::take_changed`].
    changed: Vec<bool>,
    /// Fraction of a sweep the arm has turned since the last one.
    phase: f64,
    last: Option<Sample>,
    /// The last jet sweep's instant and place (none after a gap in the samples).
    last_jet: Option<(f64, f64)>,
    /// The farthest chainage fed, m (none before the first sample).
    farthest_m: Option<f64>,
}

impl CoverageMap {
    /// An uncleaned wall, in cells of `cell_m` (at most 10 mm).
    pub fn new(head: JetHead, wall: Vec<Span>, cell_m: f64) -> Result<CoverageMap, MapError> {
        head.validate()?;
        if !(0.001..=0.01).contains(&cell_m) {
            return Err(MapError::Cell(cell_m));
        }
        let length = wall.last().map_or(0.0, |s| s.to_m);
        if !(length > 0.0 && length <= 5000.0) {
            return Err(MapError::Length(length));
        }
        let n = (length / cell_m).ceil() as usize;
        let bins = (length / BIN_M).ceil() as usize;
        Ok(CoverageMap {
            head,
            cell_m,
            wall,
            cells: vec![0; n],
            stats: vec![BinStat::default(); bins],
            changed: vec![false; bins],
            phase: 0.0,
            last: None,
            last_jet: None,
            farthest_m: None,
        })
    }

    /// The farthest the robot went, m (none before the first sample).
    pub fn farthest_m(&self) -> Option<f64> {
        self.farthest_m
    }

    /// Whether the robot reached the bin `bin` (of [`BIN_M`]): its start is before the
    /// farthest chainage fed.
    pub fn reached(&self, bin: usize) -> bool {
        self.farthest_m.is_some_and(|f| (bin as f64) * BIN_M < f)
    }

    /// The cell width, m.
    pub fn cell_m(&self) -> f64 {
        self.cell_m
    }

    /// The wall's length, m.
    pub fn length_m(&self) -> f64 {
        self.wall.last().map_or(0.0, |s| s.to_m)
    }

    /// The jet head it sweeps with.
    pub fn head(&self) -> &JetHead {
        &self.head
    }

    /// The span of wall at `x`.
    pub fn span_at(&self, x: f64) -> &Span {
        let i = self.wall.partition_point(|s| s.to_m <= x).min(self.wall.len() - 1);
        &self.wall[i]
    }

    /// Feed one sample: the sweeps since the last one land where the robot was at their
    /// instant (its chainage taken as linear between the samples), with the arm's speed and the
    /// jet's pressure of the earlier sample.
    pub fn feed(&mut self, s: Sample) {
        if s.chainage_m.is_finite() {
            self.farthest_m = Some(self.farthest_m.map_or(s.chainage_m, |f| f.max(s.chainage_m)));
        }
        let Some(prev) = self.last.replace(s) else { return };
        let dt = s.t_s - prev.t_s;
        if !(dt > 0.0 && dt <= MAX_GAP_S && s.chainage_m.is_finite()) {
            self.phase = 0.0;
            self.last_jet = None;
            return;
        }
        let total = f64::from(self.head.nozzles) * prev.arm_rpm.max(0.0) / 60.0 * dt;
        if total <= 0.0 {
            return;
        }
        // The k-th sweep in this interval is `1 − phase + k` sweeps after the earlier sample.
        let mut u = 1.0 - self.phase;
        while u <= total {
            let x = prev.chainage_m + (s.chainage_m - prev.chainage_m) * (u / total);
            self.sweep(prev.t_s + dt * (u / total), x, prev.arm_rpm, prev.jet_bar);
            u += 1.0;
        }
        self.phase = (total - (u - 1.0)).clamp(0.0, 1.0);
    }

    /// One sweep of the ring `[x − w/2, x + w/2)`: every cell whose centre lies in it.
    fn sweep(&mut self, t_s: f64, x: f64, rpm: f64, jet_bar: f64) {
        let (a, b) = (x - self.head.footprint_m / 2.0, x + self.head.footprint_m / 2.0);
        let first = ((a / self.cell_m - 0.5).ceil().max(0.0)) as usize;
        let end = ((b / self.cell_m - 0.5).ceil().max(0.0) as usize).min(self.cells.len());
        for i in first..end {
            let span = *self.span_at((i as f64 + 0.5) * self.cell_m);
            let wall = self.head.wall_pressure_bar(jet_bar, span.diameter_m);
            if jet_bar > 0.0 && wall >= self.head.need(span.deposit).p_req_bar {
                self.cells[i] = self.cells[i].saturating_add(1);
            }
        }
        let bin = (x / BIN_M).floor();
        if bin < 0.0 || bin as usize >= self.stats.len() {
            return;
        }
        let bin = bin as usize;
        let span = *self.span_at(x);
        let wall = self.head.wall_pressure_bar(jet_bar, span.diameter_m);
        let strong = wall >= self.head.need(span.deposit).p_req_bar;
        let st = &mut self.stats[bin];
        st.sweeps += 1;
        if jet_bar > 0.0 {
            st.jet_sweeps += 1;
            st.strong_sweeps += u32::from(strong);
            st.wall_sum_bar += wall as f32;
            if let Some((t0, x0)) = self.last_jet {
                st.travel_m += (x - x0) as f32;
                st.travel_s += (t_s - t0) as f32;
            }
            st.rpm_sum += rpm as f32;
        }
        self.last_jet = (jet_bar > 0.0).then_some((t_s, x));
        self.changed[bin] = true;
        // A ring across a bin's edge changes the next bin's cells too.
        if let Some(c) = self.changed.get_mut(((b / BIN_M).floor().max(0.0)) as usize) {
            *c = true;
        }
        if let Some(c) = self.changed.get_mut(((a / BIN_M).floor().max(0.0)) as usize) {
            *c = true;
        }
    }

    /// Whether the cell `i` is cleaned.
    fn cleaned(&self, i: usize) -> bool {
        let span = self.span_at((i as f64 + 0.5) * self.cell_m);
        u32::from(self.cells[i]) >= self.head.need(span.deposit).k_req
    }

    /// The cleaned fraction of the wall whose cells' centres lie in `[from_m, to_m)`.
    pub fn fraction(&self, from_m: f64, to_m: f64) -> f64 {
        let first = ((from_m / self.cell_m - 0.5).ceil().max(0.0)) as usize;
        let end = ((to_m / self.cell_m - 0.5).ceil().max(0.0) as usize).min(self.cells.len());
        if end <= first {
            return 0.0;
        }
        (first..end).filter(|&i| self.cleaned(i)).count() as f64 / (end - first) as f64
    }

    /// The sweeps over bin `i` (of [`BIN_M`]).
    pub fn stat(&self, bin: usize) -> BinStat {
        self.stats.get(bin).copied().unwrap_or_default()
    }

    /// Why the bins `[from, to)` (of [`BIN_M`]) are not all cleaned, from most of their
    /// sweeps (a few at a stretch's ends, where the settings change, do not decide): not swept,
    /// the jet off, the pressure too low for the deposit, or too fast for the arm.
    pub fn cause(&self, from_bin: usize, to_bin: usize) -> Cause {
        let mut sum = BinStat::default();
        for b in from_bin..to_bin.min(self.stats.len()) {
            sum.add(&self.stats[b]);
        }
        let mid = (from_bin + to_bin) as f64 / 2.0 * BIN_M;
        let span = *self.span_at(mid);
        let need = self.head.need(span.deposit);
        let farthest_m = self.farthest_m.unwrap_or(0.0);
        if sum.sweeps == 0 && !self.reached(from_bin) {
            Cause::NotReached { farthest_m }
        } else if sum.sweeps == 0 {
            Cause::NotSwept
        } else if sum.jet_sweeps * 2 < sum.sweeps {
            Cause::JetOff
        } else if sum.strong_sweeps * 2 < sum.jet_sweeps {
            Cause::PressureTooLow {
                wall_bar: f64::from(sum.wall_sum_bar) / f64::from(sum.jet_sweeps),
                need_bar: need.p_req_bar,
                jet_needed_bar: self.head.pressure_to_clean_bar(span.deposit, span.diameter_m),
            }
        } else {
            let n = f64::from(sum.jet_sweeps);
            let rpm = f64::from(sum.rpm_sum) / n;
            let speed = if sum.travel_s > 0.0 { f64::from((sum.travel_m / sum.travel_s).abs()) } else { 0.0 };
            let v_full = self.head.v_full_m_s(rpm, span.deposit);
            // Not faster than cleans it: the clean stopped or turned within the stretch, or was
            // broken off over it and went on beyond.
            if speed <= v_full * 1.01 {
                if farthest_m > to_bin as f64 * BIN_M + BIN_M {
                    return Cause::Interrupted { farthest_m };
                }
                return Cause::Ended { farthest_m };
            }
            Cause::TooFast { speed_m_min: speed * 60.0, arm_rpm: rpm, v_full_m_min: v_full * 60.0 }
        }
    }

    /// The bins changed since last asked (their indices), and forget them.
    pub fn take_changed(&mut self) -> Vec<usize> {
        let out: Vec<usize> = (0..self.changed.len()).filter(|&i| self.changed[i]).collect();
        self.changed.iter_mut().for_each(|c| *c = false);
        out
    }

    /// A bin's piece, to persist: its cells' sweeps and its stats.
    pub fn piece(&self, bin: usize) -> Piece {
        let per = (BIN_M / self.cell_m).round() as usize;
        let cells = self.cells.iter().skip(bin * per).take(per).copied().collect();
        Piece { bin, cells, stat: self.stat(bin) }
    }

    /// Put a persisted piece back (a restart, a resumed run, a re-clean's earlier runs: sweeps
    /// add up). A piece of another cell size or beyond the wall is ignored, and said so.
    pub fn add_piece(&mut self, p: &Piece) -> bool {
        let per = (BIN_M / self.cell_m).round() as usize;
        if p.cells.len() > per || p.bin >= self.stats.len() {
            return false;
        }
        for (k, c) in p.cells.iter().enumerate() {
            if let Some(cell) = self.cells.get_mut(p.bin * per + k) {
                *cell = cell.saturating_add(*c);
            }
        }
        self.stats[p.bin].add(&p.stat);
        true
    }

    /// The robot went as far as `farthest_m` (a persisted map put back: its reach with it).
    pub fn reach(&mut self, farthest_m: f64) {
        if farthest_m.is_finite() {
            self.farthest_m = Some(self.farthest_m.map_or(farthest_m, |f| f.max(farthest_m)));
        }
    }

    /// The number of bins (of [`BIN_M`]).
    pub fn bins(&self) -> usize {
        self.stats.len()
    }

    /// Bytes it holds (cells, stats, the wall).
    pub fn memory_bytes(&self) -> usize {
        std::mem::size_of::<CoverageMap>()
            + self.cells.capacity()
            + self.stats.capacity() * std::mem::size_of::<BinStat>()
            + self.changed.capacity()
            + self.wall.capacity() * std::mem::size_of::<Span>()
    }
}

/// One bin's share of a map, as it is persisted.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Piece {
    /// Bin index (of [`BIN_M`]).
    pub bin: usize,
    /// Effective sweeps per cell.
    pub cells: Vec<u8>,
    /// Its sweeps.
    pub stat: BinStat,
}

#[cfg(test)]
mod tests;
