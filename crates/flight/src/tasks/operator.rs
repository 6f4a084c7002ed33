//! Operator commands from the vehicle's own computer: `flight command arm|disarm|takeoff|land|kill
//! --vehicle i` publishes an [`OperatorCommand`] on the flight's topic and waits for the sensor
//! task's failsafe to answer with a transition. The ground-station link (MAVLink COMMAND_LONG)
//! publishes the same message; a bench operator over `ssh` uses this.

use std::time::{Duration, Instant};

use super::{Plan, TaskError};
use crate::failsafe::{Command, Mode, Reaction, Trigger};
use crate::ipc::TaskNode;
use crate::topics::{FailsafeEvent, OperatorCommand, Stamp};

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
    /// No transition within the wait: the state machine refused the command (its reason is
    /// counted in the sensor task's report as `operator_refused`) or no sensor task runs.
    NoTransition,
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
    let sent_ns = crate::rt::now_ns();
    commands.send(&OperatorCommand::new(Stamp::new(sent_ns, 0), command))?;
    let started = Instant::now();
    // The sample lives in this process's shared memory: stay until the sensor task (100 Hz)
    // has taken it and answered.
    while started.elapsed() < wait {
        let mut answer = None;
        events.drain(|e| {
            if e.stamp.t_ns >= sent_ns
                && let Ok((previous, mode, trigger, reaction)) = e.decode()
                && matches!(trigger, Trigger::Command | Trigger::OperatorKill)
            {
                answer.get_or_insert(Answer::Transition {
                    previous,
                    mode,
                    trigger,
                    reaction,
                    t: plan.flight_time(e.stamp.t_ns),
                });
            }
        })?;
        if let Some(a) = answer {
            return Ok(a);
        }
        events.wait(Duration::from_millis(5))?;
    }
    Ok(Answer::NoTransition)
}
