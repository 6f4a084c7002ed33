//! One vehicle's plant: the full nonlinear model (3.11)–(3.22) from [`model::dynamics`],
//! integrated by classic RK4 at a fixed step, with the actuator chain
//! `command → clamp to [pwm_min, pwm_max] → first-order motor lag → thrust and torques (3.9)`,
//! an external world-frame force (the D of (3.1)) and a flat ground at z = 0.

use crate::SimError;
use model::{Input, Params, Pwm, State};
use nalgebra::Vector3;

/// A vehicle touching the ground after being airborne.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct GroundContact {
    /// Time at the end of the plant step in which the ground was reached \[s\].
    pub t: f64,
    /// Index of the vehicle.
    pub vehicle: usize,
    /// Downward speed removed on contact \[m/s\] (≥ 0).
    pub impact_speed: f64,
}

/// What became of one PWM command.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CommandReport {
    /// The command as held on the motors' input: clamped, non-finite entries at `pwm_min`.
    pub applied: Pwm,
    /// Per motor: the command was outside `[pwm_min, pwm_max]` or not finite.
    pub clipped: [bool; 4],
}

impl CommandReport {
    /// Whether any motor command was outside the range (or not finite).
    pub fn out_of_range(&self) -> bool {
        self.clipped.iter().any(|&c| c)
    }
}

/// One quadcopter's plant.
#[derive(Clone, Debug)]
pub struct Plant {
    vehicle: usize,
    params: Params,
    state: State,
    dt: f64,
    motor_time_constant: f64,
    /// The clamped command, held between control steps.
    command: Pwm,
    /// The PWM the motors actually run at (equal to `command` without motor lag).
    motors: Pwm,
    on_ground: bool,
    steps: u64,
    out_of_range_commands: usize,
    /// √ of each motor's thrust factor (1 = healthy; a `motor_loss` fault lowers it): thrust
    /// and torque go with PWM², so the PWM is scaled by the root.
    motor_health: Pwm,
}

impl Plant {
    /// A plant for vehicle number `vehicle` (used in errors and events) at `initial` state,
    /// integrated with step `dt` \[s\], with motor time constant `motor_time_constant` \[s\]
    /// (0 = no lag). The motors start at the hover PWM, as if the vehicle had been hovering.
    /// `params` are assumed validated ([`Params::validate`]); `dt > 0`, `motor_time_constant ≥ 0`.
    pub fn new(
        vehicle: usize,
        params: Params,
        initial: State,
        dt: f64,
        motor_time_constant: f64,
    ) -> Self {
        let hover = Pwm::repeat(params.hover_pwm().clamp(params.pwm_min, params.pwm_max));
        Self {
            vehicle,
            params,
            state: initial,
            dt,
            motor_time_constant: motor_time_constant.max(0.0),
            command: hover,
            motors: hover,
            on_ground: initial[2] <= 0.0,
            steps: 0,
            out_of_range_commands: 0,
            motor_health: Pwm::repeat(1.0),
        }
    }

    /// Each motor's fraction of its nominal thrust (and drag torque), in (0, 1] (a
    /// `motor_loss` fault). Values outside are clamped; the default is all 1.
    pub fn set_thrust_factors(&mut self, factors: [f64; 4]) {
        for (health, f) in self.motor_health.iter_mut().zip(factors) {
            let f = if f.is_finite() {
                f.clamp(1e-6, 1.0)
            } else {
                1.0
            };
            *health = f.sqrt();
        }
    }

    /// The current state.
    pub fn state(&self) -> &State {
        &self.state
    }

    /// Overwrites the state (tests, resets).
    pub fn set_state(&mut self, state: State) {
        self.state = state;
    }

    /// The vehicle's parameters.
    pub fn params(&self) -> &Params {
        &self.params
    }

    /// The integration step \[s\].
    pub fn dt(&self) -> f64 {
        self.dt
    }

    /// Time since construction \[s\] (number of steps × dt).
    pub fn time(&self) -> f64 {
        self.steps as f64 * self.dt
    }

    /// The held (clamped) command.
    pub fn command_pwm(&self) -> Pwm {
        self.command
    }

    /// The PWM the motors run at now (lags the command when the motor time constant is > 0).
    pub fn motor_pwm(&self) -> Pwm {
        self.motors
    }

    /// Sets the motors' PWM directly (initial conditions of tests), clamped to the range.
    pub fn set_motor_pwm(&mut self, pwm: Pwm) {
        self.motors = pwm.map(|v| self.clamp(v));
    }

