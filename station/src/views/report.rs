//! A run's report as data: its cleaning passes from the 1 Hz history (the report page, its
//! CSV and the API give the same ones), and the CSV of passes and observations.

use super::ObservationJson;
use super::job::JobJson;
use serde::Serialize;

/// One second of a run as the passes are found from it (the 1 Hz history's columns).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Second {
    /// When, UNIX ms.
    pub at_ms: i64,
    /// Chainage, m.
    pub chainage_m: f64,
    /// Speed, m/min.
    pub speed_m_min: f64,
    /// Arm speed, rpm (none: not recorded).
    pub arm_rpm: Option<f64>,
    /// Jet pressure, bar (none: not recorded).
    pub jet_pressure_bar: Option<f64>,
}

/// A stretch the robot cleaned in one direction: the arm turning and the jet open, from one
/// chainage to another.
#[derive(Debug, Clone, PartialEq, Serialize, utoipa::ToSchema)]
pub struct PassJson {
    /// Where it began, m.
    pub from_m: f64,
    /// Where it ended, m.
    pub to_m: f64,
    /// `out` (into the main) or `back` (towards the entrance); `in_place` for a clean that did
    /// not move.
    pub direction: &'static str,
    /// Mean speed along the main while cleaning, m/min.
    pub speed_m_min: f64,
    /// Mean arm speed, rpm.
    pub arm_rpm: f64,
    /// Mean jet pressure, bar.
    pub jet_bar: f64,
    /// When it began, UNIX ms.
    pub started_at_ms: i64,
    /// When it ended, UNIX ms.
    pub ended_at_ms: i64,
}

/// The arm is turning and the jet open in this second (the thresholds the console uses).
fn cleaning(h: &Second) -> bool {
    h.arm_rpm.unwrap_or(0.0) > 1.0 && h.jet_pressure_bar.unwrap_or(0.0) > 1.0
}

/// The direction of a move of `dx` m (a centimetre either way is standing).
fn direction(dx: f64) -> &'static str {
    if dx > 0.01 {
        "out"
    } else if dx < -0.01 {
        "back"
    } else {
        "in_place"
    }
}

/// The passes of a run, in time order: a pass ends where cleaning stops, the robot turns, or
/// the arm's speed, the pressure or a steady speed changes.
pub fn passes(history: &[Second]) -> Vec<PassJson> {
    let mut out = Vec::new();
    let mut open: Vec<&Second> = Vec::new();
    let close = |open: &mut Vec<&Second>, out: &mut Vec<PassJson>| {
        if open.len() >= 2 {
            out.push(pass_of(open));
        }
        open.clear();
    };
    for h in history {
        if !cleaning(h) {
            close(&mut open, &mut out);
            continue;
        }
        // A change of setting (another clean step's arm speed or pressure) begins a new pass.
        if let Some(last) = open.last() {
            let rpm = (h.arm_rpm.unwrap_or(0.0) - last.arm_rpm.unwrap_or(0.0)).abs();
            let bar = (h.jet_pressure_bar.unwrap_or(0.0) - last.jet_pressure_bar.unwrap_or(0.0)).abs();
            if rpm > 1.0 || bar > 5.0 {
                close(&mut open, &mut out);
            }
        }
        // So does a change of speed from a steady one (the next clean step's): not the
        // acceleration from a standstill, whose seconds are not steady.
        if let [.., a, b] = open.as_slice() {
            let steady = (a.speed_m_min - b.speed_m_min).abs() <= 0.1;
            let jump = (h.speed_m_min - b.speed_m_min).abs() > (0.1 * b.speed_m_min.abs()).max(0.25);
            if steady && jump && b.speed_m_min.abs() > 0.05 {
                close(&mut open, &mut out);
            }
        }
        if let [.., a, b] = open.as_slice() {
            let (was, now) = (direction(b.chainage_m - a.chainage_m), direction(h.chainage_m - b.chainage_m));
            if was != "in_place" && now != "in_place" && was != now {
                // The robot turned: the pass so far ends here, the next begins from here.
                let last = *b;
                close(&mut open, &mut out);
                open.push(last);
            }
        }
        open.push(h);
    }
    close(&mut open, &mut out);
    out
}

fn pass_of(rows: &[&Second]) -> PassJson {
    let (first, last) = (rows[0], rows[rows.len() - 1]);
    let n = rows.len() as f64;
    let mean = |f: fn(&Second) -> f64| rows.iter().map(|h| f(h)).sum::<f64>() / n;
    let round = |x: f64, d: f64| (x * d).round() / d;
    PassJson {
        from_m: round(first.chainage_m, 100.0),
        to_m: round(last.chainage_m, 100.0),
        direction: direction(last.chainage_m - first.chainage_m),
        speed_m_min: round(mean(|h| h.speed_m_min.abs()), 100.0),
        arm_rpm: round(mean(|h| h.arm_rpm.unwrap_or(0.0)), 10.0),
        jet_bar: round(mean(|h| h.jet_pressure_bar.unwrap_or(0.0)), 10.0),
        started_at_ms: first.at_ms,
        ended_at_ms: last.at_ms,
    }
}

/// UNIX ms as a spreadsheet reads it (RFC 3339, UTC, to the second).
fn utc(ms: i64) -> String {
    let t = std::time::UNIX_EPOCH + std::time::Duration::from_millis(ms.max(0) as u64);
    humantime::format_rfc3339_seconds(t).to_string()
}

