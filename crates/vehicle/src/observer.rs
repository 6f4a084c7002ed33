//! Output feedback: the state observer between the simulated (or real) sensors and the
//! cascade, after thesis 3.4–3.5 and 4.2.1.
//!
//! Per IMU sample (nominally 100 Hz, the thesis' sensor task):
//!
//! 1. start-up: the first [`ObserverSettings::calibration_samples`] steady samples (a saturated
//!    sample or a thrust change restarts the count) feed Madgwick's
//!    [`GyroBiasCalibrator`]; when it is complete the bias is set. If the rest detector refuses
//!    (the vehicle moved) the bias stays zero and [`ObserverStats::calibration_refused`] is set.
//!    With [`ObserverSettings::level_at_calibration`] roll and pitch are then set from the mean
//!    accelerometer of the calibration samples (at rest it reads gravity).
//! 2. [`Madgwick`] (β = 0.002, see [`ObserverSettings::default`]) with the bias-corrected gyro and
//!    the accelerometer; a sample with a saturated accelerometer axis only integrates the gyro
//!    (counted).
//! 3. the [`DecoupledEkf`] (attitude 6 + position-and-disturbance 9, thesis 3.4.2) steps with the
//!    last commanded input ([`Observer::set_input`]) and the measurements: attitude from Madgwick,
//!    rates from the bias-corrected gyro, and the newest position fix if one arrived since the
//!    last step (otherwise the missing-measurement rule (2.10)); then the disturbance d̃ that the
//!    accelerometer shows ([`estimator::ekf::accelerometer_disturbance`]: specific force minus
//!    the commanded thrust, rotated to the world) is fused, by default for z only
//!    ([`ObserverSettings::accel_disturbance_variance`]). Without it the vertical filter had to
//!    learn d̃_z from the fixes, whose noise then double-integrated into a z error of ±0.1 m.
//!    Horizontally the accelerometer's disturbance over the model's force is a known input of
//!    d̃_x,y instead ([`ObserverSettings::fast_disturbance`]): a swinging payload's pull enters
//!    the prediction at once, and d̃_x,y's random walk keeps the tilt error of the attitude.
//!
//! Per UWB fix (nominally 10 Hz): weighted least squares over the anchors
//! ([`estimator::multilaterate`], weights `1/σ²`), refused when a range is not finite, when fewer
//! than four anchors answered, or when the RMS range residual exceeds
//! [`ObserverSettings::max_rms_residual`] (an outlier range); refusals are counted.
//!
//! The EKF is initialised at the first IMU sample after calibration for which a fix is
//! available: velocity and displacement dead-reckoned from rest at the start with the commanded
//! thrust and Madgwick's attitude, position the mean of the fixes so far (each shifted by the
//! displacement), attitude from Madgwick, rates from the gyro.
//! Before that [`Observer::state`] is `None` (the [`crate::Agent`] holds the hover command, see
//! [`INIT_TIMEOUT`]). The fixes received before initialisation (at rest) are averaged for the
//! initial position. [`Observer::state_at`] predicts the estimate from the newest sample to the
//! control instant.
//!
//! No I/O, no allocation per sample; non-finite samples are refused and counted and never reach
//! a filter, so the estimate stays finite.

use estimator::madgwick::RestDetectorSettings;
use estimator::{
    DecoupledEkf, Ekf15, EkfSettings, GyroBiasCalibrator, Madgwick, MadgwickError,
    MadgwickSettings, Measurement, multilaterate,
};
use mission::sensors::{ImuSample, MAX_ANCHORS, RangeSample};
use model::{Input, Params, State};
use nalgebra::Vector3;

/// Below this estimated altitude a landing expects the ground
/// ([`Observer::set_expect_contact`]) \[m\].
pub const CONTACT_ALTITUDE: f64 = 1.0;

/// Seconds after its first IMU sample within which the observer is expected to initialise.
/// The sensor task holds the hover command until then; past it (no UWB, or every fix refused)
/// it flies on the estimate it has. The in-process [`crate::Agent`] holds until the observer
/// initialises (it is never handed the true state on its own sensors); its failsafe then meets
/// the missing fixes.
pub const INIT_TIMEOUT: f64 = 2.0;

/// Time constant of the low-pass on the accelerometer's disturbance before the EKF runs \[s\]:
/// a few IMU samples, so the hover hold takes up a payload's pull within tens of milliseconds.
pub const HOLD_DISTURBANCE_TIME_CONSTANT: f64 = 0.03;

/// Default [`ObserverSettings::feedforward_time_constant`] \[s\].
pub const FEEDFORWARD_TIME_CONSTANT: f64 = 0.5;

/// Default [`ObserverSettings::fast_feedforward_time_constant`] \[s\].
pub const FAST_FEEDFORWARD_TIME_CONSTANT: f64 = 10.0;

/// The command the agent holds while the observer initialises: hover thrust `m g` plus the
/// vertical pull the accelerometer shows (`external_force_z`, negative when pulled down), zero
/// torques (the vehicle starts at rest and level), as a cascade output built on `last` with the
/// MPC inputs zeroed.
pub fn hover_output(
    params: &Params,
    last: &fmpc::cascade::CascadeOutput,
    external_force_z: f64,
) -> fmpc::cascade::CascadeOutput {
    // Weight minus the measured vertical pull (a payload pulls down: more thrust), within the
    // motors' range.
    let thrust = (params.mass * params.gravity - external_force_z).clamp(0.0, params.max_thrust());
    let thrust = if thrust.is_finite() {
        thrust
    } else {
        params.mass * params.gravity
    };
    let input = Input::new(thrust, 0.0, 0.0, 0.0);
    let hover = model::mixer::mix(params, &input);
    fmpc::cascade::CascadeOutput {
        pwm: hover.pwm,
        clipped: hover.clipped,
        input,
        position_input: nalgebra::Vector2::zeros(),
        feedforward: nalgebra::Vector2::zeros(),
        attitude_reference: Vector3::zeros(),
        valid: true,
        ..*last
    }
}

/// The longest gap in the IMU samples bridged on the model \[s\]; after a longer one the
/// sample is fused as the next (the estimate is then the fixes' to correct).
pub const MAX_IMU_GAP: f64 = 2.0;

/// Upward specific force beyond the thrust's that marks a touchdown while landing \[m/s²\]
/// (half a g: a 5 cm/s stop within a 10 ms sample).
pub const TOUCHDOWN_ACCEL: f64 = 5.0;

/// χ²₁(0.999): a single range whose normalised innovation exceeds it is an outlier.
const RANGE_GATE: f64 = 10.83;

/// The EKF in the loop: the 15-state filter (3.69)–(3.71) or the decoupled 6 + 9 (3.72)–(3.75).
/// Held inline, not boxed: the filter starts when the first fix comes after calibration, which
/// a payload's start can delay past any warm-up, and a step must not touch the heap.
#[derive(Clone, Debug)]
#[allow(clippy::large_enum_variant)]
enum Filter {
    Full(Ekf15),
    Decoupled(DecoupledEkf),
}

impl Filter {
    fn step(&mut self, u: &Input, y: &Measurement) -> bool {
        match self {
            Filter::Full(f) => f.step(u, y).is_ok(),
            Filter::Decoupled(f) => f.step(u, y).is_ok(),
        }
    }

    fn update_disturbance(&mut self, d: &Vector3<f64>, r: &Vector3<f64>) -> bool {
        match self {
            Filter::Full(f) => f.update_disturbance(d, r).is_ok(),
            Filter::Decoupled(f) => f.update_disturbance(d, r).is_ok(),
        }
    }

    /// A known change of d̃ ([`DecoupledEkf::shift_disturbance`]).
    fn shift_disturbance(&mut self, delta: &Vector3<f64>) -> bool {
        match self {
            Filter::Full(f) => f.shift_disturbance(delta),
            Filter::Decoupled(f) => f.shift_disturbance(delta),
        }
    }

    fn output(&self) -> estimator::EkfOutput {
        match self {
            Filter::Full(f) => f.output(),
            Filter::Decoupled(f) => f.output(),
        }
    }

    /// Variance of position component `i`.
    fn position_variance(&self, i: usize) -> f64 {
        match self {
            Filter::Full(f) => f.p[(i, i)],
            Filter::Decoupled(f) => f.p_pos[(i, i)],
        }
    }

    /// Variances of the 9 position-filter states `[p, v, d̃]`.
    fn position_filter_variances(&self) -> [f64; 9] {
        const IDX: [usize; 9] = [0, 1, 2, 3, 4, 5, 12, 13, 14];
        match self {
            Filter::Full(f) => IDX.map(|i| f.p[(i, i)]),
            Filter::Decoupled(f) => core::array::from_fn(|i| f.p_pos[(i, i)]),
        }
    }

    /// At rest on the ground: velocity zero, no horizontal disturbance, and d̃_z the push that
    /// holds the vehicle (`dz`).
    fn rest(&mut self, dz: f64) {
        match self {
            Filter::Full(f) => {
                for i in [3, 4, 5, 12, 13] {
                    f.x[i] = 0.0;
                }
                f.x[14] = dz;
            }
            Filter::Decoupled(f) => {
                for i in [3, 4, 5, 6, 7] {
                    f.x_pos[i] = 0.0;
                }
                f.x_pos[8] = dz;
            }
        }
    }

