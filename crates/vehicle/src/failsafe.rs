//! The failsafe state machine of one vehicle: its flight mode, the triggers that change it and
//! the reaction each trigger gets. Pure logic, no I/O and no clock of its own: the sensor task
//! (which owns the motors, thesis 3.7) feeds it what it observes and applies its decisions; the
//! simulator and the tests drive it the same way.
//!
//! ```text
//!   Disarmed ──arm──▶ Armed ──take-off──▶ TakeOff ──altitude reached──▶ Flying
//!      ▲                │                    │                            │
//!      └────disarm──────┘                    └──────────land──────────────┤
//!   Landed ◀──on the ground, slow── Landing ◀─────────────────────────────┘
//! ```
//!
//! | trigger | when | reaction |
//! |---|---|---|
//! | `PositionLost` | no position fix for more than `fix_timeout` (1 s) while airborne | `Descend`: mode Landing, descend at `descent_rate` above the point where the fixes stopped, on the IMU-propagated estimate |
//! | `PeerLost` | no packet from a peer heard before for more than `peer_timeout` while flying | `Hold`: stay Flying, hold the position where it happened (the formation cannot be trusted); a reaction `None` event with the same trigger when every peer is back |
//! | `DeadlineMisses` | `miss_streak` consecutive control deadline misses | `Land` at the current position |
//! | `TaskGone` | the control task's commands stop for `command_timeout` (100 ms) or iceoryx2 reports its node dead | `Land`: the sensor task's fallback autopilot lands the vehicle; a control task that comes back while airborne takes over again (mode Flying, reaction `None`) |
//! | `OperatorKill` | operator kill (ground link or a signal), in any mode | `MotorsOff`: mode Disarmed at once |
//!
//! Landing ends in Landed (motors off) when the vehicle has stayed for `landed_time` within
//! `landed_altitude` of the ground
//! and slower than `landed_speed`. A trigger that asks for less than the reaction in force (a
//! peer lost while already landing) changes nothing. Every change is returned as a
//! [`Transition`], which the sensor task publishes as a `FailsafeEvent`.

use nalgebra::Vector3;

/// Flight mode of the failsafe state machine (wire code in parentheses).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize)]
#[repr(u8)]
pub enum Mode {
    /// 0: motors off, arming refused until the checks pass.
    #[default]
    Disarmed = 0,
    /// 1: motors at idle on the ground.
    Armed = 1,
    /// 2: climbing to the take-off altitude.
    TakeOff = 2,
    /// 3: flying the mission (formation, targets).
    Flying = 3,
    /// 4: descending to land (normal end or a failsafe).
    Landing = 4,
    /// 5: on the ground, motors off.
    Landed = 5,
}

impl Mode {
    /// Whether the motors run (the vehicle may be in the air).
    pub fn motors_on(self) -> bool {
        matches!(self, Mode::TakeOff | Mode::Flying | Mode::Landing)
    }
}

impl TryFrom<u8> for Mode {
    type Error = u8;
    fn try_from(v: u8) -> Result<Self, u8> {
        Ok(match v {
            0 => Self::Disarmed,
            1 => Self::Armed,
            2 => Self::TakeOff,
            3 => Self::Flying,
            4 => Self::Landing,
            5 => Self::Landed,
            other => return Err(other),
        })
    }
}

/// What caused a mode change (wire code in parentheses).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize)]
#[repr(u8)]
pub enum Trigger {
    /// 0: a normal transition (operator command or mission sequence).
    #[default]
    Command = 0,
    /// 1: no position fix for more than 1 s.
    PositionLost = 1,
    /// 2: a peer's packets stopped.
    PeerLost = 2,
    /// 3: a streak of control deadline misses.
    DeadlineMisses = 3,
    /// 4: a task died (iceoryx2 dead-node detection).
    TaskGone = 4,
    /// 5: operator kill (ground link or signal).
    OperatorKill = 5,
}

impl TryFrom<u8> for Trigger {
    type Error = u8;
    fn try_from(v: u8) -> Result<Self, u8> {
        Ok(match v {
            0 => Self::Command,
            1 => Self::PositionLost,
            2 => Self::PeerLost,
            3 => Self::DeadlineMisses,
            4 => Self::TaskGone,
            5 => Self::OperatorKill,
            other => return Err(other),
        })
    }
}