    /// How many commands had at least one motor outside `[pwm_min, pwm_max]` or not finite.
    pub fn out_of_range_commands(&self) -> usize {
        self.out_of_range_commands
    }

    /// Whether the vehicle rests on (or last touched) the ground and has not left it since.
    pub fn on_ground(&self) -> bool {
        self.on_ground
    }

    fn clamp(&self, v: f64) -> f64 {
        if v.is_finite() {
            v.clamp(self.params.pwm_min, self.params.pwm_max)
        } else {
            self.params.pwm_min
        }
    }

    /// Takes a new PWM command \[%\]: each motor is clamped to `[pwm_min, pwm_max]`, a non-finite
    /// entry is treated as `pwm_min`; out-of-range commands are counted. Held until the next one.
    pub fn command(&mut self, pwm: &Pwm) -> CommandReport {
        let (lo, hi) = (self.params.pwm_min, self.params.pwm_max);
        let mut clipped = [false; 4];
        let mut applied = Pwm::zeros();
        for i in 0..4 {
            let v = pwm[i];
            clipped[i] = !(lo..=hi).contains(&v);
            applied[i] = self.clamp(v);
        }
        let report = CommandReport { applied, clipped };
        if report.out_of_range() {
            self.out_of_range_commands += 1;
        }
        self.command = applied;
        if self.motor_time_constant == 0.0 {
            self.motors = applied;
        }
        report
    }

    /// Whether the applied command has a motor at a limit or was clipped: the actuators are
    /// saturated.
    pub fn is_saturated(&self, report: &CommandReport) -> bool {
        report.out_of_range()
            || report
                .applied
                .iter()
                .any(|&v| v <= self.params.pwm_min || v >= self.params.pwm_max)
    }

    /// Motor PWM `s` seconds into the current step: the exact solution of the first-order lag
    /// `τ u̇ = c − u` under the held command `c`.
    fn motors_at(&self, s: f64) -> Pwm {
        if self.motor_time_constant == 0.0 {
            return self.command;
        }
        let decay = (-s / self.motor_time_constant).exp();
        self.command + (self.motors - self.command) * decay
    }

    /// Thrust and torques the motors produce now (with their thrust factors).
    pub fn input(&self) -> Input {
        let effective = self.motors.component_mul(&self.motor_health);
        model::mixer::thrust_torque(&self.params, &effective)
    }

    fn input_at(&self, s: f64) -> Input {
        // × 1.0 on healthy motors is exact: fault-free runs are unchanged bit for bit.
        let effective = self.motors_at(s).component_mul(&self.motor_health);
        model::mixer::thrust_torque(&self.params, &effective)
    }