    /// The ground (z = 0, flat: `docs/deviations.md` S3) bounds the estimate: an altitude
    /// below it is set to it, and a sinking speed there to zero (a projection of the mean onto
    /// the feasible set). Returns whether it acted.
    fn constrain_above_ground(&mut self) -> bool {
        let (z, vz) = match self {
            Filter::Full(f) => (&mut f.x[2], 5),
            Filter::Decoupled(f) => (&mut f.x_pos[2], 5),
        };
        if !(*z < 0.0) {
            return false;
        }
        *z = 0.0;
        match self {
            Filter::Full(f) => f.x[vz] = f.x[vz].max(0.0),
            Filter::Decoupled(f) => f.x_pos[vz] = f.x_pos[vz].max(0.0),
        }
        true
    }

    /// Roll and pitch estimates lowered by `(d_roll, d_pitch)`, d̃_x,y raised by `(dx, dy)`.
    fn shift_tilt(&mut self, d_roll: f64, d_pitch: f64, dx: f64, dy: f64) {
        match self {
            Filter::Full(f) => {
                f.x[6] -= d_roll;
                f.x[7] -= d_pitch;
                f.x[12] += dx;
                f.x[13] += dy;
            }
            Filter::Decoupled(f) => {
                f.x_att[0] -= d_roll;
                f.x_att[1] -= d_pitch;
                f.x_pos[6] += dx;
                f.x_pos[7] += dy;
            }
        }
    }

    /// The velocity variances raised to at least `v_var` (after a gap the model bridged), the
    /// velocity's cross-covariances dropped, so that the next fixes correct the velocity.
    fn inflate_velocity(&mut self, v_var: f64) {
        self.inflate(3, 3, v_var);
    }

    /// d̃_x,y at least `d_var` \[(m/s²)²\], its cross-covariances dropped: after an IMU gap
    /// the attitude is off by what the vehicle turned, and d̃_x,y must take up that tilt
    /// error times T/m within a few fixes.
    fn inflate_horizontal_disturbance(&mut self, d_var: f64) {
        match self {
            Filter::Full(_) => self.inflate(12, 2, d_var),
            Filter::Decoupled(_) => self.inflate(6, 2, d_var),
        }
    }

    /// Components `first..first + count` of the position filter (for the 15-state filter,
    /// its state index) at least `var`, their cross-covariances dropped.
    fn inflate(&mut self, first: usize, count: usize, var: f64) {
        fn inflate<const N: usize>(
            cov: &mut nalgebra::SMatrix<f64, N, N>,
            v0: usize,
            count: usize,
            v_var: f64,
        ) {
            for i in v0..v0 + count {
                let old = cov[(i, i)];
                for j in 0..N {
                    cov[(i, j)] = 0.0;
                    cov[(j, i)] = 0.0;
                }
                cov[(i, i)] = old.max(v_var);
            }
        }
        match self {
            Filter::Full(f) => inflate(&mut f.p, first, count, var),
            Filter::Decoupled(f) => inflate(&mut f.p_pos, first, count, var),
        }
    }

    /// Lock-out recovery: position set to `p` with variances `r`, velocity variance at least
    /// `v_var`, d̃_x,y variance at least 1e-3, the cross-covariances of position and velocity
    /// dropped.
    fn reinitialise_position(&mut self, p: &Vector3<f64>, r: &Vector3<f64>, v_var: f64) {
        fn reset<const N: usize>(
            x: &mut nalgebra::SVector<f64, N>,
            cov: &mut nalgebra::SMatrix<f64, N, N>,
            idx: [usize; 5],
            p: &Vector3<f64>,
            r: &Vector3<f64>,
            v_var: f64,
        ) {
            // idx: x, y, z, then the first velocity index and the first d̃ index.
            let (v0, d0) = (idx[3], idx[4]);
            for i in 0..3 {
                x[idx[i]] = p[i];
            }
            let floors = [
                (idx[0], r[0], true),
                (idx[1], r[1], true),
                (idx[2], r[2], true),
                (v0, v_var, false),
                (v0 + 1, v_var, false),
                (v0 + 2, v_var, false),
            ];
            for (i, var, exact) in floors {
                let old = cov[(i, i)];
                for j in 0..N {
                    cov[(i, j)] = 0.0;
                    cov[(j, i)] = 0.0;
                }
                cov[(i, i)] = if exact { var } else { old.max(var) };
            }
            for i in d0..d0 + 2 {
                cov[(i, i)] = cov[(i, i)].max(1e-3);
            }
        }
        match self {
            Filter::Full(f) => reset(&mut f.x, &mut f.p, [0, 1, 2, 3, 12], p, r, v_var),
            Filter::Decoupled(f) => reset(&mut f.x_pos, &mut f.p_pos, [0, 1, 2, 3, 6], p, r, v_var),
        }
    }

    fn set_r_position(&mut self, r: Vector3<f64>) {
        match self {
            Filter::Full(f) => f.settings.r_position = r,
            Filter::Decoupled(f) => f.settings.r_position = r,
        }
    }

    fn stats(&self) -> estimator::EkfStats {
        match self {
            Filter::Full(f) => f.stats,
            Filter::Decoupled(f) => f.stats,
        }
    }

    /// The model prediction of the 12 states over `dt` with input `u`.
    fn predict(&self, params: &Params, u: &Input, dt: f64) -> State {
        match self {
            Filter::Full(f) => {
                let x = estimator::ekf::model15(params, &f.x, u, dt);
                State::from_fn(|i, _| x[i])
            }
            Filter::Decoupled(f) => {
                let ang = Vector3::new(f.x_att[0], f.x_att[1], f.x_att[2]);
                let xa = estimator::ekf::model_att(params, &f.x_att, u, dt);
                let xp = estimator::ekf::model_pos(params, &f.x_pos, u[0], &ang, dt);
                State::from_fn(|i, _| if i < 6 { xp[i] } else { xa[i - 6] })
            }
        }
    }
}