/// The reaction the failsafe chose (wire code in parentheses).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, PartialOrd, Ord, serde::Serialize)]
#[repr(u8)]
pub enum Reaction {
    /// 0: none (a normal transition).
    #[default]
    None = 0,
    /// 1: hold the position.
    Hold = 1,
    /// 2: descend slowly at the current position.
    Descend = 2,
    /// 3: land.
    Land = 3,
    /// 4: motors off at once.
    MotorsOff = 4,
}

impl TryFrom<u8> for Reaction {
    type Error = u8;
    fn try_from(v: u8) -> Result<Self, u8> {
        Ok(match v {
            0 => Self::None,
            1 => Self::Hold,
            2 => Self::Descend,
            3 => Self::Land,
            4 => Self::MotorsOff,
            other => return Err(other),
        })
    }
}

/// An operator's request.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Command {
    /// Disarmed or Landed → Armed.
    Arm,
    /// Armed or Landed → Disarmed.
    Disarm,
    /// Armed → TakeOff.
    TakeOff,
    /// TakeOff or Flying → Landing.
    Land,
    /// Any mode → Disarmed, motors off.
    Kill,
}

/// Why a [`Command`] was refused.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum Refusal {
    /// The command does not apply in the current mode.
    #[error("{command:?} is not allowed in mode {mode:?}")]
    NotInMode {
        /// The command.
        command: Command,
        /// The mode.
        mode: Mode,
    },
    /// Arming needs a calibrated estimator and a recent position fix.
    #[error("arming refused: {0}")]
    NotReady(&'static str),
}

/// Thresholds of the triggers (values the thesis does not give: `docs/deviations.md`, R1).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FailsafeSettings {
    /// Position fixes missing for longer than this while airborne: `PositionLost` \[s\] (1 s).
    pub fix_timeout: f64,
    /// A peer heard before and silent for longer than this: `PeerLost` \[s\].
    pub peer_timeout: f64,
    /// Control commands missing for longer than this: `TaskGone` \[s\] (≤ 100 ms, the issue's
    /// bound for noticing a killed control task; 4 control periods at 40 Hz).
    pub command_timeout: f64,
    /// Consecutive control deadline misses that trigger `DeadlineMisses`.
    pub miss_streak: u32,
    /// Altitude at which TakeOff becomes Flying \[m\].
    pub takeoff_altitude: f64,
    /// Below this altitude and [`FailsafeSettings::landed_speed`], Landing becomes Landed \[m\].
    pub landed_altitude: f64,
    /// Vertical speed below which a low vehicle counts as landed \[m/s\].
    pub landed_speed: f64,
    /// Sink rate of the Descend and Land reactions \[m/s\].
    pub descent_rate: f64,
    /// Climb rate of the take-off setpoint \[m/s\]: it rises from where the vehicle stood, so
    /// the take-off does not ask for full thrust (which would also saturate a ±2 g
    /// accelerometer, leaving the estimator blind to the thrust it gets).
    pub climb_rate: f64,
    /// How long the landed condition must hold before the motors stop \[s\]: one low, slow
    /// estimate (a glitch of the estimator) must not switch the motors off in the air.
    pub landed_time: f64,
    /// Landing below [`FailsafeSettings::landed_thrust_altitude`] with the commanded thrust at
    /// most this fraction of the hover thrust (for `landed_time`) is also landed: the vehicle
    /// stands on the ground, since the controller cannot make it sink. A touchdown stops the
    /// vehicle with a force the IMU-driven estimate does not see, so after one the estimated
    /// vertical speed may stay at the descent rate for seconds (fault trials). With the
    /// landing's sink limit ([`FailsafeSettings::landing_sink_limit`]) the thrust stays above
    /// this, and low and slow ([`FailsafeSettings::landed_slow_thrust`]) decides.
    pub landed_thrust: f64,
    /// Low and slow counts as landed only with the commanded thrust at most this fraction of
    /// hover as well (when the thrust is known): an estimate held at the ground while the
    /// vehicle hovers a few centimetres up is low and slow too, and stopping the motors there
    /// dropped it (1.1 m/s from 6 cm, fix-loss trials over seeds). 0.95: the sink limit keeps
    /// the thrust at ≥ 0.9 of hover, where the controller, asking to sink, stands on the
    /// ground; a vehicle still in the air sinks at 1 m/s² meanwhile.
    pub landed_slow_thrust: f64,
    /// Estimated altitude below which [`FailsafeSettings::landed_thrust`] applies \[m\].
    pub landed_thrust_altitude: f64,
    /// Largest sink acceleration the altitude loop may command while Landing \[m/s²\]
    /// ([`crate::Agent::set_sink_limit`]). Near the ground the estimate may be several
    /// centimetres low, where it is held at z = 0 while the landing reference sinks on; without
    /// a limit the loop then cut the thrust and the vehicle fell the rest (0.8 m/s from 6 cm,
    /// 3.6 m/s after a false touchdown: fix-loss trials over seeds). 1 m/s² keeps 0.9 of the
    /// hover thrust: a vehicle 6 cm up at the final rate touches down at ≈ 0.4 m/s at worst.
    /// With it the thrust criterion above rarely fires; low and slow on the ground does.
    pub landing_sink_limit: f64,
    /// Below this altitude a descent sinks at [`FailsafeSettings::final_descent_rate`] \[m\].
    pub final_descent_altitude: f64,
    /// Sink rate of the last part of a descent \[m/s\]: at the full rate the altitude loop's
    /// tracking error (±0.15 m/s) made touchdowns up to 0.56 m/s (fault trials).
    pub final_descent_rate: f64,
}

