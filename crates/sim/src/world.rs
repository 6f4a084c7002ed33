//! The simulated world without the flight software: the vehicles' plants, their sensors and the
//! tethered payload, advanced one plant step at a time.
//!
//! [`crate::run`] drives it in lockstep with the autopilots (deterministic, faster than real
//! time); the `flight sil` mode drives it on a real-time clock, with the motor commands coming
//! from the vehicles' task processes and the measurements going back to them. Both see the
//! same physics: each [`World::step`]
//!
//! 1. integrates every vehicle over h with the scenario's disturbance plus the tether force of
//!    the previous payload step (3.36, the two-way coupling of [`crate::payload`]);
//! 2. moves the tether anchors to the vehicles and steps the payload;
//! 3. samples the sensors at the state reached at the end of the step, at their rates.

use crate::SimError;
use crate::gusts::GustField;
use crate::payload::PayloadWorld;
use crate::plant::{GroundContact, Plant};
use crate::scenario::Scenario;
use crate::sensors::{Measurement, Sensors};
use nalgebra::Vector3;

/// What a plant step produced, handed to the caller as it happens.
// Passed by value to a callback, never stored in bulk: boxing the measurement would allocate
// per sample on the real-time path.
#[allow(clippy::large_enum_variant)]
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum WorldOutput {
    /// A vehicle reached the ground from the air.
    Contact(GroundContact),
    /// A sensor of vehicle `.0` delivered a measurement.
    Measurement(usize, Measurement),
}

/// The total external force on vehicle `i` at `t` \[N, world frame\]: the scenario's
/// disturbance windows, its gusts and the tether's pull.
fn external_force(
    scenario: &Scenario,
    gusts: Option<&GustField>,
    tether: &Vector3<f64>,
    i: usize,
    t: f64,
) -> Vector3<f64> {
    let gust = gusts.map_or_else(Vector3::zeros, |field| field.force(i, t));
    scenario.disturbance_at(i, t) + gust + tether
}

/// The plants, sensors and payload of a scenario.
pub struct World<'a> {
    scenario: &'a Scenario,
    plants: Vec<Plant>,
    sensors: Vec<Sensors>,
    payload: Option<PayloadWorld>,
    tether_forces: Vec<Vector3<f64>>,
    /// The scenario's turbulence, drawn for the whole run ([`crate::gusts`]).
    gusts: Option<GustField>,
    /// Reused every plant step: the tether ends at the vehicles.
    agent_positions: Vec<Vector3<f64>>,
    imu_every: Option<usize>,
    uwb_every: Option<usize>,
    /// Per vehicle, the vertical speed a touchdown stopped since the last IMU sample \[m/s\]:
    /// the accelerometer reads the stop as the mean acceleration over its sample period.
    touchdown_impulse: Vec<f64>,
    h: f64,
    step: usize,
}