/// Observer tuning.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ObserverSettings {
    /// Madgwick gain and nominal IMU period (thesis: β = 0.05, 0.01 s).
    pub madgwick: MadgwickSettings,
    /// EKF noise and period; its `dt` must equal the IMU period.
    pub ekf: EkfSettings,
    /// Variances \[(m/s²)²\] of the disturbance measurement from each accelerometer sample
    /// ([`estimator::ekf::accelerometer_disturbance`]), world x, y, z; an infinite entry is not
    /// fused. Default: z only.
    pub accel_disturbance_variance: Vector3<f64>,
    /// The 15-state EKF (3.69)–(3.71) instead of the decoupled 6 + 9 filter (default false:
    /// with Madgwick's attitude trusted the two agree, and with it weak the 15-state filter's
    /// forward-Euler attitude integration wandered by ±15 mrad in closed loop, measured).
    pub full_ekf: bool,
    /// Set roll and pitch from the mean accelerometer of the calibration samples (the vehicle
    /// is at rest, so the accelerometer reads gravity) when the calibration completes; the
    /// raw-gyro integration during calibration is discarded.
    pub level_at_calibration: bool,
    /// IMU samples used for the gyro-bias calibration at start-up (default 50 = 0.5 s).
    pub calibration_samples: u32,
    /// UWB range standard deviation used for the least-squares weights \[m\].
    pub range_std: f64,
    /// Fixes whose RMS range residual exceeds this are refused \[m\]. With four anchors a
    /// single outlier range hardly shows in the residual (one redundant range), hence also:
    pub max_rms_residual: f64,
    /// Innovation gate on a fix once the EKF runs: refused when
    /// `Σᵢ (p_fix − p̂)ᵢ² / (Pᵢᵢ + Rᵢᵢ)` exceeds this (default χ²₃(0.999) = 16.27).
    pub fix_gate: f64,
    /// Lock-out recovery \[s\]: when the gate has refused every fix for longer than this
    /// (default 1 s), the next gated fix re-initialises the position filter instead: position
    /// set to the fix with the fix's variance, velocity variance raised to at least
    /// [`ObserverSettings::recovery_velocity_variance`], cross-covariances dropped (counted in
    /// [`ObserverStats::recoveries`]).
    pub recover_after: f64,
    /// Velocity variance after a lock-out recovery \[(m/s)²\].
    pub recovery_velocity_variance: f64,
    /// d̃_x,y variance after an IMU gap of 0.5 s or more (less in proportion)
    /// \[(m/s)²\]: the attitude, held through the gap, is off by what the vehicle turned in
    /// it (0.13-0.2 rad after 0.5 s, measured), and d̃_x,y must take up that tilt error times
    /// T/m within a few fixes. Default 1 ≈ (T/m · 0.1 rad)². Before, with d̃'s variance
    /// left as it was, the vehicle flew on the tilted estimate and away, 5-100 m within 20 s
    /// of a 0.5 s dropout on seeds 1-3 of `sil_formation` in process.
    pub recovery_disturbance_variance: f64,
    /// A lock-out recovery re-initialises only at a fix whose RMS range residual is at most
    /// this \[m\] (1.5 σ of the ranges: four ranges of pure noise leave about σ/2).
    pub recovery_max_rms: f64,
    /// Per-step process noise of the vertical velocity while a landing nears the ground
    /// ([`Observer::set_expect_contact`]) \[(m/s)²\]: the touchdown stops the vehicle with a
    /// force no model predicts (and a ±2 g accelerometer clips), so the fixes must be able to
    /// take the vertical velocity over.
    pub contact_velocity_noise: f64,
    /// Tilt-error feedback gain \[1/s\]. The decoupled filter's d̃_x,y absorbs the tilt error of
    /// the attitude estimate (gyro-bias residual, O1) together with a real horizontal force;
    /// the accelerometer shows only the real force (its disturbance is insensitive to the tilt
    /// error), so `(d̃_x,y − d̃_acc,x,y) / (T/m)` is the tilt error. Roll and pitch (Madgwick's
    /// and the EKF's) are corrected by this gain times it per second, d̃_x,y shifted so that the
    /// predicted acceleration is unchanged (0 disables the loop).
    pub tilt_gain: f64,
    /// Integral gain of the tilt-error loop on Madgwick's gyro bias \[1/s²\] (0 disables).
    pub tilt_bias_gain: f64,
    /// Time constant of the low-pass on the accelerometer's horizontal disturbance for the tilt
    /// loop \[s\].
    pub tilt_time_constant: f64,
    /// Heading-loop gain \[1/s\] on the magnetometer's heading (samples with `mag`): the yaw
    /// estimate moves by this times `wrap(ψ_mag − ψ̂)` per second. Heading only, unlike
    /// Madgwick's MARG gradient (which [`estimator::Madgwick::update_marg_dt`] implements): a
    /// field disturbed by the motors' currents or steel nearby then turns the heading but never
    /// tilts the attitude the position loop flies on (docs/deviations.md F12; 0 disables).
    pub heading_gain: f64,
    /// Integral gain of the heading loop on the gyro's z bias \[1/s²\] (0 disables): it takes up
    /// the start-up calibration's residual, so that the heading holds without a steady error.
    pub heading_bias_gain: f64,
    /// Heading of the Earth field's horizontal part in the world frame \[rad\] (0: world x is
    /// magnetic north; the arena's declination otherwise).
    pub field_heading: f64,
    /// A magnetometer sample whose magnitude differs from the one at calibration by more than
    /// this fraction is refused (a disturbed field; counted in [`ObserverStats::mag_rejected`]).
    pub max_field_deviation: f64,
    /// Time constant of the low-pass between the EKF's disturbance d̃ and the controller's
    /// feed-forward ([`Observer::disturbance_force`]) \[s\]. The EKF's d̃_z follows the
    /// accelerometer within a few samples, so that the vertical prediction is the
    /// accelerometer's and not the thrust model's; fed forward unfiltered, every thrust-model
    /// error (an unmodelled motor lag) would return as a thrust command at once: a loop that
    /// diverged with 20 ms of unmodelled lag (measured).
    pub feedforward_time_constant: f64,
    /// The horizontal force as the accelerometer shows it, carried in the prediction: the
    /// accelerometer's horizontal disturbance over the model's force (`d_acc − D_model/m`,
    /// [`estimator::ekf::accelerometer_disturbance`]) is a known input of d̃_x,y, which is
    /// moved by each of its changes ([`estimator::DecoupledEkf::shift_disturbance`]); the
    /// random walk of (3.74) keeps only what the accelerometer does not show, the attitude's
    /// tilt error (which the tilt loop then reads from it directly). After Sun et al. 2025,
    /// who observe a cable's pull from the accelerometer and the thrust model. Without it a
    /// swinging plate's pull (±2 m/s² at 0.4 Hz) reached d̃ only through the fixes, seconds
    /// late: the estimate swung 0.2 m off and pumped the swing (docs/deviations.md T7).
    pub fast_disturbance: bool,
    /// Time constant of the low-pass between that accelerometer part and the controller's
    /// feed-forward \[s\] (default 10). Slow on purpose: the mean of a steady force (a wind,
    /// a plate heavier than planned) is fed forward, but a swing's pull is not, so the
    /// vehicle gives way to it and the position loop's damping takes the swing's energy; fed
    /// forward faster (3-5 s), the team held a configuration the obstacle had distorted, and
    /// the flagship ended 0.4 m short (docs/deviations.md T7).
    pub fast_feedforward_time_constant: f64,
}

impl Default for ObserverSettings {
    /// Tuned on `hover_sensors` / `x_step_sensors` (see `docs/deviations.md`); the EKF's other
    /// values are [`EkfSettings::default`].
    fn default() -> Self {
        let defaults = EkfSettings::default();
        let mut process_noise = defaults.process_noise;
        // Per-step variances (100 Hz). The prediction runs on the commanded thrust and the
        // gyro-integrated attitude of the same model as the plant, so it is trusted far more
        // than the estimator defaults (tuned for open-loop disturbance tracking): horizontal
        // velocity and d̃ 1e-7 (d̃_x,y absorbs the slow tilt drift of the gyro integration),
        // vertical velocity and d̃_z 1e-9 (d̃_z is measured by the accelerometer).
        // d̃_x,y 1e-6: it must follow the tilt error of the attitude estimate until the tilt
        // loop has removed it (with 1e-7 it lagged a growing tilt error, the fixes' NIS grew
        // until the gate locked them out: 0.6 m off after 15 s). Vertical velocity 5e-7: the
        // fused accelerometer d̃_z makes the vertical prediction an accelerometer integration
        // whose small bias (cm/s², with the attitude limit cycle) the fixes must be able to
        // correct (with 1e-9 the estimate sat 0.13 m below the truth after 20 s).
        for i in 0..2 {
            process_noise[3 + i] = 1e-7;
            process_noise[12 + i] = 1e-6;
        }
        process_noise[5] = 5e-7;
        process_noise[14] = 1e-4;
        let mut initial_covariance = defaults.initial_covariance;
        // The vehicle holds still until initialisation, to ~3 cm/s: with a payload the hold
        // sinks while it takes up the pull (0.15 m/s), and the dead reckoning the EKF starts
        // from knows that speed to a few cm/s. With 1 cm/s (1e-4) the filter kept a 5 cm/s
        // vertical error for seconds: 0.15-0.25 m of altitude error on 2 of 100 seeds of the
        // payload scenarios (docs/deviations.md T5).
        for i in 3..6 {
            initial_covariance[i] = 1e-4;
        }
        // No disturbance is expected at start-up: σ(d̃) = 0.01 m/s² (≈ 1 mrad of tilt). The
        // estimator default (1 (m/s²)²) lets the first fixes' noise into d̃, which then
        // double-integrates into drifts of several centimetres (measured).
        for i in 12..15 {
            initial_covariance[i] = 1e-4;
        }
        Self {
            // β = 0.002 instead of the thesis' 0.05: a thrusting quadcopter's accelerometer
            // reads the thrust axis, not gravity, so the gravity correction pulls the attitude
            // towards level whenever the vehicle tilts to accelerate (0.01 still left several
            // mrad, i.e. several cm/s² of phantom acceleration in the position filter). A small
            // β only bounds the gyro-bias drift.
            madgwick: MadgwickSettings {
                beta: 0.002,
                ..MadgwickSettings::default()
            },
            ekf: EkfSettings {
                process_noise,
                initial_covariance,
                // Madgwick's attitude (calibrated gyro, trapezoidal) is trusted over the EKF's
                // forward-Euler attitude prediction.
                r_attitude: Vector3::new(1e-6, 1e-6, 1e-6),
                // The gyro is far better than Table 3.8's damped values: trust it (Table 3.7).
                r_rates: Vector3::new(1e-5, 1e-5, 1e-5),
                // No χ² gate: a gated block never reopens once the estimate drifted (lock-out);
                // outlier fixes are refused by their range residual instead.
                gate: None,
                ..defaults
            },
            // Vertical: Table 3.7's z noise (0.0196 m/s²)² ≈ 4e-4. Horizontal: not fused, so
            // that d̃_x,y can absorb the tilt error of the attitude estimate (the decoupled
            // filter cannot correct the tilt from the fixes).
            accel_disturbance_variance: Vector3::new(f64::INFINITY, f64::INFINITY, 4e-4),
            full_ekf: false,
            level_at_calibration: true,
            calibration_samples: 45,
            range_std: 0.1,
            max_rms_residual: 0.25,
            fix_gate: 16.27,
            // Half the failsafe's fix timeout (1 s): a filter locked out by its own drift
            // re-initialises before the vehicle counts its position as lost (the soak: a 0.2 s
            // IMU gap after 10 min of hover, P tiny, the fixes gated, a descent at 1 s).
            recover_after: 0.5,
            recovery_velocity_variance: 0.04,
            recovery_disturbance_variance: 1.0,
            recovery_max_rms: 0.15,
            contact_velocity_noise: 1e-4,
            tilt_gain: 0.3,
            tilt_bias_gain: 0.01,
            tilt_time_constant: 1.0,
            // 0.5 /s: a 0.6 µT noise on 20 µT of horizontal field (0.03 rad per sample) leaves
            // ≈ 1.5 mrad of heading noise at 100 Hz, and a gyro-bias residual of 7e-4 rad/s
            // (the soak) ≈ 1.4 mrad of error before the integral takes it up.
            heading_gain: 0.5,
            heading_bias_gain: 0.01,
            field_heading: 0.0,
            max_field_deviation: 0.2,
            feedforward_time_constant: FEEDFORWARD_TIME_CONSTANT,
            fast_disturbance: true,
            fast_feedforward_time_constant: FAST_FEEDFORWARD_TIME_CONSTANT,
        }
    }
}