impl FailsafeSettings {
    /// The altitude loop's sink limit in `mode` \[m/s²\] ([`crate::Agent::set_sink_limit`]):
    /// [`FailsafeSettings::landing_sink_limit`] while Landing, none otherwise.
    pub fn sink_limit(&self, mode: Mode) -> f64 {
        if mode == Mode::Landing {
            self.landing_sink_limit
        } else {
            f64::INFINITY
        }
    }
}

impl Default for FailsafeSettings {
    fn default() -> Self {
        Self {
            fix_timeout: 1.0,
            peer_timeout: 1.0,
            command_timeout: 0.1,
            miss_streak: 5,
            takeoff_altitude: 1.0,
            landed_altitude: 0.08,
            landed_speed: 0.15,
            descent_rate: 0.3,
            climb_rate: 0.5,
            landed_time: 0.5,
            landed_thrust: 0.75,
            landed_slow_thrust: 0.95,
            landed_thrust_altitude: 0.3,
            landing_sink_limit: 1.0,
            final_descent_altitude: 0.5,
            final_descent_rate: 0.15,
        }
    }
}

/// A change of mode or reaction.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Transition {
    /// When \[s\].
    pub t: f64,
    /// Mode before.
    pub previous: Mode,
    /// Mode after.
    pub mode: Mode,
    /// Cause.
    pub trigger: Trigger,
    /// Reaction in force after it.
    pub reaction: Reaction,
    /// Trigger detail: the lost peer's id, the miss count, …
    pub detail: u32,
    /// Where the reaction holds or descends (the estimate when it began) \[m\].
    pub anchor: Vector3<f64>,
}

/// What the vehicle should fly now, given the failsafe.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Setpoint {
    /// Motors off.
    MotorsOff,
    /// Motors at idle on the ground.
    Idle,
    /// The mission's target (formation, planner).
    Mission,
    /// Go to this position (take-off, hold, descent) \[m\].
    Position(Vector3<f64>),
}

/// Peers tracked for `PeerLost` (ids beyond are ignored).
pub const MAX_TRACKED_PEERS: usize = 16;

/// The state machine (module docs).
#[derive(Debug, Clone)]
pub struct Failsafe {
    settings: FailsafeSettings,
    mode: Mode,
    reaction: Reaction,
    trigger: Trigger,
    since: f64,
    anchor: Vector3<f64>,
    last_fix: Option<f64>,
    last_command: Option<f64>,
    control_alive: bool,
    /// (id, last heard \[s\]) of each peer heard so far.
    peers: [(u32, f64); MAX_TRACKED_PEERS],
    peer_count: usize,
    /// Time of the last [`Failsafe::tick`] \[s\].
    last_tick: f64,
    /// Since when the landed condition holds, while landing.
    landed_since: Option<f64>,
    misses: u32,
    /// The newest command's thrust as a fraction of the hover thrust.
    thrust_fraction: Option<f64>,
}

