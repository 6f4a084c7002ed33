//! Starting a task: as a process of its own (the flight's binary run as
//! `<binary> task <kind> --plan <file> --vehicle <i>`), or as a thread for tests.

use std::path::Path;
use std::process::{Child, Command, Stdio};

use super::{Plan, TaskError, TaskKind, TaskReport};

/// Environment variable with a command (and arguments) to start the task processes under, e.g.
/// `qemu-aarch64 -L /usr/aarch64-linux-gnu` for the cross-built binary.
pub const TASK_WRAPPER_ENV: &str = "FLIGHT_TASK_WRAPPER";

/// One task as its supervisor (`flight sil`, `run`) started it.
pub enum Running {
    /// A process of its own (`<binary> task <kind> --plan <file> --vehicle <i>`).
    Process(Child),
    /// A thread of this process.
    Thread(std::thread::JoinHandle<Result<TaskReport, TaskError>>),
}

/// Starts task `kind` of `vehicle` on `plan` (saved at `plan_path`): a thread of this process
/// when `threads`, else a process of this binary (under [`TASK_WRAPPER_ENV`] when set).
pub fn start_task(
    kind: TaskKind,
    vehicle: usize,
    plan: &Plan,
    plan_path: &Path,
    threads: bool,
) -> Result<Running, TaskError> {
    if threads {
        let plan = plan.clone();
        return Ok(Running::Thread(std::thread::spawn(move || {
            super::run_task(kind, &plan, vehicle)
        })));
    }
    let exe = std::env::current_exe().map_err(|source| TaskError::Io {
        what: "finding the flight binary".into(),
        source,
    })?;
    let wrapper = std::env::var(TASK_WRAPPER_ENV).unwrap_or_default();
    let mut words = wrapper.split_whitespace();
    let mut command = match words.next() {
        Some(program) => {
            let mut c = Command::new(program);
            c.args(words).arg(&exe);
            c
        }
        None => Command::new(&exe),
    };
    command
        .args(["task", kind.name(), "--plan"])
        .arg(plan_path)
        .args(["--vehicle", &vehicle.to_string()])
        .stdin(Stdio::null());
    command
        .spawn()
        .map(Running::Process)
        .map_err(|source| TaskError::Io {
            what: format!("starting the {} task of vehicle {vehicle}", kind.name()),
            source,
        })
}
