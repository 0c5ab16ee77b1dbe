//! What the route handlers share: the audit of every command (accepted or refused), the
//! checks of typed fields (a range, a name or reason), and the two doors to the robot (a
//! parameter command straight to the link; everything that moves through the control core).

use super::answer::Reply;
use super::{ApiError, AppState, Outcome};
use crate::commands::CommandResult;
use crate::control::{Operator, Refusal};
use crate::control_task::OpOutcome;
use crate::store::{AuditRow, Record};
use protocol::Command;

pub(super) fn audit(st: &AppState, who: &str, action: &str, detail: String, result: &str) {
    if let Some(store) = &st.store {
        let at_ms = st.timeline.now_ms();
        store.record(Record::Audit(AuditRow {
            at_ms,
            who: who.into(),
            action: action.into(),
            detail,
            result: result.into(),
        }));
    }
}

/// Run `f` (its checks and its command) and audit the outcome, accepted or refused; the
/// answer in the route's own types ([`super::answer`]).
pub(super) async fn audited<T: serde::Serialize, E: From<ApiError>>(
    st: &AppState,
    needs: &impl super::auth::Needs,
    action: &str,
    detail: String,
    f: impl std::future::Future<Output = Result<T, ApiError>>,
) -> Result<Reply<T>, E> {
    let who = needs.caller();
    // What the route needs ([`super::auth::Operator`], [`super::auth::LeaseHolder`]) first.
    let r = match needs.check(st) {
        Ok(()) => f.await,
        Err(e) => Err(e),
    };
    let outcome = match &r {
        Ok(_) => "accepted".to_string(),
        Err(e) => format!("refused: {e}"),
    };
    audit(st, &who.name, action, detail, &outcome);
    r.map(Reply).map_err(E::from)
}

/// A value within `min..=max`, or 422 naming the field.
pub(super) fn within(field: impl Into<String>, value: f64, min: f64, max: f64) -> Result<f64, ApiError> {
    if value.is_finite() && value >= min && value <= max {
        Ok(value)
    } else {
        Err(ApiError::OutOfRange { field: field.into(), value, min, max })
    }
}

/// Names (pipelines, missions) at most this many characters.
pub const NAME_MAX_CHARS: usize = 100;
/// Reasons (lease, clears, overrides) at most this many characters.
pub const REASON_MAX_CHARS: usize = 500;

/// A name or reason an operator typed: not empty, at most `max` characters, no control
/// characters (NUL, ESC, newlines) and no bidirectional overrides, which would make the audit
/// and the page show other text than was stored. 422 naming the field and the limit.
pub(super) fn text(field: &str, value: &str, what: &str, max: usize) -> Result<(), ApiError> {
    let bidi = |c: char| matches!(c, '\u{200e}' | '\u{200f}' | '\u{061c}' | '\u{202a}'..='\u{202e}' | '\u{2066}'..='\u{2069}');
    let bad = |expected: String| Err(ApiError::BadValue { field: field.into(), expected });
    if value.trim().is_empty() {
        bad(format!("{what}, not empty"))
    } else if value.chars().count() > max {
        bad(format!("{what} of at most {max} characters"))
    } else if value.chars().any(|c| c.is_control() || bidi(c)) {
        bad(format!("{what} without control characters or bidirectional overrides"))
    } else {
        Ok(())
    }
}

/// Send a parameter command straight to the link (the only commands that do not go through
/// the control core: they move nothing) and wait for the robot's final answer.
pub(super) async fn robot(st: &AppState, c: Command) -> Result<Outcome, ApiError> {
    let result = st.link.command(c).await;
    robot_result(st, c, result).map(|()| Outcome::new("done"))
}

/// A robot command's result as the API answers it: a refusal is 409 naming the reason and the
/// failsafes, no final answer 504, a link that is down 503.
pub(super) fn robot_result(st: &AppState, command: Command, result: CommandResult) -> Result<(), ApiError> {
    let name = crate::control_task::command_name(&command).to_string();
    match result {
        CommandResult::Done => Ok(()),
        CommandResult::Rejected { reason } => Err(ApiError::RobotRefused {
            command: name,
            code: reason.name().into(),
            reason: reason.to_string(),
            failsafes: reason.failsafes().names().collect(),
        }),
        // A later stop overtook it: nothing of it ran after the stop (409, as a refusal).
        CommandResult::Superseded { .. } => Err(ApiError::RobotRefused {
            command: name,
            code: "superseded".into(),
            reason: result.to_string(),
            failsafes: Vec::new(),
        }),
        CommandResult::LinkLost if st.link.status.borrow().state != crate::link::LinkState::Up => {
            Err(ApiError::LinkDown)
        }
        other => Err(ApiError::NoAnswer { command: name, reason: other.to_string() }),
    }
}

/// Give the control core an operator's command (the one path to the robot) and answer with
/// its outcome: refused by the core (409, nothing sent), or carried out with the robot's
/// results.
pub(super) async fn through_core(st: &AppState, op: Operator) -> Result<Outcome, ApiError> {
    match st.control.command(op).await {
        OpOutcome::Done => Ok(Outcome::new("done")),
        OpOutcome::Refused(r) => Err(refusal(r)),
        OpOutcome::Robot { command, result } => {
            robot_result(st, command, result).map(|()| Outcome::new("done"))
        }
        OpOutcome::Unavailable => Err(ApiError::Busy("the station is shutting down".into())),
    }
}

/// The core's refusal as the API answers it.
pub(super) fn refusal(r: Refusal) -> ApiError {
    ApiError::Refused { code: r.code.into(), reason: r.reason }
}

/// A request body as the audit log keeps it (JSON, the request's own field names).
pub(super) fn json_detail<T: serde::Serialize>(b: &T) -> String {
    serde_json::to_string(b).unwrap_or_default()
}
