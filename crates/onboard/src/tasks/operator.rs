//! Operator commands from the vehicle's own computer: `flight command arm|disarm|takeoff|land|kill
//! --vehicle i` publishes an [`OperatorCommand`] on the flight's topic and waits for the sensor
//! task's [`CommandAnswer`] (and, when accepted, the transition). The ground-station link
//! (MAVLink COMMAND_LONG) publishes the same message; a bench operator over `ssh` uses this.

use std::time::{Duration, Instant};

use super::{Plan, TaskError};
use crate::ipc::TaskNode;
use crate::topics::{CommandAnswer, FailsafeEvent, OperatorCommand, Stamp, answer_codes};
use vehicle::failsafe::{Command, Mode, Reaction, Trigger};

/// What became of a command.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Answer {
    /// The failsafe changed mode: (previous, mode, trigger, reaction) at flight time `t` \[s\].
    Transition {
        /// Mode before.
        previous: Mode,
        /// Mode after.
        mode: Mode,
        /// Why.
        trigger: Trigger,
        /// What the vehicle does now.
        reaction: Reaction,
        /// Flight time of the transition \[s\].
        t: f64,
    },
    /// The state machine refused the command in `mode`, for `reason`.
    Refused {
        /// The mode it stays in.
        mode: Mode,
        /// Why.
        reason: &'static str,
    },
    /// No answer within the wait: no sensor task runs.
    NoAnswer,
}

/// The reason of a refused [`CommandAnswer`] in words.
pub fn refusal_reason(outcome: u8) -> &'static str {
    match outcome {
        answer_codes::NOT_IN_MODE => "not allowed in this mode",
        answer_codes::NOT_READY => {
            "not ready: the estimator is not calibrated or no recent position fix"
        }
        _ => "refused",
    }
}

/// Parses `arm`, `disarm`, `takeoff`, `land`, `kill`.
pub fn parse_command(text: &str) -> Result<Command, String> {
    Ok(match text.to_ascii_lowercase().as_str() {
        "arm" => Command::Arm,
        "disarm" => Command::Disarm,
        "takeoff" | "take-off" => Command::TakeOff,
        "land" => Command::Land,
        "kill" => Command::Kill,
        other => {
            return Err(format!(
                "unknown command `{other}`: arm, disarm, takeoff, land or kill"
            ));
        }
    })
}

/// Sends `command` to `vehicle` of the flight `plan` and waits up to `wait` for the failsafe
/// transition it causes.
pub fn send_command(
    plan: &Plan,
    vehicle: usize,
    command: Command,
    wait: Duration,
) -> Result<Answer, TaskError> {
    if vehicle >= plan.comm_addresses.len() {
        return Err(TaskError::Invalid(format!(
            "vehicle {vehicle}: the plan has {} vehicles",
            plan.comm_addresses.len()
        )));
    }
    let name = format!("v{vehicle}/operator-{}", std::process::id());
    let node = TaskNode::new(&name, &plan.namespace, vehicle as u8)?;
    let mut events = node.subscriber::<FailsafeEvent>()?;
    let mut commands = node.publisher::<OperatorCommand>()?;
    let mut answers = node.subscriber::<CommandAnswer>()?;
    let sent_ns = crate::rt::now_ns();
    let request_id = u64::from(std::process::id()) << 32;
    commands.send(&OperatorCommand::request(
        Stamp::new(sent_ns, 0),
        command,
        request_id,
    ))?;
    let started = Instant::now();
    // The sample lives in this process's shared memory: stay until the sensor task (100 Hz)
    // has taken it and answered.
    let mut answer: Option<CommandAnswer> = None;
    let mut transition = None;
    while started.elapsed() < wait {
        answers.drain(|a| {
            if a.request_id == request_id {
                answer.get_or_insert(a);
            }
        })?;
        events.drain(|e| {
            if e.stamp.t_ns >= sent_ns
                && let Ok((previous, mode, trigger, reaction)) = e.decode()
                && matches!(trigger, Trigger::Command | Trigger::OperatorKill)
            {
                transition.get_or_insert(Answer::Transition {
                    previous,
                    mode,
                    trigger,
                    reaction,
                    t: plan.flight_time(e.stamp.t_ns),
                });
            }
        })?;
        match answer {
            Some(a) if a.outcome != answer_codes::ACCEPTED => {
                return Ok(Answer::Refused {
                    mode: Mode::try_from(a.mode).unwrap_or_default(),
                    reason: refusal_reason(a.outcome),
                });
            }
            // The event is published before the answer.
            Some(_) if transition.is_some() => return Ok(transition.unwrap_or(Answer::NoAnswer)),
            _ => {}
        }
        answers.wait(Duration::from_millis(5))?;
    }
    Ok(transition.unwrap_or(Answer::NoAnswer))
}