impl Failsafe {
    /// Disarmed, nothing heard yet.
    pub fn new(settings: FailsafeSettings) -> Self {
        Self {
            settings,
            mode: Mode::Disarmed,
            reaction: Reaction::None,
            trigger: Trigger::Command,
            since: 0.0,
            anchor: Vector3::zeros(),
            last_fix: None,
            last_command: None,
            control_alive: false,
            peers: [(0, 0.0); MAX_TRACKED_PEERS],
            peer_count: 0,
            last_tick: 0.0,
            landed_since: None,
            misses: 0,
            thrust_fraction: None,
        }
    }

    /// A mission that starts in the air at `t` at `position` (as the thesis' simulations and
    /// the SIL scenarios do): mode Flying, the fix and peer timers starting now, the control
    /// task not heard yet (until it is, the vehicle holds `position` on the fallback).
    pub fn airborne(settings: FailsafeSettings, t: f64, position: &Vector3<f64>) -> Self {
        let mut f = Self::new(settings);
        f.mode = Mode::Flying;
        f.since = t;
        f.anchor = *position;
        f.last_fix = Some(t);
        f
    }

    /// Where the reaction in force holds or descends (the estimate when it began) \[m\].
    pub fn anchor(&self) -> Vector3<f64> {
        self.anchor
    }

    /// When the mode or reaction in force began \[s\].
    pub fn since(&self) -> f64 {
        self.since
    }

    /// The settings.
    pub fn settings(&self) -> &FailsafeSettings {
        &self.settings
    }

    /// The mode.
    pub fn mode(&self) -> Mode {
        self.mode
    }

    /// The reaction in force.
    pub fn reaction(&self) -> Reaction {
        self.reaction
    }

    /// The trigger of the last change.
    pub fn trigger(&self) -> Trigger {
        self.trigger
    }

    /// Whether the control task's commands are arriving (else the fallback flies).
    pub fn control_alive(&self) -> bool {
        self.control_alive
    }

    fn change(
        &mut self,
        t: f64,
        mode: Mode,
        trigger: Trigger,
        reaction: Reaction,
        detail: u32,
        anchor: Vector3<f64>,
    ) -> Transition {
        let previous = self.mode;
        self.mode = mode;
        self.trigger = trigger;
        self.reaction = reaction;
        self.since = t;
        self.anchor = anchor;
        Transition {
            t,
            previous,
            mode,
            trigger,
            reaction,
            detail,
            anchor,
        }
    }

    /// An operator command at `t`, the vehicle at `position`. `ready` says whether the estimator
    /// is calibrated (arming needs it and a fix within `fix_timeout`).
    pub fn command(
        &mut self,
        t: f64,
        command: Command,
        position: &Vector3<f64>,
        ready: bool,
    ) -> Result<Transition, Refusal> {
        let refuse = Refusal::NotInMode {
            command,
            mode: self.mode,
        };
        let (mode, reaction, trigger) = match (command, self.mode) {
            (Command::Kill, _) => (Mode::Disarmed, Reaction::MotorsOff, Trigger::OperatorKill),
            (Command::Arm, Mode::Disarmed | Mode::Landed) => {
                if !ready {
                    return Err(Refusal::NotReady("the estimator is not calibrated"));
                }
                if !self.fix_recent(t) {
                    return Err(Refusal::NotReady("no recent position fix"));
                }
                (Mode::Armed, Reaction::None, Trigger::Command)
            }
            (Command::Disarm, Mode::Armed | Mode::Landed) => {
                (Mode::Disarmed, Reaction::None, Trigger::Command)
            }
            (Command::TakeOff, Mode::Armed) => (Mode::TakeOff, Reaction::None, Trigger::Command),
            (Command::Land, Mode::TakeOff | Mode::Flying) => {
                (Mode::Landing, Reaction::Land, Trigger::Command)
            }
            _ => return Err(refuse),
        };
        Ok(self.change(t, mode, trigger, reaction, 0, *position))
    }

    fn fix_recent(&self, t: f64) -> bool {
        self.last_fix
            .is_some_and(|f| t - f <= self.settings.fix_timeout)
    }

    /// A position fix arrived at `t`.
    pub fn fix(&mut self, t: f64) {
        self.last_fix = Some(t);
    }