impl<'a> World<'a> {
    /// The world of `scenario` at t = 0: vehicles at their initial states, the payload (if any)
    /// at rest in its static equilibrium, its tether forces already acting (S8).
    pub fn new(scenario: &'a Scenario) -> Result<Self, SimError> {
        let n = scenario.vehicles.len();
        let h = scenario.plant_dt();
        let plants: Vec<Plant> = (0..n)
            .map(|i| {
                Plant::new(
                    i,
                    scenario.vehicles[i].params,
                    scenario.initial_state(i),
                    h,
                    scenario.motor_time_constant,
                )
            })
            .collect();
        let sensors = (0..n)
            .map(|i| Sensors::new(scenario.sensors.clone(), scenario.seed, i))
            .collect();
        // Sensor periods in plant steps (validated to be whole numbers).
        let every = |rate: Option<f64>| {
            rate.map(|r| (scenario.plant_rate_hz / r).round().max(1.0) as usize)
        };
        let payload = match &scenario.payload {
            None => None,
            Some(p) => {
                let agents: Vec<Vector3<f64>> = plants
                    .iter()
                    .map(|p| p.state().fixed_rows::<3>(0).into_owned())
                    .collect();
                Some(
                    PayloadWorld::new(
                        p.body.clone(),
                        &p.initial_pose,
                        &agents,
                        scenario.vehicles[0].params.gravity,
                        h,
                        p.solver_iterations,
                    )
                    .map_err(|message| crate::MissionError::Invalid {
                        origin: format!("`{}`", scenario.name),
                        field: "payload".to_string(),
                        message,
                    })?,
                )
            }
        };
        let tether_forces = payload.as_ref().map_or_else(
            || vec![Vector3::<f64>::zeros(); n],
            |w| w.forces_on_agents(),
        );
        Ok(Self {
            scenario,
            plants,
            sensors,
            payload,
            tether_forces,
            gusts: scenario.gusts.as_ref().map(|gusts| {
                // Every plant step of the run (and one more): the series repeats past it.
                let steps = (scenario.duration / h).ceil() as usize + 1;
                GustField::new(gusts, n, steps, h, scenario.seed)
            }),
            agent_positions: vec![Vector3::zeros(); n],
            touchdown_impulse: vec![0.0; n],
            imu_every: every(scenario.sensors.imu.as_ref().map(|c| c.rate_hz)),
            uwb_every: every(scenario.sensors.uwb.as_ref().map(|c| c.rate_hz)),
            h,
            step: 0,
        })
    }

    /// The scenario.
    pub fn scenario(&self) -> &'a Scenario {
        self.scenario
    }

    /// The vehicles' plants, in scenario order.
    pub fn plants(&self) -> &[Plant] {
        &self.plants
    }

    /// The plants, to give them commands ([`Plant::command`]).
    pub fn plants_mut(&mut self) -> &mut [Plant] {
        &mut self.plants
    }

    /// The payload, with a scenario payload.
    pub fn payload(&self) -> Option<&PayloadWorld> {
        self.payload.as_ref()
    }

    /// The tether force on each vehicle from the last payload step \[N, world frame\] (zero
    /// without a payload).
    pub fn tether_forces(&self) -> &[Vector3<f64>] {
        &self.tether_forces
    }

    /// The total external force on vehicle `i` at `t`: the scenario's disturbance, its gusts
    /// and the tether \[N, world frame\].
    pub fn disturbance(&self, i: usize, t: f64) -> Vector3<f64> {
        external_force(
            self.scenario,
            self.gusts.as_ref(),
            &self.tether_forces[i],
            i,
            t,
        )
    }

    /// Plant steps taken.
    pub fn steps(&self) -> usize {
        self.step
    }

    /// Simulated time \[s\]: steps × h.
    pub fn time(&self) -> f64 {
        self.step as f64 * self.h
    }

    /// The plant step h \[s\].
    pub fn dt(&self) -> f64 {
        self.h
    }

    /// Advances one plant step (module docs); `output` receives the ground contacts and the
    /// measurements of the step, in vehicle order.
    pub fn step(&mut self, output: &mut dyn FnMut(WorldOutput)) -> Result<(), SimError> {
        let step = self.step;
        let tp = step as f64 * self.h;
        let faults = &self.scenario.faults;
        for (i, plant) in self.plants.iter_mut().enumerate() {
            if !faults.is_empty() {
                let mut factors = [1.0; 4];
                for kind in crate::faults::active(faults, i, tp) {
                    if let crate::FaultKind::MotorLoss {
                        motor,
                        thrust_factor,
                    } = *kind
                    {
                        factors[motor] *= thrust_factor;
                    }
                }
                plant.set_thrust_factors(factors);
            }
            // (not `self.disturbance`: the plants are borrowed mutably here)
            let tether = &self.tether_forces[i];
            let d = external_force(self.scenario, self.gusts.as_ref(), tether, i, tp);
            if let Some(contact) = plant.step(&d)? {
                self.touchdown_impulse[i] += contact.impact_speed;
                output(WorldOutput::Contact(contact));
            }
        }
        if let Some(world) = &mut self.payload {
            for (position, plant) in self.agent_positions.iter_mut().zip(&self.plants) {
                *position = plant.state().fixed_rows::<3>(0).into_owned();
            }
            world.step(&self.agent_positions);
            world.forces_on_agents_into(&mut self.tether_forces);
        }
        self.step += 1;
        // Sensors sample the state reached at the end of this plant step.
        let t_end = self.step as f64 * self.h;
        for (i, plant) in self.plants.iter().enumerate() {
            if self.imu_every.is_some_and(|e| self.step.is_multiple_of(e)) {
                let state = *plant.state();
                let params = *plant.params();
                let input = plant.input();
                let d = self.disturbance(i, t_end);
                let derivative = model::dynamics::derivative(&params, &state, &input, &d);
                let mut acceleration = Vector3::new(derivative[3], derivative[4], derivative[5]);
                // Resting on the ground, the ground pushes back (the plant resets the position
                // instead of applying that force): the accelerometer reads it.
                if plant.on_ground() && state[2] <= 0.0 {
                    acceleration.z = acceleration.z.max(0.0);
                }
                // A touchdown since the last sample: the ground stopped the descent within it.
                if let Some(every) = self.imu_every {
                    let period = every as f64 * self.h;
                    acceleration.z += std::mem::take(&mut self.touchdown_impulse[i]) / period;
                }
                // A faulty sample is still drawn, so the noise after the fault is the same as
                // in the run without it.
                if let Some(mut sample) =
                    self.sensors[i].imu(t_end, &state, &acceleration, params.gravity)
                    && imu_faults(faults, i, &mut sample, &self.sensors[i], params.gravity)
                {
                    output(WorldOutput::Measurement(i, Measurement::Imu(sample)));
                }
            }
            if self.uwb_every.is_some_and(|e| self.step.is_multiple_of(e)) {
                let position = plant.state().fixed_rows::<3>(0).into_owned();
                if let Some(mut fix) = self.sensors[i].ranges(t_end, &position)
                    && range_faults(faults, i, &mut fix, self.step)
                {
                    output(WorldOutput::Measurement(i, Measurement::Ranges(fix)));
                }
            }
        }
        Ok(())
    }
}

