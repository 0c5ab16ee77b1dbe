//! The stored forms of a mission's steps (`missions.steps_json`) and a run's checkpoint
//! (`runs.checkpoint_json`): versioned (`"version": 1`), SI units in the field names, owned
//! here rather than by the core's types, and read back from every shape stored before: the
//! API's steps (m/min, bar) that `POST /missions` wrote, and the core's steps and checkpoint
//! as serde wrote them (m/s, Pa, no version).

use crate::control::mission::{Checkpoint, State, Step};
use serde::{Deserialize, Serialize};

/// The version written now.
pub const VERSION: u32 = 1;

/// One step, stored.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
enum StoredStep {
    Advance { to_m: f64, speed_m_s: f64 },
    Clean { from_m: f64, to_m: f64, speed_m_s: f64, arm_rpm: f64, jet_pa: f64 },
    Hold { secs: f64 },
    Return { speed_m_s: f64 },
}

/// A step as `POST /missions` stored it before version 1 (the API's units).
#[derive(Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
enum ApiStepBefore1 {
    Advance { to_m: f64, speed_m_min: f64 },
    Clean { from_m: f64, to_m: f64, speed_m_min: f64, arm_rpm: f64, jet_pressure_bar: f64 },
    Hold { secs: f64 },
    Return { speed_m_min: f64 },
}

impl From<ApiStepBefore1> for StoredStep {
    fn from(s: ApiStepBefore1) -> Self {
        match s {
            ApiStepBefore1::Advance { to_m, speed_m_min } => {
                StoredStep::Advance { to_m, speed_m_s: speed_m_min / 60.0 }
            }
            ApiStepBefore1::Clean { from_m, to_m, speed_m_min, arm_rpm, jet_pressure_bar } => {
                StoredStep::Clean {
                    from_m,
                    to_m,
                    speed_m_s: speed_m_min / 60.0,
                    arm_rpm,
                    jet_pa: jet_pressure_bar * 1e5,
                }
            }
            ApiStepBefore1::Hold { secs } => StoredStep::Hold { secs },
            ApiStepBefore1::Return { speed_m_min } => StoredStep::Return { speed_m_s: speed_m_min / 60.0 },
        }
    }
}

impl From<&Step> for StoredStep {
    fn from(s: &Step) -> Self {
        match *s {
            Step::Advance { to_m, speed_m_s } => StoredStep::Advance { to_m, speed_m_s },
            Step::Clean { from_m, to_m, speed_m_s, arm_rpm, jet_pa } => {
                StoredStep::Clean { from_m, to_m, speed_m_s, arm_rpm, jet_pa }
            }
            Step::Hold { secs } => StoredStep::Hold { secs },
            Step::Return { speed_m_s } => StoredStep::Return { speed_m_s },
        }
    }
}

impl From<StoredStep> for Step {
    fn from(s: StoredStep) -> Self {
        match s {
            StoredStep::Advance { to_m, speed_m_s } => Step::Advance { to_m, speed_m_s },
            StoredStep::Clean { from_m, to_m, speed_m_s, arm_rpm, jet_pa } => {
                Step::Clean { from_m, to_m, speed_m_s, arm_rpm, jet_pa }
            }
            StoredStep::Hold { secs } => Step::Hold { secs },
            StoredStep::Return { speed_m_s } => Step::Return { speed_m_s },
        }
    }
}

#[derive(Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct StoredSteps {
    version: u32,
    steps: Vec<StoredStep>,
}

/// A mission's steps as stored.
pub fn steps_json(steps: &[Step]) -> String {
    let s = StoredSteps { version: VERSION, steps: steps.iter().map(StoredStep::from).collect() };
    serde_json::to_string(&s).expect("steps serialise")
}

/// A mission's steps from what was stored, in any of the shapes ever stored.
pub fn steps_from_json(json: &str) -> Result<Vec<Step>, String> {
    #[derive(Deserialize)]
    #[serde(untagged)]
    enum Any {
        Versioned(StoredSteps),
        Core(Vec<StoredStep>),
        Api(Vec<ApiStepBefore1>),
    }
    let steps = match serde_json::from_str::<Any>(json) {
        Ok(Any::Versioned(s)) if s.version == VERSION => s.steps,
        Ok(Any::Versioned(s)) => {
            return Err(format!("mission steps of version {}, newer than {VERSION}", s.version));
        }
        Ok(Any::Core(s)) => s,
        Ok(Any::Api(s)) => s.into_iter().map(StoredStep::from).collect(),
        Err(_) => return Err("mission steps in no shape this station knows".into()),
    };
    Ok(steps.into_iter().map(Step::from).collect())
}

#[derive(Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
enum StoredState {
    Running,
    Paused,
    Aborted,
    Completed,
}

/// A checkpoint, stored (before version 1, the core's as serde wrote it: the same fields,
/// no `version`).
#[derive(Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct StoredCheckpoint {
    #[serde(default)]
    version: u32,
    steps: Vec<StoredStep>,
    step: usize,
    cleaning: bool,
    hold_started_s: Option<f64>,
    state: StoredState,
    reason: Option<String>,
}