    /// Advances one step of `dt` under external force `d` \[N, world frame\] (constant over the
    /// step). Returns the ground contact when the vehicle reached the ground from the air.
    /// A non-finite resulting state is an error (the state is left at its last finite value).
    pub fn step(&mut self, d: &Vector3<f64>) -> Result<Option<GroundContact>, SimError> {
        let h = self.dt;
        let p = &self.params;
        let x = self.state;
        let (u0, um, u1) = (self.input_at(0.0), self.input_at(0.5 * h), self.input_at(h));
        let k1 = model::dynamics::derivative(p, &x, &u0, d);
        let k2 = model::dynamics::derivative(p, &(x + k1 * (0.5 * h)), &um, d);
        let k3 = model::dynamics::derivative(p, &(x + k2 * (0.5 * h)), &um, d);
        let k4 = model::dynamics::derivative(p, &(x + k3 * h), &u1, d);
        let mut next = x + (k1 + k2 * 2.0 + k3 * 2.0 + k4) * (h / 6.0);
        let t = (self.steps + 1) as f64 * h;
        if !next.iter().all(|v| v.is_finite()) {
            let mut last_finite = [0.0; 12];
            last_finite.copy_from_slice(x.as_slice());
            return Err(SimError::NonFiniteState {
                vehicle: self.vehicle,
                t,
                last_finite,
            });
        }
        self.motors = self.motors_at(h);
        self.steps += 1;
        let mut contact = None;
        if next[2] < 0.0 {
            // Pressed onto flat ground (the thrust does not carry the weight): the ground
            // carries it, its friction stops the sliding and the turning, and the feet level
            // it (docs/deviations.md S3). Without this a landed vehicle kept its touchdown
            // velocity and rates, motors off: it slid and rolled over on the ground.
            let impact_speed = (-next[5]).max(0.0);
            next[2] = 0.0;
            next[5] = next[5].max(0.0);
            for i in [3, 4, 6, 7, 9, 10, 11] {
                next[i] = 0.0;
            }
            if !self.on_ground {
                contact = Some(GroundContact {
                    t,
                    vehicle: self.vehicle,
                    impact_speed,
                });
            }
            self.on_ground = true;
        } else if next[2] > 0.0 {
            self.on_ground = false;
        }
        self.state = next;
        Ok(contact)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn hovering(z: f64, dt: f64, tau: f64) -> Plant {
        let params = Params::default();
        let (x, _) = model::dynamics::hover(&params, Vector3::new(0.3, -0.2, z), 0.4);
        Plant::new(0, params, x, dt, tau)
    }

    #[test]
    fn hover_pwm_holds_a_hovering_vehicle_for_10_s() {
        let mut plant = hovering(2.0, 1.0 / 400.0, 0.0);
        let start = *plant.state();
        let hover = plant.params().hover_pwm();
        let report = plant.command(&Pwm::repeat(hover));
        assert!(!report.out_of_range());
        for _ in 0..4000 {
            assert_eq!(plant.step(&Vector3::zeros()).unwrap(), None);
        }
        let drift = (plant.state().fixed_rows::<3>(0) - start.fixed_rows::<3>(0)).norm();
        assert!(drift < 1e-9, "drift {drift}");
        assert!((plant.time() - 10.0).abs() < 1e-12);
    }

    #[test]
    fn free_fall_matches_the_analytic_solution_with_drag() {
        let mut plant = hovering(1000.0, 1.0 / 400.0, 0.0);
        let p = *plant.params();
        plant.command(&Pwm::zeros());
        let (m, g, kd) = (p.mass, p.gravity, p.air_friction);
        for _ in 0..1200 {
            plant.step(&Vector3::zeros()).unwrap();
        }
        let t = plant.time();
        let v = -(m * g / kd) * (1.0 - (-kd * t / m).exp());
        // z(t) = z0 − (m g / k_d) (t − (m / k_d)(1 − e^{−k_d t / m}))
        let z = 1000.0 - (m * g / kd) * (t - (m / kd) * (1.0 - (-kd * t / m).exp()));
        assert!(
            (plant.state()[5] - v).abs() < 1e-6,
            "{} vs {v}",
            plant.state()[5]
        );
        assert!(
            (plant.state()[2] - z).abs() < 1e-6,
            "{} vs {z}",
            plant.state()[2]
        );
        assert!(plant.state()[3].abs() < 1e-12 && plant.state()[4].abs() < 1e-12);
    }

    /// Final state after 1 s of an attitude-and-translation manoeuvre at step `dt`.
    fn manoeuvre(dt: f64) -> State {
        let params = Params::default();
        let mut x = State::zeros();
        x[2] = 50.0;
        x[3] = 0.5;
        x[6] = 0.1;
        x[7] = -0.05;
        x[9] = 0.8;
        x[10] = -0.5;
        x[11] = 0.3;
        let mut plant = Plant::new(0, params, x, dt, 0.0);
        let hover = params.hover_pwm();
        plant.command(&Pwm::new(
            hover + 2.0,
            hover - 1.0,
            hover - 1.5,
            hover + 1.2,
        ));
        let steps = (1.0 / dt).round() as usize;
        for _ in 0..steps {
            plant.step(&Vector3::new(0.2, -0.1, 0.05)).unwrap();
        }
        *plant.state()
    }

    #[test]
    fn rk4_error_falls_about_16_times_when_dt_halves() {
        let reference = manoeuvre(1.0 / 6400.0);
        let coarse = (manoeuvre(1.0 / 100.0) - reference).norm();
        let fine = (manoeuvre(1.0 / 200.0) - reference).norm();
        let ratio = coarse / fine;
        assert!(coarse > 1e-12, "coarse error {coarse} too small to measure");
        assert!(
            (12.0..20.0).contains(&ratio),
            "ratio {ratio} ({coarse} / {fine})"
        );
    }

    #[test]
    fn motor_lag_reaches_63_percent_after_one_time_constant() {
        let tau = 0.05;
        let mut plant = hovering(20.0, 1.0 / 400.0, tau);
        plant.set_motor_pwm(Pwm::repeat(40.0));
        plant.command(&Pwm::repeat(60.0));
        assert_eq!(plant.motor_pwm(), Pwm::repeat(40.0));
        for _ in 0..20 {
            plant.step(&Vector3::zeros()).unwrap();
        }
        let fraction = (plant.motor_pwm()[0] - 40.0) / 20.0;
        assert!(
            (fraction - (1.0 - (-1.0f64).exp())).abs() < 1e-12,
            "{fraction}"
        );
        assert!((fraction - 0.632).abs() < 1e-3);
    }

    #[test]
    fn no_lag_applies_the_command_at_once() {
        let mut plant = hovering(2.0, 1.0 / 400.0, 0.0);
        plant.command(&Pwm::repeat(30.0));
        assert_eq!(plant.motor_pwm(), Pwm::repeat(30.0));
    }

    #[test]
    fn a_vehicle_resting_on_the_ground_neither_slides_nor_turns() {
        let params = Params::default();
        let mut x = model::State::zeros();
        x[3] = 0.4; // sliding in at touchdown
        x[6] = 0.2; // tilted
        x[9] = 1.0; // rolling
        x[11] = 0.5; // turning
        let mut plant = Plant::new(0, params, x, 1.0 / 400.0, 0.0);
        plant.command(&Pwm::zeros());
        for _ in 0..400 {
            plant.step(&Vector3::zeros()).unwrap();
        }
        let s = plant.state();
        assert!(plant.on_ground());
        assert_eq!((s[2], s[3], s[4], s[5]), (0.0, 0.0, 0.0, 0.0));
        assert_eq!((s[6], s[7], s[9], s[10], s[11]), (0.0, 0.0, 0.0, 0.0, 0.0));
        assert!(s[0].abs() < 0.01, "slid {} m", s[0]);
    }

    #[test]
    fn ground_contact_is_recorded_with_impact_speed_once() {
        let mut plant = hovering(0.5, 1.0 / 400.0, 0.0);
        plant.command(&Pwm::zeros());
        let mut contacts = Vec::new();
        for _ in 0..800 {
            if let Some(c) = plant.step(&Vector3::zeros()).unwrap() {
                contacts.push(c);
            }
            assert!(plant.state()[2] >= 0.0);
        }
        assert_eq!(contacts.len(), 1, "{contacts:?}");
        let c = contacts[0];
        // Falling 0.5 m: about √(2 g h) ≈ 3.13 m/s, a little less with drag.
        assert!(
            (c.impact_speed - (2.0 * 9.81 * 0.5f64).sqrt()).abs() < 0.05,
            "{c:?}"
        );
        assert!(c.t > 0.3 && c.t < 0.33, "{c:?}");
        assert_eq!(plant.state()[2], 0.0);
        assert!(plant.state()[5] >= 0.0);
        assert!(plant.on_ground());
    }

    #[test]
    fn non_finite_and_out_of_range_commands_are_clamped_and_counted() {
        let mut plant = hovering(2.0, 1.0 / 400.0, 0.0);
        let report = plant.command(&Pwm::new(f64::NAN, 120.0, -5.0, 50.0));
        assert_eq!(report.applied, Pwm::new(0.0, 100.0, 0.0, 50.0));
        assert_eq!(report.clipped, [true, true, true, false]);
        assert!(plant.is_saturated(&report));
        assert_eq!(plant.out_of_range_commands(), 1);
        plant.command(&Pwm::new(50.0, f64::INFINITY, 50.0, 50.0));
        assert_eq!(plant.out_of_range_commands(), 2);
        assert_eq!(plant.command_pwm()[1], 0.0);
        plant.command(&Pwm::repeat(50.0));
        assert_eq!(plant.out_of_range_commands(), 2);
        plant.step(&Vector3::zeros()).unwrap();
        assert!(plant.state().iter().all(|v| v.is_finite()));
    }

    #[test]
    fn non_finite_state_is_a_typed_error() {
        let mut plant = hovering(2.0, 1.0 / 400.0, 0.0);
        let err = plant.step(&Vector3::new(f64::NAN, 0.0, 0.0)).unwrap_err();
        match err {
            SimError::NonFiniteState { vehicle, t, .. } => {
                assert_eq!(vehicle, 0);
                assert!((t - 1.0 / 400.0).abs() < 1e-15);
            }
            other => panic!("{other:?}"),
        }
        assert!(plant.state().iter().all(|v| v.is_finite()));
    }
}