/// Counters of what the observer did with its samples.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct ObserverStats {
    /// IMU samples used.
    pub imu_samples: u32,
    /// IMU samples refused (non-finite).
    pub imu_rejected: u32,
    /// IMU samples with a saturated accelerometer axis (gyro integration only).
    pub accel_saturated: u32,
    /// Magnetometer samples the heading loop used.
    pub mag_samples: u32,
    /// Magnetometer samples refused: non-finite, zero, or their magnitude off the calibrated
    /// one by more than [`ObserverSettings::max_field_deviation`].
    pub mag_rejected: u32,
    /// UWB fixes used.
    pub fixes: u32,
    /// UWB samples refused: a non-finite or non-positive range or anchor, or fewer than 4.
    pub ranges_rejected: u32,
    /// Fixes refused for a large residual (or failed geometry).
    pub fixes_rejected_residual: u32,
    /// Fixes refused by the innovation gate ([`ObserverSettings::fix_gate`]).
    pub fixes_gated: u32,
    /// Fixes the gate refused that passed it without one range the prediction showed to be
    /// an outlier (that range dropped: [`Observer::ranges`]).
    pub ranges_isolated: u32,
    /// Gaps in the IMU samples (longer than 1.5 periods) bridged on the model.
    pub imu_gaps: u32,
    /// EKF steps that ended below the ground and were set onto it.
    pub below_ground: u32,
    /// Touchdowns the accelerometer showed during a landing ([`Observer::set_expect_contact`]).
    pub touchdowns: u32,
    /// Lock-out recoveries: the gate had refused every fix for longer than
    /// [`ObserverSettings::recover_after`] and the position filter was re-initialised at a fix.
    pub recoveries: u32,
    /// Restarts of the start-up gyro calibration because a sample was saturated or the
    /// commanded thrust changed (the accelerometer then does not read a steady vehicle).
    pub calibration_restarts: u32,
    /// Fixes replaced by a newer one before an EKF step used them.
    pub fixes_overwritten: u32,
    /// Inputs refused by [`Observer::set_input`] (non-finite).
    pub inputs_rejected: u32,
    /// EKF steps that failed (state left unchanged).
    pub ekf_failures: u32,
    /// Whether the start-up rest detector refused (the gyro bias is then zero).
    pub calibration_refused: bool,
}

/// The observer of one vehicle.
#[derive(Clone, Debug)]
pub struct Observer {
    params: Params,
    settings: ObserverSettings,
    calibrator: GyroBiasCalibrator,
    calibrated: bool,
    madgwick: Madgwick,
    ekf: Option<Filter>,
    input: Input,
    /// The input before the last [`Observer::set_input`] and when that call came.
    previous_input: Input,
    input_t: f64,
    /// The input the motors deliver at the newest IMU sample: the commands through the motor
    /// lag `Params::motor_time_constant` (equal to the command without lag).
    actuator: Input,
    fix_sum: Vector3<f64>,
    accel_sum: Vector3<f64>,
    /// Sum and count of the magnetometer samples of the start-up calibration.
    mag_sum: Vector3<f64>,
    mag_count: u32,
    /// The field magnitude at calibration \[µT\]: the reference for refusing disturbed samples.
    field_norm: Option<f64>,
    /// Dead-reckoned velocity and displacement since the start, until initialisation.
    dr_v: Vector3<f64>,
    dr_s: Vector3<f64>,
    /// Before the EKF runs: the disturbance d̃ the accelerometer shows, low-passed
    /// ([`HOLD_DISTURBANCE_TIME_CONSTANT`]) — a hanging payload's pull, for the hover hold and
    /// the EKF's initial d̃_z.
    hold_disturbance: Vector3<f64>,
    fix_variance: Vector3<f64>,
    fix_count: u32,
    pending_fix: Option<Vector3<f64>>,
    last_fix: Option<Vector3<f64>>,
    stats: ObserverStats,
    first_t: Option<f64>,
    last_t: f64,
    last_gyro: Option<Vector3<f64>>,
    /// Time of the newest accepted fix (for the lock-out recovery).
    last_accepted_fix_t: f64,
    /// Thrust acting at the previous IMU sample (start-up calibration).
    last_thrust: Option<f64>,
    /// The accelerometer's disturbance, low-passed ([`ObserverSettings::tilt_time_constant`]).
    accel_disturbance_lp: Option<Vector3<f64>>,
    /// The residual of the EKF's d̃ over the model's force (`d̃ − D_model/m`), low-passed for
    /// the feed-forward ([`ObserverSettings::feedforward_time_constant`]).
    feedforward_disturbance: Option<Vector3<f64>>,
    /// The fast part, low-passed for the feed-forward
    /// ([`ObserverSettings::fast_feedforward_time_constant`]) \[m/s²\].
    fast_feedforward: Vector3<f64>,
    /// The accelerometer's horizontal disturbance over its low-pass: the fast part d̃_x,y
    /// carries ([`ObserverSettings::fast_disturbance`]) \[m/s²\].
    fast_disturbance: Vector3<f64>,
    /// The external force the mission's model feeds forward ([`Observer::set_model_force`])
    /// \[N, world frame\].
    model_force: Vector3<f64>,
    /// The vehicle rests on the ground ([`Observer::set_on_ground`]).
    on_ground: bool,
    /// A landing nears the ground ([`Observer::set_expect_contact`]).
    expect_contact: bool,
    /// While [`Observer::set_expect_contact`]: the accelerometer showed the touchdown; the
    /// vehicle is treated as resting on the ground from then on.
    touched_down: bool,
    /// Roll and pitch corrections applied by the tilt loop so far \[rad\].
    tilt_corrected: Vector3<f64>,
    /// Innovation `fix − p̂` and its normalised square of the newest fix tested by the gate.
    last_innovation: Vector3<f64>,
    last_nis: f64,
}

impl Observer {
    /// An observer for a vehicle with `params`, whose heading at start-up is `initial_yaw` (the
    /// IMU cannot observe it; a magnetometer or the launch heading provides it).
    ///
    /// Invalid settings (β or `dt` not positive and finite, fewer than 2 calibration samples)
    /// are refused with the estimator's error.
    pub fn new(
        params: Params,
        settings: ObserverSettings,
        initial_yaw: f64,
    ) -> Result<Self, MadgwickError> {
        let mut madgwick = Madgwick::new(settings.madgwick)?;
        if initial_yaw.is_finite() {
            madgwick.q = estimator::Quaternion::from_euler_zyx(0.0, 0.0, initial_yaw);
        }
        let calibrator = GyroBiasCalibrator::new(RestDetectorSettings {
            samples: settings.calibration_samples,
            ..RestDetectorSettings::default()
        })?;
        Ok(Self {
            params,
            settings,
            calibrator,
            calibrated: false,
            madgwick,
            ekf: None,
            input: Input::new(params.mass * params.gravity, 0.0, 0.0, 0.0),
            previous_input: Input::new(params.mass * params.gravity, 0.0, 0.0, 0.0),
            input_t: f64::NEG_INFINITY,
            // The scenario contract: the vehicle starts hovering.
            actuator: Input::new(params.mass * params.gravity, 0.0, 0.0, 0.0),
            fix_sum: Vector3::zeros(),
            accel_sum: Vector3::zeros(),
            mag_sum: Vector3::zeros(),
            mag_count: 0,
            field_norm: None,
            dr_v: Vector3::zeros(),
            dr_s: Vector3::zeros(),
            hold_disturbance: Vector3::zeros(),
            fix_variance: settings.ekf.r_position,
            fix_count: 0,
            pending_fix: None,
            last_fix: None,
            stats: ObserverStats::default(),
            first_t: None,
            last_t: 0.0,
            last_gyro: None,
            last_accepted_fix_t: f64::NEG_INFINITY,
            last_thrust: None,
            accel_disturbance_lp: None,
            fast_disturbance: Vector3::zeros(),
            feedforward_disturbance: None,
            fast_feedforward: Vector3::zeros(),
            model_force: Vector3::zeros(),
            on_ground: false,
            expect_contact: false,
            touched_down: false,
            tilt_corrected: Vector3::zeros(),
            last_innovation: Vector3::zeros(),
            last_nis: 0.0,
        })
    }

    /// The physical input `[T, τ_φ, τ_θ, τ_ψ]` commanded at time `t` \[s\] for the coming
    /// period (the EKF's prediction input). The EKF step whose interval contains `t` uses the
    /// time-weighted mean of the previous and the new input. Non-finite inputs are refused
    /// (counted); the previous one is kept.
    pub fn set_input(&mut self, t: f64, input: &Input) {
        if input.iter().all(|v| v.is_finite()) && t.is_finite() {
            self.previous_input = self.input;
            self.input = *input;
            self.input_t = t;
        } else {
            self.stats.inputs_rejected = self.stats.inputs_rejected.saturating_add(1);
        }
    }