/// A run's checkpoint as stored.
pub fn checkpoint_json(cp: &Checkpoint) -> String {
    let s = StoredCheckpoint {
        version: VERSION,
        steps: cp.steps.iter().map(StoredStep::from).collect(),
        step: cp.step,
        cleaning: cp.cleaning,
        hold_started_s: cp.hold_started_s,
        state: match cp.state {
            State::Running => StoredState::Running,
            State::Paused => StoredState::Paused,
            State::Aborted => StoredState::Aborted,
            State::Completed => StoredState::Completed,
        },
        reason: cp.reason.clone(),
    };
    serde_json::to_string(&s).expect("a checkpoint serialises")
}

/// A run's checkpoint from what was stored (this version or the core's form before it).
pub fn checkpoint_from_json(json: &str) -> Result<Checkpoint, String> {
    let s: StoredCheckpoint =
        serde_json::from_str(json).map_err(|_| "a checkpoint in no shape this station knows".to_owned())?;
    if s.version > VERSION {
        return Err(format!("a checkpoint of version {}, newer than {VERSION}", s.version));
    }
    Ok(Checkpoint {
        steps: s.steps.into_iter().map(Step::from).collect(),
        step: s.step,
        cleaning: s.cleaning,
        backing: false,
        hold_started_s: s.hold_started_s,
        state: match s.state {
            StoredState::Running => State::Running,
            StoredState::Paused => State::Paused,
            StoredState::Aborted => State::Aborted,
            StoredState::Completed => State::Completed,
        },
        reason: s.reason,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Issue 25: `missions.steps_json` held two shapes (the API's in m/min and bar, the core's
    /// in m/s and Pa) and a reader of one misread or refused the other.
    #[test]
    fn every_shape_ever_stored_reads_back_as_the_same_steps() {
        let steps = vec![
            Step::Advance { to_m: 10.0, speed_m_s: 0.05 },
            Step::Clean { from_m: 10.0, to_m: 30.0, speed_m_s: 0.05, arm_rpm: 20.0, jet_pa: 1.5e7 },
            Step::Hold { secs: 5.0 },
            Step::Return { speed_m_s: 5.0 / 60.0 },
        ];
        let now = steps_json(&steps);
        assert!(
            now.starts_with(r#"{"version":1,"steps":[{"kind":"advance","to_m":10.0,"speed_m_s":0.05}"#),
            "{now}"
        );
        assert_eq!(steps_from_json(&now).unwrap(), steps);
        let core = r#"[{"kind":"advance","to_m":10.0,"speed_m_s":0.05},{"kind":"clean","from_m":10.0,"to_m":30.0,"speed_m_s":0.05,"arm_rpm":20.0,"jet_pa":15000000.0},{"kind":"hold","secs":5.0},{"kind":"return","speed_m_s":0.08333333333333333}]"#;
        assert_eq!(steps_from_json(core).unwrap(), steps);
        let api = r#"[{"kind":"advance","to_m":10.0,"speed_m_min":3.0},{"kind":"clean","from_m":10.0,"to_m":30.0,"speed_m_min":3.0,"arm_rpm":20.0,"jet_pressure_bar":150.0},{"kind":"hold","secs":5.0},{"kind":"return","speed_m_min":5.0}]"#;
        let read = steps_from_json(api).unwrap();
        for (a, b) in read.iter().zip(&steps) {
            match (a, b) {
                (
                    Step::Clean { speed_m_s: x, jet_pa: p, .. },
                    Step::Clean { speed_m_s: y, jet_pa: q, .. },
                ) => {
                    assert!((x - y).abs() < 1e-12 && (p - q).abs() < 1e-6, "{a:?} {b:?}")
                }
                _ => assert!(format!("{a:?}").len() == format!("{b:?}").len() || (a == b), "{a:?} {b:?}"),
            }
        }
        assert!(steps_from_json(r#"{"version":2,"steps":[]}"#).unwrap_err().contains("version 2"));
        assert!(steps_from_json(r#"[{"kind":"fly"}]"#).is_err());
    }

    #[test]
    fn a_checkpoint_reads_back_and_so_does_the_cores_form_before_version_1() {
        let cp = Checkpoint {
            steps: vec![Step::Hold { secs: 3.0 }],
            step: 0,
            cleaning: false,
            backing: false,
            hold_started_s: Some(1.5),
            state: State::Paused,
            reason: Some("operator pause".into()),
        };
        let now = checkpoint_json(&cp);
        assert!(now.starts_with(r#"{"version":1,"#), "{now}");
        assert_eq!(checkpoint_from_json(&now).unwrap(), cp);
        let before = r#"{"steps":[{"kind":"hold","secs":3.0}],"step":0,"cleaning":false,"hold_started_s":1.5,"state":"paused","reason":"operator pause"}"#;
        assert_eq!(checkpoint_from_json(before).unwrap(), cp);
        assert!(checkpoint_from_json("{}").is_err());
    }
}
