//! Turbulence: a random force on every vehicle, the same statistics for all, independent
//! between vehicles and axes (`[gusts]` in a scenario; not in the thesis).
//!
//! Each axis of each vehicle's force is a first-order Gauss–Markov (Ornstein–Uhlenbeck)
//! process with stationary standard deviation σ and correlation time τ — the simplest model
//! of gusts with a finite bandwidth, and the one a Dryden spectrum reduces to in one
//! dimension. It is sampled exactly at the plant step h:
//!
//! ```text
//! f_{k+1} = a f_k + σ √(1 − a²) w_k,   a = e^{−h/τ},   w_k ~ N(0, 1),   f_0 ~ N(0, σ²)
//! ```
//!
//! so the series is stationary from t = 0 whatever h. The series of a run is drawn once, when
//! its world is made ([`GustField::new`]), from the scenario's seed in a stream of its own (the
//! sensors' noise does not change when gusts are added): the force is then a function of
//! time, read alike by the plant step, the accelerometer and the run's recorded disturbance.
//! Past the scenario's duration (a SIL flight that goes on) the series repeats.

use crate::sensors::gaussian;
use nalgebra::Vector3;
use rand::SeedableRng;
use rand::rngs::SmallRng;

pub use mission::gusts::Gusts;

/// The gust force of every vehicle at every plant step of a run.
#[derive(Clone, Debug)]
pub struct GustField {
    /// Per vehicle, the force at plant step k \[N, world frame\].
    series: Vec<Vec<Vector3<f64>>>,
    h: f64,
}

impl GustField {
    /// Draws the forces of `vehicles` vehicles for `steps` plant steps of length `h` \[s\],
    /// from `seed`.
    pub fn new(gusts: &Gusts, vehicles: usize, steps: usize, h: f64, seed: u64) -> Self {
        let a = (-h / gusts.time_constant).exp();
        let drive = (1.0 - a * a).max(0.0).sqrt();
        let sigma = Vector3::from(gusts.std);
        let series = (0..vehicles)
            .map(|vehicle| {
                let stream = seed
                    .wrapping_mul(0x9E37_79B9_7F4A_7C15)
                    .wrapping_add(vehicle as u64 + 1)
                    ^ 0x6775_7374_735F_6F75; // "gusts_ou": apart from the sensors' streams
                let mut rng = SmallRng::seed_from_u64(stream);
                let mut white = || Vector3::from_fn(|_, _| gaussian(&mut rng));
                let mut force = sigma.component_mul(&white());
                let mut forces = Vec::with_capacity(steps.max(1));
                for _ in 0..steps.max(1) {
                    forces.push(force);
                    force = a * force + drive * sigma.component_mul(&white());
                }
                forces
            })
            .collect();
        Self { series, h }
    }

    /// The gust force on vehicle `vehicle` at time `t` \[s\]: the value of the plant step
    /// containing `t`, repeating past the end of the series.
    pub fn force(&self, vehicle: usize, t: f64) -> Vector3<f64> {
        let Some(forces) = self.series.get(vehicle) else {
            return Vector3::zeros();
        };
        let step = (t / self.h + 1e-9).floor();
        if !(step >= 0.0) || forces.is_empty() {
            return Vector3::zeros();
        }
        forces[(step as usize) % forces.len()]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn field(std: [f64; 3], tau: f64, steps: usize, seed: u64) -> GustField {
        let gusts = Gusts {
            std,
            time_constant: tau,
        };
        GustField::new(&gusts, 2, steps, 1.0 / 400.0, seed)
    }

    #[test]
    fn forces_have_the_configured_deviation_and_correlation_time() {
        let (h, tau, steps) = (1.0 / 400.0, 0.5, 400 * 2000);
        let f = field([0.1, 0.05, 0.0], tau, steps, 3);
        let xs: Vec<f64> = f.series[0].iter().map(|v| v.x).collect();
        let mean = xs.iter().sum::<f64>() / xs.len() as f64;
        let var = xs.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / xs.len() as f64;
        assert!((var.sqrt() - 0.1).abs() < 0.01, "σx {}", var.sqrt());
        let ys: Vec<f64> = f.series[0].iter().map(|v| v.y).collect();
        let var_y = ys.iter().map(|y| y * y).sum::<f64>() / ys.len() as f64;
        assert!((var_y.sqrt() - 0.05).abs() < 0.005, "σy {}", var_y.sqrt());
        assert!(f.series[0].iter().all(|v| v.z == 0.0));
        // Autocorrelation at lag τ: e^{−1}.
        let lag = (tau / h) as usize;
        let c = xs
            .iter()
            .zip(&xs[lag..])
            .map(|(a, b)| (a - mean) * (b - mean))
            .sum::<f64>()
            / (xs.len() - lag) as f64;
        assert!((c / var - (-1.0f64).exp()).abs() < 0.05, "ρ(τ) {}", c / var);
    }

    #[test]
    fn vehicles_are_independent_and_a_seed_repeats_its_run() {
        let (a, b) = (field([0.1; 3], 0.2, 4000, 7), field([0.1; 3], 0.2, 4000, 7));
        assert_eq!(a.series, b.series);
        let other = field([0.1; 3], 0.2, 4000, 8);
        assert_ne!(a.series[0], other.series[0]);
        let (v0, v1) = (&a.series[0], &a.series[1]);
        let cross = v0.iter().zip(v1).map(|(p, q)| p.x * q.x).sum::<f64>() / v0.len() as f64;
        assert!(cross.abs() < 0.1 * 0.1 * 0.2, "cross-correlation {cross}");
    }

    #[test]
    fn the_force_is_held_over_a_plant_step_and_repeats_past_the_end() {
        let f = field([0.1; 3], 0.2, 100, 1);
        let h = 1.0 / 400.0;
        assert_eq!(f.force(0, 3.0 * h), f.series[0][3]);
        assert_eq!(f.force(0, 3.5 * h), f.series[0][3]);
        assert_eq!(f.force(1, 100.0 * h + 2.0 * h), f.series[1][2]);
        assert_eq!(f.force(5, 0.0), Vector3::zeros());
        assert_eq!(f.force(0, f64::NAN), Vector3::zeros());
        assert_eq!(f.force(0, -1.0), Vector3::zeros());
    }

    #[test]
    fn bad_settings_are_refused_by_name() {
        let bad_std = Gusts {
            std: [0.1, -0.1, 0.0],
            time_constant: 1.0,
        };
        assert_eq!(bad_std.check().unwrap_err().0, "gusts.std");
        let bad_tau = Gusts {
            std: [0.1; 3],
            time_constant: 0.0,
        };
        assert_eq!(bad_tau.check().unwrap_err().0, "gusts.time_constant");
        let nan = Gusts {
            std: [f64::NAN, 0.0, 0.0],
            time_constant: 1.0,
        };
        assert!(nan.check().is_err());
    }
}