    /// The mean input over `(t0, t1]` and the input acting at `t1`, from the input acting at
    /// `t0` ([`Observer::actuator`]) and the commands: the first-order motor lag
    /// `τ_m u̇ = c − u` solved exactly per constant command (mean over a segment of length `h`:
    /// `c + (u₀ − c) τ_m/h (1 − e^(−h/τ_m))`). Without lag (τ_m = 0) this is the time-weighted
    /// mean of the two commands and the newest command. The lag acts on `[T, τ]` rather than on
    /// each motor's PWM (thrust ∝ PWM²): the same to first order about the operating point.
    fn actuator_over(&self, t0: f64, t1: f64) -> (Input, Input) {
        let tau = self.params.motor_time_constant;
        let segment = |u0: Input, c: Input, h: f64| -> (Input, Input) {
            if tau <= 0.0 || h <= 0.0 {
                return (c, if tau <= 0.0 { c } else { u0 });
            }
            let decay = (-h / tau).exp();
            let mean = c + (u0 - c) * (tau / h * (1.0 - decay));
            (mean, c + (u0 - c) * decay)
        };
        let h = t1 - t0;
        if self.input_t > t0 && self.input_t < t1 && h > 0.0 {
            let h1 = self.input_t - t0;
            let (mean1, u1) = segment(self.actuator, self.previous_input, h1);
            let (mean2, u2) = segment(u1, self.input, t1 - self.input_t);
            let a = (h1 / h).clamp(0.0, 1.0);
            (mean1 * a + mean2 * (1.0 - a), u2)
        } else {
            let c = if self.input_t <= t1 {
                self.input
            } else {
                self.previous_input
            };
            segment(self.actuator, c, h)
        }
    }

    /// Tells the observer what the failsafe's `mode` means for it, at the estimated
    /// `altitude` \[m\]: on the ground when disarmed, armed at idle or landed
    /// ([`Observer::set_on_ground`]); expecting the ground in a landing below
    /// [`CONTACT_ALTITUDE`] ([`Observer::set_expect_contact`]). The sensor task and the
    /// simulator's in-process vehicle both call it, so they cannot disagree.
    pub fn follow_mode(&mut self, mode: crate::failsafe::Mode, altitude: f64) {
        use crate::failsafe::Mode;
        self.set_on_ground(matches!(mode, Mode::Disarmed | Mode::Armed | Mode::Landed));
        self.set_expect_contact(mode == Mode::Landing && altitude < CONTACT_ALTITUDE);
    }

    /// Whether the vehicle rests on the ground (disarmed, armed at idle, landed: the failsafe
    /// knows). There the EKF's d̃_z is the ground's push, which the feed-forward must not carry
    /// into the take-off: [`Observer::disturbance_force`] is then zero, and its low-pass starts
    /// from zero when the vehicle leaves.
    pub fn set_on_ground(&mut self, on_ground: bool) {
        self.on_ground = on_ground;
    }

    /// Whether a landing nears the ground (the failsafe knows: mode Landing, low): the
    /// vertical velocity's process noise is then
    /// [`ObserverSettings::contact_velocity_noise`], so that the fixes correct the estimate
    /// after a touchdown, and an upward push of the accelerometer that the thrust does not
    /// explain (more than [`TOUCHDOWN_ACCEL`], a clipped axis judged by its clipped value) is the touchdown
    /// itself: from then on the vehicle rests on the ground ([`Observer::set_on_ground`]'s
    /// zero-velocity update), so the controller does not brake a descent that already ended
    /// (which lifted the vehicle off again). Without it the estimate sank on through the
    /// ground at the descent rate while the vehicle stood, the fixes were gated out, and the
    /// landing detector stopped the motors with the vehicle in the air (fault trials).
    pub fn set_expect_contact(&mut self, expect: bool) {
        if expect == self.expect_contact {
            return;
        }
        self.expect_contact = expect;
        self.touched_down = false;
        let q = if expect {
            self.settings.contact_velocity_noise
        } else {
            self.settings.ekf.process_noise[5]
        };
        match &mut self.ekf {
            Some(Filter::Full(f)) => f.settings.process_noise[5] = q,
            Some(Filter::Decoupled(f)) => f.settings.process_noise[5] = q,
            None => {}
        }
    }

    /// Feeds one sensor measurement.
    pub fn sense(&mut self, measurement: &mission::Measurement) {
        match measurement {
            mission::Measurement::Imu(s) => self.imu(s),
            mission::Measurement::Ranges(r) => self.ranges(r),
        }
    }