/// Applies the IMU faults of vehicle `i` at the sample's time; false: the sample is lost.
fn imu_faults(
    faults: &[crate::Fault],
    i: usize,
    sample: &mut crate::ImuSample,
    sensors: &Sensors,
    gravity: f64,
) -> bool {
    use crate::FaultKind;
    for kind in crate::faults::active(faults, i, sample.t) {
        match kind {
            FaultKind::ImuDropout => return false,
            FaultKind::ImuNan => {
                sample.gyro.fill(f64::NAN);
                sample.accel.fill(f64::NAN);
                if let Some(mag) = &mut sample.mag {
                    mag.fill(f64::NAN);
                }
            }
            FaultKind::AccelSaturation => {
                let range_g = sensors
                    .config()
                    .imu
                    .as_ref()
                    .map_or(2.0, |c| c.accel_range_g);
                let limit = range_g * gravity;
                for axis in 0..3 {
                    sample.accel[axis] = limit.copysign(sample.accel[axis]);
                }
                sample.accel_saturated = [true; 3];
            }
            _ => {}
        }
    }
    true
}

/// Applies the UWB faults of vehicle `i` at the fix's time (`step`: the plant step, which
/// picks the corrupted anchor); false: the fix is lost.
fn range_faults(
    faults: &[crate::Fault],
    i: usize,
    fix: &mut crate::RangeSample,
    step: usize,
) -> bool {
    use crate::FaultKind;
    for kind in crate::faults::active(faults, i, fix.t) {
        match *kind {
            FaultKind::FixLoss => return false,
            FaultKind::UwbOutliers { magnitude } if fix.count > 0 => {
                fix.ranges[step % fix.count] += magnitude;
            }
            _ => {}
        }
    }
    true
}