    /// A packet of peer `id` arrived at `t`.
    pub fn peer(&mut self, t: f64, id: u32) {
        if let Some(entry) = self.peers[..self.peer_count]
            .iter_mut()
            .find(|(p, _)| *p == id)
        {
            entry.1 = t;
        } else if self.peer_count < MAX_TRACKED_PEERS {
            self.peers[self.peer_count] = (id, t);
            self.peer_count += 1;
        }
    }

    /// A command of the control task arrived at `t`; `miss_streak` is its count of consecutive
    /// deadline misses.
    pub fn control_command(&mut self, t: f64, miss_streak: u32) {
        self.last_command = Some(t);
        self.misses = miss_streak;
    }

    /// The thrust of the newest command, as a fraction of the hover thrust (for the landing
    /// detector, [`FailsafeSettings::landed_thrust`]).
    pub fn thrust(&mut self, hover_fraction: f64) {
        self.thrust_fraction = hover_fraction.is_finite().then_some(hover_fraction);
    }

    /// iceoryx2 reported the control task's node dead.
    pub fn control_dead(&mut self) {
        self.last_command = None;
    }

    /// Evaluates the timeouts and mode completions at `t` with the vehicle's estimated
    /// `position` and vertical speed `vz` (altitude above the ground = `position.z`). Returns
    /// the changes, the most severe last, into `out` (at most 4 per call).
    pub fn tick(
        &mut self,
        t: f64,
        position: &Vector3<f64>,
        vz: f64,
        out: &mut impl FnMut(Transition),
    ) {
        let s = self.settings;
        let airborne = self.mode.motors_on();
        // The control task: alive while its commands are fresh.
        let alive = self
            .last_command
            .is_some_and(|c| t - c <= s.command_timeout);
        if alive != self.control_alive {
            self.control_alive = alive;
            if airborne {
                if !alive && self.reaction < Reaction::Land {
                    out(self.change(
                        t,
                        Mode::Landing,
                        Trigger::TaskGone,
                        Reaction::Land,
                        0,
                        *position,
                    ));
                } else if alive && self.trigger == Trigger::TaskGone && self.mode == Mode::Landing {
                    // The restarted control task rejoins.
                    out(self.change(
                        t,
                        Mode::Flying,
                        Trigger::Command,
                        Reaction::None,
                        0,
                        *position,
                    ));
                }
            }
        }
        if !self.mode.motors_on() {
            return;
        }
        if self.control_alive && self.misses >= s.miss_streak && self.reaction < Reaction::Land {
            let misses = self.misses;
            out(self.change(
                t,
                Mode::Landing,
                Trigger::DeadlineMisses,
                Reaction::Land,
                misses,
                *position,
            ));
        }
        if !self.fix_recent(t) && self.reaction < Reaction::Descend {
            let silent_ms = self.last_fix.map_or(u32::MAX, |f| {
                ((t - f) * 1e3).round().min(u32::MAX as f64) as u32
            });
            out(self.change(
                t,
                Mode::Landing,
                Trigger::PositionLost,
                Reaction::Descend,
                silent_ms,
                *position,
            ));
        }
        self.last_tick = t;
        let lost = self.peers[..self.peer_count]
            .iter()
            .find(|(_, seen)| t - seen > s.peer_timeout)
            .map(|(id, _)| *id);
        match (self.mode, self.reaction, lost) {
            (Mode::Flying, Reaction::None, Some(id)) => {
                out(self.change(
                    t,
                    Mode::Flying,
                    Trigger::PeerLost,
                    Reaction::Hold,
                    id,
                    *position,
                ));
            }
            (Mode::Flying, Reaction::Hold, None) if self.trigger == Trigger::PeerLost => {
                out(self.change(
                    t,
                    Mode::Flying,
                    Trigger::PeerLost,
                    Reaction::None,
                    0,
                    *position,
                ));
            }
            _ => {}
        }
        if self.mode == Mode::TakeOff && position.z >= s.takeoff_altitude {
            out(self.change(
                t,
                Mode::Flying,
                Trigger::Command,
                Reaction::None,
                0,
                *position,
            ));
        }
        let low_and_slow = self.mode == Mode::Landing
            && ((position.z <= s.landed_altitude
                && vz.abs() <= s.landed_speed
                && self
                    .thrust_fraction
                    .is_none_or(|f| f <= s.landed_slow_thrust))
                || (position.z <= s.landed_thrust_altitude
                    && self.thrust_fraction.is_some_and(|f| f <= s.landed_thrust)));
        self.landed_since = low_and_slow.then(|| self.landed_since.unwrap_or(t));
        if self
            .landed_since
            .is_some_and(|since| t - since >= s.landed_time)
        {
            self.landed_since = None;
            let trigger = self.trigger;
            out(self.change(t, Mode::Landed, trigger, Reaction::MotorsOff, 0, *position));
        }
    }