    /// One IMU sample: calibration, Madgwick, EKF step.
    pub fn imu(&mut self, sample: &ImuSample) {
        let finite = sample.t.is_finite()
            && sample.gyro.iter().all(|v| v.is_finite())
            && sample.accel.iter().all(|v| v.is_finite());
        if !finite {
            self.stats.imu_rejected = self.stats.imu_rejected.saturating_add(1);
            return;
        }
        let dt = self.settings.ekf.dt;
        let mut t_prev = self.first_t.map_or(sample.t - dt, |_| self.last_t);
        self.first_t.get_or_insert(sample.t);
        self.last_t = sample.t;
        // A gap in the samples (a dropout): the EKF runs on the model through it, one period
        // at a time on the commanded inputs, so that this sample is not fused as if no time
        // had passed (the estimate then lagged the vehicle by the gap and drifted off).
        let gap = sample.t - t_prev;
        if gap > 1.5 * dt
            && gap <= MAX_IMU_GAP
            && let Some(mut ekf) = self.ekf.take()
        {
            let steps = ((gap / dt).round() as usize).saturating_sub(1);
            // The attitude and rates are held at their last values: the model's open-loop
            // attitude over the gap was four times further off than holding (a 0.5 s dropout:
            // 0.16 rad against the 0.04 the vehicle turned), and the attitude controller then
            // flew the vehicle off correcting it.
            let x = ekf.output().state;
            let held = Measurement {
                position: None,
                attitude: Some(Vector3::new(x[6], x[7], x[8])),
                rates: Some(Vector3::new(x[9], x[10], x[11])),
            };
            for _ in 0..steps {
                let (u, acting) = self.actuator_over(t_prev, t_prev + dt);
                self.actuator = acting;
                if !ekf.step(&u, &held) {
                    self.stats.ekf_failures = self.stats.ekf_failures.saturating_add(1);
                }
                t_prev += dt;
            }
            self.last_gyro = None;
            // Over the gap the velocity drifted by what the model missed (the held attitude's
            // error times g): as uncertain as after a lock-out.
            ekf.inflate_velocity(self.settings.recovery_velocity_variance * (gap / 0.5).min(1.0));
            ekf.inflate_horizontal_disturbance(
                self.settings.recovery_disturbance_variance * (gap / 0.5).min(1.0),
            );
            self.ekf = Some(ekf);
            self.stats.imu_gaps = self.stats.imu_gaps.saturating_add(1);
        }
        // The input over (t_prev, t] and at t, through the motor lag; a command change inside
        // the interval splits it.
        let (u, acting) = self.actuator_over(t_prev, sample.t);
        self.actuator = acting;
        // The accelerometer reads the thrust acting at the sample, not the interval's mean.
        let thrust_now = acting[0];
        if !self.calibrated {
            // The rest detector needs a steady accelerometer: a saturated sample or a change of
            // the commanded thrust (the agent's first full-state step, the hold taking up a
            // payload's pull) restarts the calibration.
            let changed = self.last_thrust.is_some_and(|t| {
                (thrust_now - t).abs() > 0.02 * self.params.mass * self.params.gravity
            });
            self.last_thrust = Some(thrust_now);
            if changed || sample.accel_saturated.iter().any(|s| *s) {
                self.calibrator.reset();
                self.accel_sum = Vector3::zeros();
                self.mag_sum = Vector3::zeros();
                self.mag_count = 0;
                self.stats.calibration_restarts = self.stats.calibration_restarts.saturating_add(1);
            }
            // Finite by the check above, so push cannot fail.
            let _ = self.calibrator.push(&sample.gyro, &sample.accel);
            self.accel_sum += sample.accel;
            if let Some(m) = sample.mag.filter(|m| m.iter().all(|v| v.is_finite())) {
                self.mag_sum += m;
                self.mag_count += 1;
            }
            if self.calibrator.is_complete() {
                if self.madgwick.calibrate(&self.calibrator).is_err() {
                    self.stats.calibration_refused = true;
                } else if self.settings.level_at_calibration {
                    let a = self.accel_sum;
                    let roll = a.y.atan2(a.z);
                    let pitch = (-a.x).atan2((a.y * a.y + a.z * a.z).sqrt());
                    let (_, _, mut yaw) = self.madgwick.euler_zyx();
                    // At rest the mean field gives the heading (the launch heading otherwise).
                    if self.mag_count > 0 {
                        let mean = self.mag_sum / f64::from(self.mag_count);
                        if let Some(psi) = self.magnetic_heading(&mean, roll, pitch) {
                            yaw = psi;
                            self.field_norm = Some(mean.norm());
                        }
                    }
                    self.madgwick.q = estimator::Quaternion::from_euler_zyx(roll, pitch, yaw);
                }
                self.calibrated = true;
            }
        }
        let saturated = sample.accel_saturated.iter().any(|s| *s);
        if self.expect_contact && !self.touched_down {
            // An axis clipped at +2 g is judged by its clipped value, a lower bound of the push:
            // a thrust step (the altitude loop's answer to a fix's correction) saturates it as
            // well, and that is no ground (a false touchdown pinned the estimate while the
            // vehicle climbed, and the landing detector stopped the motors 0.6 m up: the soak's
            // fix loss after an hour).
            let push = sample.accel.z - thrust_now / self.params.mass;
            if push > TOUCHDOWN_ACCEL {
                self.touched_down = true;
                self.stats.touchdowns = self.stats.touchdowns.saturating_add(1);
            }
        }
        let accel = if saturated {
            self.stats.accel_saturated = self.stats.accel_saturated.saturating_add(1);
            Vector3::zeros() // skips the gravity correction
        } else {
            sample.accel
        };
        // Trapezoidal rule: the rates change quickly under the attitude MPC's torques (tens of
        // rad/s² within one 10 ms sample), so the mean of the last two samples is integrated.
        let gyro_mid = self
            .last_gyro
            .map_or(sample.gyro, |g| (g + sample.gyro) * 0.5);
        self.last_gyro = Some(sample.gyro);
        if self.madgwick.update_imu(&gyro_mid, &accel).is_err() {
            self.stats.imu_rejected = self.stats.imu_rejected.saturating_add(1);
            return;
        }
        self.stats.imu_samples = self.stats.imu_samples.saturating_add(1);
        if self.calibrated
            && let Some(mag) = sample.mag
        {
            self.heading_loop(&mag, sample.t - t_prev);
        }
        let (roll, pitch, yaw) = self.madgwick.euler_zyx();
        let attitude = Vector3::new(roll, pitch, yaw);
        let rates = sample.gyro - self.madgwick.gyro_bias;
        match &mut self.ekf {
            Some(ekf) => {
                let y = Measurement {
                    position: self.pending_fix.take(),
                    attitude: Some(attitude),
                    rates: Some(rates),
                };
                if !ekf.step(&u, &y) {
                    self.stats.ekf_failures = self.stats.ekf_failures.saturating_add(1);
                }
                // The disturbance the accelerometer shows, with the thrust acting at the sample.
                let r = self.settings.accel_disturbance_variance;
                if !saturated {
                    let x = ekf.output().state;
                    let ang = Vector3::new(x[6], x[7], x[8]);
                    let vel = Vector3::new(x[3], x[4], x[5]);
                    let d = estimator::ekf::accelerometer_disturbance(
                        &self.params,
                        &ang,
                        &vel,
                        thrust_now,
                        &sample.accel,
                    );
                    if r.iter().any(|v| v.is_finite()) && !ekf.update_disturbance(&d, &r) {
                        self.stats.ekf_failures = self.stats.ekf_failures.saturating_add(1);
                    }
                    if d.iter().all(|v| v.is_finite()) {
                        let h = sample.t - t_prev;
                        let lp = self.accel_disturbance_lp.get_or_insert(d);
                        if h > 0.0 && h <= 0.1 {
                            *lp += (d - *lp) * (h / (self.settings.tilt_time_constant + h));
                        }
                        // The horizontal force over the model's, as the accelerometer shows it:
                        // d̃_x,y is moved by each of its changes, so that the prediction carries
                        // a swinging load's pull at once, and the random walk keeps what the
                        // accelerometer does not show (the attitude's tilt error).
                        if self.settings.fast_disturbance {
                            let model = self.model_force / self.params.mass;
                            let fast = Vector3::new(d.x - model.x, d.y - model.y, 0.0);
                            ekf.shift_disturbance(&(fast - self.fast_disturbance));
                            self.fast_disturbance = fast;
                        }
                    }
                }
                // Tilt-error loop: d̃_x,y minus what the accelerometer shows is the tilt error
                // times T/m (see [`ObserverSettings::tilt_gain`]).
                let h = sample.t - t_prev;
                let tm = thrust_now / self.params.mass;
                if let Some(lp) = self.accel_disturbance_lp
                    && h > 0.0
                    && h <= 0.1
                    && tm > 0.5 * self.params.gravity
                    && (self.settings.tilt_gain > 0.0 || self.settings.tilt_bias_gain > 0.0)
                {
                    let out = ekf.output();
                    let yaw = out.state[8];
                    let (sp, cp) = yaw.sin_cos();
                    let diff = if self.settings.fast_disturbance {
                        out.disturbance
                            - self.model_force / self.params.mass
                            - self.fast_disturbance
                    } else {
                        out.disturbance - lp
                    };
                    // Heading frame; R e₃ ≈ (θ, −φ, 1) there.
                    let (hx, hy) = (cp * diff.x + sp * diff.y, -sp * diff.x + cp * diff.y);
                    let d_roll = (hy / tm).clamp(-0.05, 0.05);
                    let d_pitch = (-hx / tm).clamp(-0.05, 0.05);
                    let c = self.settings.tilt_gain * h;
                    let (cr, cpit) = (c * d_roll, c * d_pitch);
                    let (roll, pitch, yaw_m) = self.madgwick.euler_zyx();
                    self.madgwick.q =
                        estimator::Quaternion::from_euler_zyx(roll - cr, pitch - cpit, yaw_m);
                    let ki = self.settings.tilt_bias_gain * h;
                    self.madgwick.gyro_bias.x =
                        (self.madgwick.gyro_bias.x + ki * d_roll).clamp(-0.05, 0.05);
                    self.madgwick.gyro_bias.y =
                        (self.madgwick.gyro_bias.y + ki * d_pitch).clamp(-0.05, 0.05);
                    // d̃ shifted by (T/m) J Δ, J Δ = (Δθ, −Δφ) in the heading frame.
                    let (a, b) = (tm * cpit, -tm * cr);
                    ekf.shift_tilt(cr, cpit, cp * a - sp * b, sp * a + cp * b);
                    self.tilt_corrected += Vector3::new(cr, cpit, 0.0);
                }
                if ekf.constrain_above_ground() {
                    self.stats.below_ground = self.stats.below_ground.saturating_add(1);
                }
                if self.on_ground || self.touched_down {
                    // Resting on the ground (a zero-velocity update): it pushes back whatever
                    // the thrust does not carry. Without this, a landing left the EKF with the
                    // flight's d̃ while the thrust stopped: the estimate fell 1-2 m through the
                    // ground for seconds (SIL), and the flight's d̃_x,y sent the next take-off
                    // sideways.
                    let x = ekf.output().state;
                    let tilt = x[6].cos() * x[7].cos();
                    ekf.rest(self.params.gravity - thrust_now / self.params.mass * tilt);
                    if self.settings.fast_disturbance {
                        // d̃_x,y keeps its known input: the random walk's part is what rest zeroes.
                        let known = self.model_force / self.params.mass + self.fast_disturbance;
                        ekf.shift_disturbance(&Vector3::new(known.x, known.y, 0.0));
                    }
                }
                // The residual over the model's force: the part the filter learned.
                let model = self.model_force / self.params.mass;
                let d = if self.on_ground || self.touched_down {
                    -model // the ground's push is no disturbance to fly against
                } else {
                    ekf.output().disturbance - model - self.fast_disturbance
                };
                if self.on_ground || self.touched_down {
                    self.feedforward_disturbance = Some(d);
                    self.fast_feedforward = Vector3::zeros();
                } else if d.iter().all(|v| v.is_finite()) {
                    let lp = self.feedforward_disturbance.get_or_insert(d);
                    if h > 0.0 && h <= 0.1 {
                        let tau = self.settings.feedforward_time_constant.max(0.0);
                        *lp += (d - *lp) * (h / (tau + h));
                        let tau = self.settings.fast_feedforward_time_constant.max(0.0);
                        self.fast_feedforward +=
                            (self.fast_disturbance - self.fast_feedforward) * (h / (tau + h));
                    }
                }
            }
            None => {
                // Dead reckoning from rest at the start (scenario contract: the vehicle starts
                // at rest) with the commanded thrust and Madgwick's attitude, so that a command
                // given before the first sample (the agent's first step) is accounted for.
                // An external force (a payload's pull) shows in the accelerometer: it enters the
                // dead reckoning and, low-passed, the hover hold and the EKF's initial d̃_z.
                let h = sample.t - t_prev;
                let shown = if saturated {
                    Vector3::zeros()
                } else {
                    estimator::ekf::accelerometer_disturbance(
                        &self.params,
                        &attitude,
                        &self.dr_v,
                        thrust_now,
                        &sample.accel,
                    )
                };
                if h > 0.0 && h <= 0.1 {
                    // On the ground the first sample sets it: a vehicle at rest there shows
                    // the ground's push (g) from the start, and a low-pass from zero would
                    // dead-reckon a fall out of it. (In the air the first samples may show a
                    // start-up transient, which the low-pass keeps out.)
                    let blend = if self.on_ground && self.stats.imu_samples <= 1 {
                        1.0
                    } else {
                        h / (HOLD_DISTURBANCE_TIME_CONSTANT + h)
                    };
                    self.hold_disturbance += (shown - self.hold_disturbance) * blend;
                    // The dead reckoning integrates what the accelerometer shows now: the
                    // low-pass (the hold's, against noise in the command) lags a change of the
                    // pull by its time constant, which became a velocity error the EKF then
                    // started from (a payload lighter than the mission's: 7 cm/s, a 0.15 m
                    // altitude error for seconds). A saturated sample shows nothing: the hold's.
                    let shown_z = if saturated {
                        self.hold_disturbance.z
                    } else {
                        shown.z
                    };
                    let axis = model::rotation::zyx_thrust_axis(roll, pitch, yaw);
                    let a = axis * (u[0] / self.params.mass)
                        - self.dr_v * (self.params.air_friction / self.params.mass)
                        - Vector3::z() * self.params.gravity
                        + Vector3::z() * shown_z;
                    self.dr_s += self.dr_v * h + a * (0.5 * h * h);
                    self.dr_v += a * h;
                }
                if !self.calibrated {
                    return;
                }
                if self.pending_fix.take().is_none() || self.fix_count == 0 {
                    return;
                }
                // The mean of the fixes so far, each moved by the dead-reckoned displacement.
                let p = self.fix_sum / f64::from(self.fix_count) + self.dr_s;
                let mut x0 = State::zeros();
                x0.fixed_rows_mut::<3>(0).copy_from(&p);
                x0.fixed_rows_mut::<3>(3).copy_from(&self.dr_v);
                x0.fixed_rows_mut::<3>(6).copy_from(&attitude);
                x0.fixed_rows_mut::<3>(9).copy_from(&rates);
                let mut settings = self.settings.ekf;
                settings.r_position = self.fix_variance;
                // The mean of n fixes: its variance is a n-th of one fix's.
                let mut p0 = settings.initial_covariance;
                for i in 0..3 {
                    p0[i] = self.fix_variance[i] / f64::from(self.fix_count);
                }
                settings.initial_covariance = p0;
                let filter = if self.settings.full_ekf {
                    Ekf15::new(self.params, settings, &x0).map(Filter::Full)
                } else {
                    DecoupledEkf::new(self.params, settings, &x0).map(Filter::Decoupled)
                };
                // The accelerometer has shown the vertical pull since the start: begin there;
                // horizontally at the model's pull (the fixes correct it).
                let filter = filter.map(|mut f| {
                    let d = Vector3::new(
                        self.model_force.x / self.params.mass,
                        self.model_force.y / self.params.mass,
                        self.hold_disturbance.z,
                    );
                    match &mut f {
                        Filter::Full(e) => e.x.fixed_rows_mut::<3>(12).copy_from(&d),
                        Filter::Decoupled(e) => e.x_pos.fixed_rows_mut::<3>(6).copy_from(&d),
                    }
                    f
                });
                match filter {
                    Ok(ekf) => {
                        self.ekf = Some(ekf);
                        self.fast_disturbance = Vector3::zeros();
                    }
                    Err(_) => self.stats.ekf_failures = self.stats.ekf_failures.saturating_add(1),
                }
            }
        }
    }

