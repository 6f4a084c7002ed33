//! The on-board runtime: what runs on a vehicle, and nothing of the simulator.
//!
//! * [`topics`]: the one catalogue of messages between the tasks.
//! * [`ipc`]: typed iceoryx2 publish-subscribe with event wake-up and dead-node cleanup.
//! * [`rt`]: absolute-deadline loops, jitter statistics, SCHED_FIFO / mlockall requests
//!   (reported, not assumed).
//! * [`tasks`]: the sensor, control, comm, hardware, operator, ground-link and logger tasks,
//!   ([`tasks::ground_link`] is the vehicle's link to ground stations, served by the comm task).
//! * [`launch`]: a vehicle's configuration, and the flight that starts its tasks from it.
//! * `cli`: the commands of the `onboard` binary (`run`, `task`, `command`), which `flight`
//!   offers too.
//! * [`log`]: the MCAP writer and the message catalogue of every log (flight and simulated);
//!   [`log_reader`]: logs read back, also when cut short by a crash.
//!
//! The algorithms are the `vehicle` crate's and the vocabulary the [`mission`] crate's: the
//! same code flies here, in the simulator and from Python. `flight` (the CLI) adds the
//! simulator around these tasks (`flight sil`) and the log tools.

#[cfg(feature = "tasks")]
pub mod cli;
#[cfg(feature = "tasks")]
pub mod ipc;
#[cfg(feature = "tasks")]
pub mod launch;
pub mod log;
pub mod log_reader;
pub mod rt;
#[cfg(feature = "tasks")]
pub mod tasks;
#[cfg(feature = "tasks")]
pub mod topics;