/// One CSV of a run's passes and observations (a `section` column tells them apart), as a
/// utility's spreadsheet takes it: a header row, then one row each, times as UNIX ms and UTC;
/// every row names its run and job (reference, client, asset), so the CSVs of many runs can be
/// put in one sheet and filtered by asset.
pub fn csv(
    run_id: i64,
    job: Option<&JobJson>,
    passes: &[PassJson],
    observations: &[ObservationJson],
) -> Result<String, csv::Error> {
    let of = |f: fn(&JobJson) -> &Option<String>| job.and_then(|j| f(j).clone()).unwrap_or_default();
    let tail = [run_id.to_string(), of(|j| &j.reference), of(|j| &j.client), of(|j| &j.asset_id)];
    let mut w = csv::Writer::from_writer(Vec::new());
    w.write_record([
        "section",
        "from_m",
        "to_m",
        "direction",
        "speed_m_min",
        "arm_rpm",
        "jet_bar",
        "at_ms",
        "at_utc",
        "code",
        "note",
        "who",
        "run_id",
        "job_reference",
        "client",
        "asset_id",
    ])?;
    for p in passes {
        w.write_record(
            [
                "pass".to_string(),
                p.from_m.to_string(),
                p.to_m.to_string(),
                p.direction.into(),
                p.speed_m_min.to_string(),
                p.arm_rpm.to_string(),
                p.jet_bar.to_string(),
                p.started_at_ms.to_string(),
                utc(p.started_at_ms),
                String::new(),
                String::new(),
                String::new(),
            ]
            .iter()
            .chain(&tail),
        )?;
    }
    for o in observations {
        w.write_record(
            [
                "observation".to_string(),
                o.chainage_m.to_string(),
                String::new(),
                String::new(),
                String::new(),
                String::new(),
                String::new(),
                o.at_ms.to_string(),
                utc(o.at_ms),
                o.code.name().into(),
                o.note.clone(),
                o.who.clone(),
            ]
            .iter()
            .chain(&tail),
        )?;
    }
    let bytes = w.into_inner().map_err(|e| e.into_error())?;
    Ok(String::from_utf8(bytes).expect("the CSV of UTF-8 fields is UTF-8"))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn row(t: i64, x: f64, rpm: f64, bar: f64) -> Second {
        Second {
            at_ms: t * 1000,
            chainage_m: x,
            speed_m_min: 3.0,
            arm_rpm: Some(rpm),
            jet_pressure_bar: Some(bar),
        }
    }

    #[test]
    fn a_pass_ends_where_cleaning_stops_or_the_robot_turns() {
        let mut h = Vec::new();
        // Transit to 10 m, clean out to 20 m, turn, clean back to 15 m, stop cleaning.
        for t in 0..=10 {
            h.push(row(t, t as f64, 0.0, 0.0));
        }
        for t in 11..=20 {
            h.push(row(t, t as f64, 20.0, 150.0));
        }
        for t in 21..=25 {
            h.push(row(t, 40.0 - t as f64, 20.0, 150.0));
        }
        h.push(row(26, 14.0, 0.0, 0.0));
        let p = passes(&h);
        assert_eq!(p.len(), 2, "{p:?}");
        // A second clean at other settings is a pass of its own, not an average of both.
        let mut two: Vec<Second> = (0..=10).map(|t| row(t, t as f64, 20.0, 150.0)).collect();
        two.extend((11..=20).map(|t| row(t, t as f64, 25.0, 180.0)));
        let q = passes(&two);
        assert_eq!(q.len(), 2, "{q:?}");
        assert_eq!(
            (q[0].arm_rpm, q[0].jet_bar, q[1].arm_rpm, q[1].jet_bar),
            (20.0, 150.0, 25.0, 180.0),
            "{q:?}"
        );
        // A second clean at another speed (2 then 3 m/min, the same arm and jet) too.
        let mut speeds: Vec<Second> =
            (0..=10).map(|t| Second { speed_m_min: 2.0, ..row(t, t as f64 * 0.033, 20.0, 150.0) }).collect();
        speeds.push(Second { speed_m_min: 2.6, ..row(11, 0.36, 20.0, 150.0) });
        speeds.extend(
            (12..=20)
                .map(|t| Second { speed_m_min: 3.0, ..row(t, 0.36 + (t - 11) as f64 * 0.05, 20.0, 150.0) }),
        );
        let r = passes(&speeds);
        assert_eq!(r.len(), 2, "{r:?}");
        assert_eq!((r[0].speed_m_min, r[1].speed_m_min > 2.9), (2.0, true), "{r:?}");
        // Not the acceleration from a standstill.
        let mut start: Vec<Second> = [0.3, 1.4, 2.0]
            .iter()
            .enumerate()
            .map(|(t, &v)| Second { speed_m_min: v, ..row(t as i64, t as f64 * 0.03, 20.0, 150.0) })
            .collect();
        start.extend((3..=10).map(|t| Second { speed_m_min: 2.0, ..row(t, t as f64 * 0.033, 20.0, 150.0) }));
        assert_eq!(passes(&start).len(), 1, "{:?}", passes(&start));
        assert_eq!((p[0].from_m, p[0].to_m, p[0].direction), (11.0, 20.0, "out"));
        assert_eq!((p[1].from_m, p[1].to_m, p[1].direction), (20.0, 15.0, "back"));
        assert_eq!((p[0].arm_rpm, p[0].jet_bar, p[0].speed_m_min), (20.0, 150.0, 3.0));
        let job = JobJson { asset_id: Some("WM-1".into()), ..JobJson::default() };
        let text = csv(7, Some(&job), &p, &[]).unwrap();
        assert_eq!(text.lines().count(), 3, "{text}");
        assert!(
            text.lines().nth(1).unwrap().starts_with("pass,11,20,out,3,20,150,11000,1970-01-01T00:00:11Z")
                && text.lines().nth(1).unwrap().ends_with(",7,,,WM-1"),
            "{text}"
        );
    }
}