    /// The heading `ψ_mag = α − atan2(m_l,y, m_l,x)` a body-frame field `mag` shows at roll φ
    /// and pitch θ, with `m_l = R_y(θ) R_x(φ) m_b` the field in the level (heading) frame and
    /// α = [`ObserverSettings::field_heading`]; `None` for a field with no horizontal part.
    fn magnetic_heading(&self, mag: &Vector3<f64>, roll: f64, pitch: f64) -> Option<f64> {
        let level = model::rotation::zyx(roll, pitch, 0.0) * mag;
        let horizontal = level.x.hypot(level.y);
        (horizontal.is_finite() && horizontal > 1e-9 * mag.norm().max(1e-300))
            .then(|| estimator::ekf::wrap_pi(self.settings.field_heading - level.y.atan2(level.x)))
    }

    /// One magnetometer sample `h` \[s\] after the previous IMU sample: the yaw estimate moves
    /// towards the magnetic heading by [`ObserverSettings::heading_gain`], the gyro's z bias by
    /// [`ObserverSettings::heading_bias_gain`] (roll and pitch untouched). A non-finite or zero
    /// sample, or one whose magnitude is off the calibrated field, is refused and counted.
    fn heading_loop(&mut self, mag: &Vector3<f64>, h: f64) {
        let norm = mag.norm();
        let valid = norm.is_finite() && norm > 0.0;
        // Without a calibration mean the first valid sample sets the reference magnitude.
        let reference = match self.field_norm {
            Some(r) => r,
            None if valid => *self.field_norm.insert(norm),
            None => 0.0,
        };
        let usable =
            valid && (norm - reference).abs() <= self.settings.max_field_deviation * reference;
        let (roll, pitch, yaw) = self.madgwick.euler_zyx();
        let Some(psi) = usable
            .then(|| self.magnetic_heading(mag, roll, pitch))
            .flatten()
        else {
            self.stats.mag_rejected = self.stats.mag_rejected.saturating_add(1);
            return;
        };
        self.stats.mag_samples = self.stats.mag_samples.saturating_add(1);
        if !(h > 0.0 && h <= 0.1) {
            return;
        }
        let error = estimator::ekf::wrap_pi(psi - yaw);
        let kp = self.settings.heading_gain * h;
        if kp > 0.0 {
            self.madgwick.q = estimator::Quaternion::from_euler_zyx(roll, pitch, yaw + kp * error);
        }
        let ki = self.settings.heading_bias_gain * h;
        if ki > 0.0 {
            // The estimate lags the field (error > 0): the corrected rate is too small, so the
            // bias subtracted from the gyro is too large.
            self.madgwick.gyro_bias.z = (self.madgwick.gyro_bias.z - ki * error).clamp(-0.05, 0.05);
        }
    }

    /// One UWB sample: a position fix by weighted least squares, kept for the next EKF step.
    ///
    /// Once the EKF runs, a fix the innovation gate refuses is tried again without its one
    /// range that disagrees with the prediction (normalised range innovation above χ²₁(0.999),
    /// every other range within): with four anchors one outlier range biases the whole
    /// least-squares fix (there is a single redundant range, so the residual hardly shows it),
    /// while the prediction singles it out. The three others then give the fix (Norrdine's two
    /// roots, the one nearer the prediction).
    pub fn ranges(&mut self, sample: &RangeSample) {
        let n = sample.count.min(MAX_ANCHORS);
        let (anchors, ranges) = (&sample.anchors[..n], &sample.ranges[..n]);
        let ok = n >= 4
            && ranges.iter().all(|r| r.is_finite() && *r > 0.0)
            && anchors.iter().all(|a| a.iter().all(|c| c.is_finite()));
        if !ok {
            self.stats.ranges_rejected = self.stats.ranges_rejected.saturating_add(1);
            return;
        }
        let w = 1.0 / (self.settings.range_std * self.settings.range_std);
        let weights = [w; MAX_ANCHORS];
        let solved = multilaterate(anchors, ranges, Some(&weights[..n]))
            .ok()
            .filter(|fix| fix.rms_residual <= self.settings.max_rms_residual);
        let residual = solved.map_or(f64::INFINITY, |fix| fix.rms_residual);
        let full = solved
            .and_then(|fix| Some((fix.position, self.fix_covariance(anchors, &fix.position)?)));
        let passes = |this: &Self, fix: &(Vector3<f64>, Vector3<f64>)| {
            this.ekf
                .as_ref()
                .is_none_or(|_| this.nis(&fix.0, &fix.1) <= this.settings.fix_gate)
        };
        let (position, r) = match full {
            Some(fix) if passes(self, &fix) => {
                if self.ekf.is_some() {
                    self.note_innovation(&fix.0, &fix.1);
                }
                fix
            }
            _ => {
                if let Some(fix) = self
                    .isolated_fix(anchors, ranges)
                    .filter(|fix| passes(self, fix))
                {
                    self.note_innovation(&fix.0, &fix.1);
                    self.stats.ranges_isolated = self.stats.ranges_isolated.saturating_add(1);
                    fix
                } else if let Some(fix) = full {
                    // Gated (an EKF runs, or `passes` had held).
                    self.note_innovation(&fix.0, &fix.1);
                    // Locked out for longer than `recover_after`: the estimate, not the fixes,
                    // is wrong — when the fix's ranges agree with each other. One with a
                    // residual over `recovery_max_rms` may hide an outlier range (which the
                    // drifted prediction could not single out): re-initialising there moved
                    // the estimate 2.5 m up, and the vehicle dived into the ground (soak).
                    if !(sample.t - self.last_accepted_fix_t > self.settings.recover_after)
                        || residual > self.settings.recovery_max_rms
                    {
                        self.stats.fixes_gated = self.stats.fixes_gated.saturating_add(1);
                        return;
                    }
                    if let Some(ekf) = &mut self.ekf {
                        ekf.reinitialise_position(
                            &fix.0,
                            &fix.1,
                            self.settings.recovery_velocity_variance,
                        );
                    }
                    self.stats.recoveries = self.stats.recoveries.saturating_add(1);
                    fix
                } else {
                    self.stats.fixes_rejected_residual =
                        self.stats.fixes_rejected_residual.saturating_add(1);
                    return;
                }
            }
        };
        self.last_accepted_fix_t = sample.t;
        self.fix_variance = r;
        if let Some(ekf) = &mut self.ekf {
            ekf.set_r_position(r);
        }
        if self.pending_fix.replace(position).is_some() {
            self.stats.fixes_overwritten = self.stats.fixes_overwritten.saturating_add(1);
        }
        self.last_fix = Some(position);
        if self.ekf.is_none() {
            self.fix_sum += position - self.dr_s;
            self.fix_count += 1;
        }
        self.stats.fixes = self.stats.fixes.saturating_add(1);
    }