    /// Whether peer `id` was silent for longer than the timeout at the last tick.
    pub fn peer_lost(&self, id: u32) -> bool {
        self.peers[..self.peer_count]
            .iter()
            .any(|(p, seen)| *p == id && self.last_tick - seen > self.settings.peer_timeout)
    }

    /// What to fly at `t` (the anchor and sink rate of the reaction in force).
    pub fn setpoint(&self, t: f64) -> Setpoint {
        setpoint(
            self.mode,
            self.reaction,
            &self.anchor,
            t - self.since,
            &self.settings,
        )
    }
}

/// What to fly in `mode` with `reaction`, `elapsed` seconds after it began at `anchor`: the
/// control task and the sensor task's fallback both use it, from the published event.
pub fn setpoint(
    mode: Mode,
    reaction: Reaction,
    anchor: &Vector3<f64>,
    elapsed: f64,
    settings: &FailsafeSettings,
) -> Setpoint {
    let elapsed = if elapsed.is_finite() {
        elapsed.max(0.0)
    } else {
        0.0
    };
    match (mode, reaction) {
        (Mode::Disarmed | Mode::Landed, _) | (_, Reaction::MotorsOff) => Setpoint::MotorsOff,
        (Mode::Armed, _) => Setpoint::Idle,
        (Mode::TakeOff, _) => Setpoint::Position(Vector3::new(
            anchor.x,
            anchor.y,
            (anchor.z + settings.climb_rate * elapsed).min(settings.takeoff_altitude + 0.2),
        )),
        (Mode::Flying, Reaction::None) => Setpoint::Mission,
        (Mode::Flying, _) => Setpoint::Position(*anchor),
        (Mode::Landing, _) => {
            // Sink at the descent rate, the last `final_descent_altitude` at the final rate
            // (the altitude loop's tracking error is then a smaller share of the touchdown
            // speed); aim below the ground at the end so the vehicle settles.
            let slow_from = anchor.z.min(settings.final_descent_altitude);
            let fast_time = (anchor.z - slow_from) / settings.descent_rate.max(1e-3);
            let z = if elapsed <= fast_time {
                anchor.z - settings.descent_rate * elapsed
            } else {
                slow_from - settings.final_descent_rate * (elapsed - fast_time)
            };
            let z = z.max(-0.2);
            Setpoint::Position(Vector3::new(anchor.x, anchor.y, z))
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn at(z: f64) -> Vector3<f64> {
        Vector3::new(1.0, 2.0, z)
    }

    /// Armed, taken off and flying at 2 m at t = 1 s, fixes, commands and one peer fresh.
    fn flying() -> Failsafe {
        let mut f = Failsafe::new(FailsafeSettings::default());
        f.fix(0.0);
        f.control_command(0.0, 0);
        f.peer(0.0, 7);
        f.command(0.0, Command::Arm, &at(0.0), true).unwrap();
        f.command(0.0, Command::TakeOff, &at(0.0), true).unwrap();
        let mut changes = Vec::new();
        f.fix(1.0);
        f.control_command(1.0, 0);
        f.peer(1.0, 7);
        f.tick(1.0, &at(2.0), 0.0, &mut |c| changes.push(c));
        assert_eq!(f.mode(), Mode::Flying, "{changes:?}");
        f
    }

    fn tick(f: &mut Failsafe, t: f64, p: &Vector3<f64>, vz: f64) -> Vec<Transition> {
        let mut changes = Vec::new();
        f.tick(t, p, vz, &mut |c| changes.push(c));
        changes
    }

    /// Keeps fixes, commands and the peer fresh up to `t`.
    fn feed(f: &mut Failsafe, t: f64) {
        f.fix(t);
        f.control_command(t, 0);
        f.peer(t, 7);
    }

    #[test]
    fn the_normal_sequence_arms_takes_off_flies_lands_and_stops_the_motors() {
        let mut f = flying();
        assert_eq!(f.setpoint(1.0), Setpoint::Mission);
        let c = f.command(2.0, Command::Land, &at(2.0), true).unwrap();
        assert_eq!(
            (c.previous, c.mode, c.reaction),
            (Mode::Flying, Mode::Landing, Reaction::Land)
        );
        // The landing reference sinks at the descent rate from where it began.
        match f.setpoint(3.0) {
            Setpoint::Position(p) => assert!((p.z - 1.7).abs() < 1e-12 && p.x == 1.0),
            other => panic!("{other:?}"),
        }
        feed(&mut f, 8.0);
        assert!(
            tick(&mut f, 8.0, &at(0.3), -0.3).is_empty(),
            "still descending"
        );
        // Low and slow for the landed time: then the motors stop.
        assert!(tick(&mut f, 8.1, &at(0.02), -0.05).is_empty(), "not yet");
        f.control_command(8.6, 0);
        let done = tick(&mut f, 8.6, &at(0.02), -0.05);
        assert_eq!(done.last().map(|c| c.mode), Some(Mode::Landed));
        assert_eq!(f.setpoint(8.7), Setpoint::MotorsOff);
        // Landed → disarm is allowed, take-off is not.
        assert!(f.command(9.0, Command::TakeOff, &at(0.0), true).is_err());
        f.command(9.0, Command::Disarm, &at(0.0), true).unwrap();
        assert_eq!(f.mode(), Mode::Disarmed);
    }

    #[test]
    fn arming_needs_a_calibrated_estimator_and_a_recent_fix() {
        let mut f = Failsafe::new(FailsafeSettings::default());
        assert_eq!(
            f.command(0.0, Command::Arm, &at(0.0), true),
            Err(Refusal::NotReady("no recent position fix"))
        );
        f.fix(0.0);
        assert!(matches!(
            f.command(0.1, Command::Arm, &at(0.0), false),
            Err(Refusal::NotReady(_))
        ));
        assert!(f.command(0.2, Command::TakeOff, &at(0.0), true).is_err());
        assert_eq!(f.mode(), Mode::Disarmed);
        f.command(0.3, Command::Arm, &at(0.0), true).unwrap();
        assert_eq!(f.mode(), Mode::Armed);
        assert_eq!(f.setpoint(0.3), Setpoint::Idle);
    }

    #[test]
    fn losing_the_fixes_for_more_than_a_second_descends_where_they_stopped() {
        let mut f = flying();
        for k in 0..10 {
            let t = 1.0 + 0.1 * k as f64;
            f.control_command(t, 0);
            f.peer(t, 7);
            assert!(tick(&mut f, t, &at(2.0), 0.0).is_empty(), "t = {t}");
        }
        // The last fix was at t = 1.0; at 2.05 it is 1.05 s old.
        f.control_command(2.05, 0);
        f.peer(2.05, 7);
        let c = tick(&mut f, 2.05, &at(2.0), 0.0);
        assert_eq!(c.len(), 1, "{c:?}");
        assert_eq!(
            (c[0].mode, c[0].trigger, c[0].reaction),
            (Mode::Landing, Trigger::PositionLost, Reaction::Descend)
        );
        assert_eq!(c[0].detail, 1050);
        // Fixes coming back do not resume the mission: the vehicle keeps descending.
        feed(&mut f, 2.5);
        assert!(tick(&mut f, 2.5, &at(1.9), -0.3).is_empty());
        assert_eq!(f.mode(), Mode::Landing);
    }

    #[test]
    fn a_lost_peer_holds_the_position_until_it_is_back() {
        let mut f = flying();
        for k in 1..=10 {
            let t = 1.0 + 0.11 * k as f64;
            f.fix(t);
            f.control_command(t, 0);
            let c = tick(&mut f, t, &at(2.0), 0.0);
            if t - 1.0 > 1.0 {
                assert_eq!(c.len(), 1, "t = {t}: {c:?}");
                assert_eq!(
                    (c[0].mode, c[0].reaction, c[0].detail),
                    (Mode::Flying, Reaction::Hold, 7)
                );
            } else {
                assert!(c.is_empty(), "t = {t}: {c:?}");
            }
        }
        assert!(f.peer_lost(7));
        assert_eq!(f.setpoint(2.2), Setpoint::Position(at(2.0)));
        feed(&mut f, 2.3);
        let c = tick(&mut f, 2.3, &at(2.0), 0.0);
        assert_eq!(c.len(), 1);
        assert_eq!(
            (c[0].trigger, c[0].reaction),
            (Trigger::PeerLost, Reaction::None)
        );
        assert_eq!(f.setpoint(2.3), Setpoint::Mission);
    }

    #[test]
    fn a_silent_control_task_lands_on_the_fallback_and_a_restarted_one_rejoins() {
        let mut f = flying();
        f.fix(1.05);
        f.peer(1.05, 7);
        assert!(tick(&mut f, 1.05, &at(2.0), 0.0).is_empty());
        // Commands stopped at 1.0: noticed once 100 ms have passed.
        f.fix(1.11);
        f.peer(1.11, 7);
        let c = tick(&mut f, 1.11, &at(2.0), 0.0);
        assert_eq!(c.len(), 1, "{c:?}");
        assert_eq!(
            (c[0].mode, c[0].trigger, c[0].reaction),
            (Mode::Landing, Trigger::TaskGone, Reaction::Land)
        );
        assert!(!f.control_alive());
        feed(&mut f, 2.0);
        let c = tick(&mut f, 2.0, &at(1.8), -0.3);
        assert_eq!(c.len(), 1, "{c:?}");
        assert_eq!((c[0].mode, c[0].reaction), (Mode::Flying, Reaction::None));
        // Dead-node detection acts at once.
        f.control_dead();
        let c = tick(&mut f, 2.01, &at(1.8), 0.0);
        assert_eq!(c.first().map(|c| c.trigger), Some(Trigger::TaskGone));
    }

    #[test]
    fn a_deadline_miss_streak_lands_and_kill_stops_the_motors_in_any_mode() {
        let mut f = flying();
        f.fix(1.1);
        f.peer(1.1, 7);
        f.control_command(1.1, 4);
        assert!(tick(&mut f, 1.1, &at(2.0), 0.0).is_empty());
        f.control_command(1.12, 5);
        let c = tick(&mut f, 1.12, &at(2.0), 0.0);
        assert_eq!(
            (c[0].trigger, c[0].reaction, c[0].detail),
            (Trigger::DeadlineMisses, Reaction::Land, 5)
        );
        let k = f.command(1.2, Command::Kill, &at(1.9), true).unwrap();
        assert_eq!(
            (k.mode, k.reaction, k.trigger),
            (Mode::Disarmed, Reaction::MotorsOff, Trigger::OperatorKill)
        );
        assert_eq!(f.setpoint(1.2), Setpoint::MotorsOff);
        // Nothing re-arms it by itself.
        feed(&mut f, 5.0);
        assert!(tick(&mut f, 5.0, &at(1.0), 0.0).is_empty());
        assert_eq!(f.mode(), Mode::Disarmed);
    }

    #[test]
    fn a_lesser_trigger_does_not_override_a_landing() {
        let mut f = flying();
        f.command(1.0, Command::Land, &at(2.0), true).unwrap();
        // Fixes and the peer go silent, commands stay: nothing but the landing.
        for k in 1..30 {
            let t = 1.0 + 0.1 * k as f64;
            f.control_command(t, 0);
            let c = tick(&mut f, t, &at(2.0 - 0.03 * k as f64), -0.3);
            assert!(
                c.iter()
                    .all(|c| c.mode == Mode::Landing && c.reaction >= Reaction::Land),
                "{c:?}"
            );
        }
    }

    #[test]
    fn the_setpoint_never_contains_nan() {
        let s = FailsafeSettings::default();
        for elapsed in [f64::NAN, f64::INFINITY, -1.0, 0.0, 1e9] {
            if let Setpoint::Position(p) =
                setpoint(Mode::Landing, Reaction::Land, &at(2.0), elapsed, &s)
            {
                assert!(p.iter().all(|v| v.is_finite()) && p.z >= -0.2);
            }
        }
    }
}