    /// The variances of a fix at `position` from `anchors`: the diagonal of σ² (JᵀJ)⁻¹ (J: unit
    /// vectors to the anchors), the EKF's position noise for this fix; None for a degenerate
    /// geometry.
    fn fix_covariance(
        &self,
        anchors: &[Vector3<f64>],
        position: &Vector3<f64>,
    ) -> Option<Vector3<f64>> {
        let mut jtj = nalgebra::Matrix3::zeros();
        for a in anchors {
            let d = position - a;
            let r = d.norm();
            if r > 0.0 {
                let u = d / r;
                jtj += u * u.transpose();
            }
        }
        let var = self.settings.range_std * self.settings.range_std;
        let r = jtj.try_inverse()?.diagonal().map(|v| (v * var).max(1e-6));
        r.iter().all(|v| v.is_finite()).then_some(r)
    }

    /// The normalised innovation square `Σᵢ (p_fix − p̂)ᵢ² / (Pᵢᵢ + Rᵢᵢ)` of a fix (∞ without
    /// an EKF).
    fn nis(&self, position: &Vector3<f64>, r: &Vector3<f64>) -> f64 {
        let Some(ekf) = &self.ekf else {
            return f64::INFINITY;
        };
        let d2: f64 = (0..3)
            .map(|i| {
                (position[i] - ekf.output().state[i]).powi(2) / (ekf.position_variance(i) + r[i])
            })
            .sum();
        if d2.is_nan() { f64::INFINITY } else { d2 }
    }

    /// Keeps the innovation of the newest fix tested by the gate (diagnostics).
    fn note_innovation(&mut self, position: &Vector3<f64>, r: &Vector3<f64>) {
        if let Some(ekf) = &self.ekf {
            self.last_innovation = position - ekf.output().state.fixed_rows::<3>(0);
            self.last_nis = self.nis(position, r);
        }
    }

    /// A fix without the one range that is an outlier against the prediction ([`Self::ranges`]),
    /// with its variances; None when no single range explains the disagreement.
    fn isolated_fix(
        &self,
        anchors: &[Vector3<f64>],
        ranges: &[f64],
    ) -> Option<(Vector3<f64>, Vector3<f64>)> {
        let ekf = self.ekf.as_ref()?;
        let x = ekf.output().state;
        let predicted = Vector3::new(x[0], x[1], x[2]);
        let variance = Vector3::new(
            ekf.position_variance(0),
            ekf.position_variance(1),
            ekf.position_variance(2),
        );
        let sigma2 = self.settings.range_std * self.settings.range_std;
        let mut worst = (0, 0.0);
        let mut outliers = 0;
        for (k, (a, r)) in anchors.iter().zip(ranges).enumerate() {
            let d = predicted - a;
            let distance = d.norm();
            if !(distance > 0.0) {
                return None;
            }
            let u = d / distance;
            let nis = (r - distance).powi(2) / (sigma2 + u.component_mul(&u).dot(&variance));
            if !nis.is_finite() {
                return None;
            }
            if nis > RANGE_GATE {
                outliers += 1;
            }
            if nis > worst.1 {
                worst = (k, nis);
            }
        }
        if outliers != 1 {
            return None;
        }
        let mut kept_anchors = [Vector3::zeros(); MAX_ANCHORS];
        let mut kept_ranges = [0.0; MAX_ANCHORS];
        let mut m = 0;
        for k in (0..anchors.len()).filter(|k| *k != worst.0) {
            kept_anchors[m] = anchors[k];
            kept_ranges[m] = ranges[k];
            m += 1;
        }
        let position = if m >= 4 {
            let weights = [1.0 / sigma2; MAX_ANCHORS];
            let fix = multilaterate(&kept_anchors[..m], &kept_ranges[..m], Some(&weights[..m]))
                .ok()
                .filter(|fix| fix.rms_residual <= self.settings.max_rms_residual)?;
            fix.position
        } else if m == 3 {
            let roots = estimator::multilateration::trilaterate3(
                &[kept_anchors[0], kept_anchors[1], kept_anchors[2]],
                &[kept_ranges[0], kept_ranges[1], kept_ranges[2]],
            )
            .ok()?;
            let [a, b] = roots;
            if (a - predicted).norm() <= (b - predicted).norm() {
                a
            } else {
                b
            }
        } else {
            return None;
        };
        let r = self.fix_covariance(&kept_anchors[..m], &position)?;
        Some((position, r))
    }

    /// Whether the EKF runs (calibrated and a first fix arrived).
    pub fn is_initialised(&self) -> bool {
        self.ekf.is_some()
    }

    /// Seconds since the first IMU sample (0 before it).
    pub fn running_for(&self) -> f64 {
        self.first_t.map_or(0.0, |t0| self.last_t - t0)
    }

    /// The state estimate (3.23), once initialised.
    pub fn state(&self) -> Option<State> {
        self.ekf.as_ref().map(|e| e.output().state)
    }

    /// The state estimate predicted from the newest IMU sample to time `t` \[s\] with the
    /// current input (the model of (3.72)/(3.74)), so that a control step between IMU samples
    /// does not act on a stale estimate. `t` outside (last sample, last sample + 0.1 s] gives
    /// the unpredicted estimate.
    pub fn state_at(&self, t: f64) -> Option<State> {
        let ekf = self.ekf.as_ref()?;
        let dt = t - self.last_t;
        if !(dt > 0.0 && dt <= 0.1) {
            return Some(ekf.output().state);
        }
        let (u, _) = self.actuator_over(self.last_t, t);
        let x = ekf.predict(&self.params, &u, dt);
        x.iter()
            .all(|v| v.is_finite())
            .then_some(x)
            .or(Some(ekf.output().state))
    }

    /// Before the EKF runs, the vertical external force the accelerometer has shown
    /// `m d̃_z` \[N\] (low-passed; 0 once the EKF runs or without samples): what the hover hold
    /// must carry besides the vehicle's weight.
    pub fn hold_force_z(&self) -> f64 {
        if self.ekf.is_some() {
            0.0
        } else {
            self.params.mass * self.hold_disturbance.z
        }
    }

    /// The external force the controller feeds forward \[N, world frame\], once initialised:
    /// the model's force ([`Observer::set_model_force`]) plus the filter's residual `m d̃ −
    /// D_model`, low-passed ([`ObserverSettings::feedforward_time_constant`]). Without a model
    /// this is the low-passed `m d̃`.
    pub fn disturbance_force(&self) -> Option<Vector3<f64>> {
        self.feedforward_disturbance
            .map(|d| self.model_force + (d + self.fast_feedforward) * self.params.mass)
    }

    /// The external force the mission's model predicts for the coming period \[N, world
    /// frame\]: the planned tether pull (3.36) the controller feeds forward. The EKF's d̃ is
    /// moved by each change of it ([`estimator::DecoupledEkf::shift_disturbance`]), so that the
    /// filter learns only the residual the model misses and the pull is not counted twice;
    /// before the first IMU sample it is also the hover hold's start. Non-finite forces are
    /// refused (counted with the inputs); the previous one is kept.
    pub fn set_model_force(&mut self, force: &Vector3<f64>) {
        if !force.iter().all(|v| v.is_finite()) {
            self.stats.inputs_rejected = self.stats.inputs_rejected.saturating_add(1);
            return;
        }
        let delta = (force - self.model_force) / self.params.mass;
        match &mut self.ekf {
            Some(f) => {
                f.shift_disturbance(&delta);
            }
            None if self.stats.imu_samples == 0 => {
                self.hold_disturbance = force / self.params.mass;
            }
            None => {}
        }
        self.model_force = *force;
    }

    /// The model's force in use ([`Observer::set_model_force`]) \[N\].
    pub fn model_force(&self) -> Vector3<f64> {
        self.model_force
    }

    /// Madgwick's attitude `(roll, pitch, yaw)`.
    pub fn madgwick_attitude(&self) -> (f64, f64, f64) {
        self.madgwick.euler_zyx()
    }

    /// The gyro bias in use \[rad/s\].
    pub fn gyro_bias(&self) -> Vector3<f64> {
        self.madgwick.gyro_bias
    }

    /// The newest accepted position fix.
    pub fn last_fix(&self) -> Option<Vector3<f64>> {
        self.last_fix
    }

    /// Variances of the newest accepted fix from the anchor geometry \[m²\].
    pub fn fix_variance(&self) -> Vector3<f64> {
        self.fix_variance
    }

    /// The innovation `fix − p̂` of the newest fix the gate tested and its normalised square
    /// `Σᵢ vᵢ² / (Pᵢᵢ + Rᵢᵢ)` (zeros before the EKF runs).
    pub fn last_innovation(&self) -> (Vector3<f64>, f64) {
        (self.last_innovation, self.last_nis)
    }

    /// Variances of the position filter's states `[x y z v_x v_y v_z d̃_x d̃_y d̃_z]`, once
    /// initialised.
    pub fn position_filter_variances(&self) -> Option<[f64; 9]> {
        self.ekf.as_ref().map(|e| e.position_filter_variances())
    }

    /// Roll and pitch corrections the tilt loop has applied so far \[rad\] (z unused).
    pub fn tilt_corrected(&self) -> Vector3<f64> {
        self.tilt_corrected
    }

    /// Counters.
    pub fn stats(&self) -> ObserverStats {
        self.stats
    }

    /// The EKF's counters, once initialised.
    pub fn ekf_stats(&self) -> Option<estimator::EkfStats> {
        self.ekf.as_ref().map(|e| e.stats())
    }
}
