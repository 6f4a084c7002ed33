//! Metrics of a run, as data (serde `Serialize`, e.g. to JSON), and as a plain-text table.
//!
//! Per vehicle and axis (x, y, z, yaw), relative to the **last** reference change of that axis
//! (a step from `r₀` to `r₁` at `t_s`; when the reference never changes but the vehicle starts
//! more than [`STEP_THRESHOLD`] away from it, the step is from the initial value to the first
//! reference at t = 0). With `p(t) = (y(t) − r₀)/(r₁ − r₀)`, linearly interpolated between
//! samples:
//!
//! * rise time: from `p` first reaching 0.1 to first reaching 0.9;
//! * settling time: from `t_s` to the last entry into `|p − 1| ≤ 0.02` (staying inside to the
//!   end; `None` when outside at the end);
//! * overshoot: `max(0, max p − 1)` in % of the step size;
//! * steady-state error: `|mean of y over the last 0.5 s − final reference|`;
//! * max absolute error: `max |y − r|` after the step (over the whole run without one).
//!
//! Yaw errors are wrapped to (−π, π]. Per vehicle also: the largest horizontal position error,
//! the altitude dip (largest `|z − z_ref|` from the first horizontal reference change on; `None`
//! without one), the time with the actuators saturated, the count of out-of-range commands, ground
//! contacts and the fastest impact; across vehicles, the smallest distance between two vehicles
//! at the control steps (`None` for one vehicle).
//!
//! Formation and target tracking (thesis 4.1.2–4.1.3):
//!
//! * `e_f` (4.1): the thesis writes `e_f = 1/N Σ_k Σ_i (x̂_i,k − x_i,ref,k)`, a sum of signed
//!   vectors; we use their Euclidean norms, `e_f = Σ_i e_f,i` with
//!   `e_f,i = 1/K_i Σ_k ‖x̂^{xy}_i,k − x_i,ref,k‖` over the `K_i` steps at which vehicle i reported a
//!   formation reference x_i,ref ([`crate::Autopilot::formation_reference`]; the reference it
//!   computed from the information it had, as in the thesis). `None` without formation references.
//! * `formation_distance_error`: strategy-independent check from the true positions, the mean over
//!   steps and constrained pairs of `|‖x_i − x_j‖ − d_ij|` (x-y), when the scenario has a `[formation]`.
//! * Target sets: a new set begins at each control step where any vehicle's x-y reference changes.
//!   `toa[s]`: time from the start of set `s` to the first step within that set (or the first
//!   step of the next set, when an arrival schedule switched there) at which every
//!   vehicle is within the vicinity (0.02 m by default, `[schedule] vicinity`) of its x-y reference;
//!   `toa_final`: the run time at which that happens for the last set (the TOA of Fig. 4.6).
//! * `position_variance` per vehicle: variance of x, y, z over the second half of the run
//!   (Table 4.2's stationary-formation measure).

use crate::trace::{Event, VehicleTrace};
use serde::Serialize;
use std::fmt::Write;

/// Smallest initial offset from a constant reference counted as a step \[m or rad\].
pub const STEP_THRESHOLD: f64 = 1e-3;
/// Settling band, a fraction of the step size.
pub const SETTLING_BAND: f64 = 0.02;
/// Window at the end of the run for the steady-state error \[s\].
pub const STEADY_STATE_WINDOW: f64 = 0.5;

/// Metrics of one axis of one vehicle.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct AxisMetrics {
    /// Time of the last reference change \[s\], `None` without a step.
    pub step_time: Option<f64>,
    /// Signed size of that step \[m or rad\].
    pub step_size: Option<f64>,
    /// 10 % → 90 % rise time \[s\].
    pub rise_time: Option<f64>,
    /// ±2 % settling time after the step \[s\].
    pub settling_time: Option<f64>,
    /// Overshoot \[% of the step size\].
    pub overshoot: Option<f64>,
    /// `|mean of the last 0.5 s − final reference|` \[m or rad\].
    pub steady_state_error: f64,
    /// Largest `|y − r|` after the step, or over the run without one \[m or rad\].
    pub max_abs_error: f64,
}

/// Metrics of one vehicle.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct VehicleMetrics {
    /// Index of the vehicle.
    pub vehicle: usize,
    /// Along x.
    pub x: AxisMetrics,
    /// Along y.
    pub y: AxisMetrics,
    /// Along z.
    pub z: AxisMetrics,
    /// Heading.
    pub yaw: AxisMetrics,
    /// Largest horizontal distance to the reference over the run \[m\].
    pub max_horizontal_error: f64,
    /// Largest `|z − z_ref|` from the first horizontal reference change on \[m\].
    pub altitude_dip: Option<f64>,
    /// Time with the actuators saturated \[s\].
    pub time_saturated: f64,
    /// Commands with a motor outside `[pwm_min, pwm_max]` (or not finite) before clamping.
    pub pwm_out_of_range: usize,
    /// Number of ground contacts.
    pub ground_contacts: usize,
    /// Fastest impact speed \[m/s\].
    pub max_impact_speed: Option<f64>,
    /// Variance of x, y, z over the second half of the run \[m²\] (Table 4.2).
    pub position_variance: [f64; 3],
}

/// Metrics of a run.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Metrics {
    /// Per vehicle.
    pub vehicles: Vec<VehicleMetrics>,
    /// Smallest distance between two vehicles at the control steps \[m\] (`None` for one).
    pub min_inter_vehicle_distance: Option<f64>,
    /// The same as `min_inter_vehicle_distance` (the name the Python side uses) \[m\].
    pub min_distance: Option<f64>,
    /// Formation error (4.1) with norms, summed over the vehicles \[m\] (module docs).
    pub e_f: Option<f64>,
    /// Per vehicle `e_f,i` \[m\] (serialised with NaN for `None`: `null` in JSON, `nan` in TOML).
    #[serde(serialize_with = "options_as_nan")]
    pub e_f_per_vehicle: Vec<Option<f64>>,
    /// Mean `|‖x_i − x_j‖ − d_ij|` over steps and pairs \[m\], with a scenario formation.
    pub formation_distance_error: Option<f64>,
    /// Start times of the target sets \[s\].
    pub target_sets: Vec<f64>,
    /// Per target set, time from its start until all vehicles are within the vicinity \[s\]
    /// (serialised with NaN for `None`).
    #[serde(serialize_with = "options_as_nan")]
    pub toa: Vec<Option<f64>>,
    /// Run time at which all vehicles are first within the vicinity of the last target set \[s\].
    pub toa_final: Option<f64>,
    /// Vicinity used for `toa` \[m\].
    pub toa_vicinity: f64,
    /// Smallest x-y distance of any vehicle to any static obstacle over the run \[m\] (None
    /// without obstacles).
    pub min_obstacle_distance: Option<f64>,
    /// Payload metrics (None without a payload).
    pub payload: Option<PayloadMetrics>,
    /// Smallest PWM headroom over the run and the vehicles: `min(u − u_min, u_max − u)` of the
    /// applied commands \[%\] (negative never: commands are clamped; 0 = saturated).
    pub pwm_headroom: f64,
}

/// How the payload was carried.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct PayloadMetrics {
    /// Distance of the payload's centre of mass from its reference at the end \[m\].
    pub final_position_error: f64,
    /// Largest distance from its reference over the run \[m\].
    pub max_position_error: f64,
    /// RMS distance from the reference over the run \[m\].
    pub position_error_rms: f64,
    /// Largest rotation angle between the payload's orientation and its reference \[deg\].
    pub max_orientation_error_deg: f64,
    /// Largest tilt (angle of the payload's normal from its reference's normal) \[deg\].
    pub max_tilt_error_deg: f64,
    /// Largest angular rate of the payload: its swing \[rad/s\].
    pub max_swing_rate: f64,
    /// Tethers going from taut to slack (tension below [`crate::payload::SLACK_TENSION`]),
    /// counted at the plant rate.
    pub slack_events: usize,
    /// Smallest tether tension at the plant rate \[N\].
    pub min_tension: f64,
    /// Largest tether tension \[N\].
    pub max_tension: f64,
    /// Time from the last payload reference change until the payload is within 0.1 m of it
    /// for good \[s\] (None: never).
    pub arrival_time: Option<f64>,
}

fn options_as_nan<S: serde::Serializer>(v: &[Option<f64>], s: S) -> Result<S::Ok, S::Error> {
    s.collect_seq(v.iter().map(|x| x.unwrap_or(f64::NAN)))
}

/// Default TOA vicinity \[m\] (4.1.2).
pub const TOA_VICINITY: f64 = 0.02;

fn xy_distance(s: &model::State, r: &nalgebra::Vector3<f64>) -> f64 {
    ((s[0] - r[0]).powi(2) + (s[1] - r[1]).powi(2)).sqrt()
}

fn variance(values: impl Iterator<Item = f64> + Clone) -> f64 {
    let n = values.clone().count();
    if n == 0 {
        return 0.0;
    }
    let mean = values.clone().sum::<f64>() / n as f64;
    values.map(|v| (v - mean).powi(2)).sum::<f64>() / n as f64
}

fn wrap_angle(a: f64) -> f64 {
    let w =
        (a + std::f64::consts::PI).rem_euclid(2.0 * std::f64::consts::PI) - std::f64::consts::PI;
    if w == -std::f64::consts::PI {
        std::f64::consts::PI
    } else {
        w
    }
}

/// Time at which `p` first reaches `level` from index `from` on, interpolated.
fn first_crossing(t: &[f64], p: &[f64], from: usize, level: f64) -> Option<f64> {
    let j = (from..p.len()).find(|&j| p[j] >= level)?;
    if j == from {
        return Some(t[j]);
    }
    let (p0, p1) = (p[j - 1], p[j]);
    Some(t[j - 1] + (level - p0) / (p1 - p0) * (t[j] - t[j - 1]))
}

/// Metrics of one signal `y` tracking the reference `r`, both sampled at times `t`.
pub fn axis_metrics(t: &[f64], y: &[f64], r: &[f64]) -> AxisMetrics {
    let n = t.len().min(y.len()).min(r.len());
    if n == 0 {
        return AxisMetrics::default();
    }
    let (t, y, r) = (&t[..n], &y[..n], &r[..n]);
    let t_end = t[n - 1];
    let window: Vec<f64> = (0..n)
        .filter(|&j| t[j] >= t_end - STEADY_STATE_WINDOW - 1e-9)
        .map(|j| y[j])
        .collect();
    let mean = window.iter().sum::<f64>() / window.len() as f64;
    let steady_state_error = (mean - r[n - 1]).abs();

    let step = match (1..n).rev().find(|&k| r[k] != r[k - 1]) {
        Some(k) => Some((k, r[k - 1], r[k])),
        None if (y[0] - r[0]).abs() > STEP_THRESHOLD => Some((0, y[0], r[0])),
        None => None,
    };
    let Some((k0, from, to)) = step else {
        let max_abs_error = (0..n).map(|j| (y[j] - r[j]).abs()).fold(0.0, f64::max);
        return AxisMetrics {
            steady_state_error,
            max_abs_error,
            ..AxisMetrics::default()
        };
    };
    let size = to - from;
    let t_step = t[k0];
    let p: Vec<f64> = y.iter().map(|v| (v - from) / size).collect();
    let rise_time = match (
        first_crossing(t, &p, k0, 0.1),
        first_crossing(t, &p, k0, 0.9),
    ) {
        (Some(a), Some(b)) => Some(b - a),
        _ => None,
    };
    let err = |j: usize| (p[j] - 1.0).abs();
    let settling_time = match (k0..n).rev().find(|&j| err(j) > SETTLING_BAND) {
        None => Some(0.0),
        Some(j) if j + 1 == n => None,
        Some(j) => {
            let (e0, e1) = (err(j), err(j + 1));
            let frac = (e0 - SETTLING_BAND) / (e0 - e1);
            Some(t[j] + frac * (t[j + 1] - t[j]) - t_step)
        }
    };
    let peak = p[k0..].iter().copied().fold(f64::NEG_INFINITY, f64::max);
    let overshoot = Some(((peak - 1.0) * 100.0).max(0.0));
    let max_abs_error = (k0..n).map(|j| (y[j] - r[j]).abs()).fold(0.0, f64::max);
    AxisMetrics {
        step_time: Some(t_step),
        step_size: Some(size),
        rise_time,
        settling_time,
        overshoot,
        steady_state_error,
        max_abs_error,
    }
}

fn vehicle_metrics<T>(
    vehicle: usize,
    t: &[f64],
    trace: &VehicleTrace<T>,
    events: &[Event],
    control_dt: f64,
) -> VehicleMetrics {
    let axis = |i: usize| {
        let y: Vec<f64> = trace.states.iter().map(|s| s[i]).collect();
        let r: Vec<f64> = trace.references.iter().map(|r| r.position[i]).collect();
        axis_metrics(t, &y, &r)
    };
    let r_yaw: Vec<f64> = trace.references.iter().map(|r| r.yaw).collect();
    let y_yaw: Vec<f64> = trace
        .states
        .iter()
        .zip(&r_yaw)
        .map(|(s, r)| r + wrap_angle(s[8] - r))
        .collect();
    let n = trace.states.len().min(trace.references.len());
    let max_horizontal_error = (0..n)
        .map(|j| {
            let s = &trace.states[j];
            let r = &trace.references[j].position;
            ((s[0] - r[0]).powi(2) + (s[1] - r[1]).powi(2)).sqrt()
        })
        .fold(0.0, f64::max);
    let first_horizontal = (1..n).find(|&k| {
        let (a, b) = (
            &trace.references[k - 1].position,
            &trace.references[k].position,
        );
        a[0] != b[0] || a[1] != b[1]
    });
    let altitude_dip = first_horizontal.map(|k0| {
        (k0..n)
            .map(|j| (trace.states[j][2] - trace.references[j].position[2]).abs())
            .fold(0.0, f64::max)
    });
    // The last sample's command is never applied.
    let applied = trace.saturated.len().saturating_sub(1);
    let time_saturated =
        trace.saturated[..applied].iter().filter(|&&s| s).count() as f64 * control_dt;
    let impacts: Vec<f64> = events
        .iter()
        .filter_map(|e| match e {
            Event::GroundContact(c) if c.vehicle == vehicle => Some(c.impact_speed),
            _ => None,
        })
        .collect();
    let half = t.last().copied().unwrap_or(0.0) / 2.0;
    let second_half = |i: usize| {
        trace
            .states
            .iter()
            .zip(t)
            .filter(move |(_, t)| **t >= half - 1e-9)
            .map(move |(s, _)| s[i])
    };
    let position_variance = [
        variance(second_half(0)),
        variance(second_half(1)),
        variance(second_half(2)),
    ];
    VehicleMetrics {
        position_variance,
        vehicle,
        x: axis(0),
        y: axis(1),
        z: axis(2),
        yaw: axis_metrics(t, &y_yaw, &r_yaw),
        max_horizontal_error,
        altitude_dip,
        time_saturated,
        pwm_out_of_range: trace.out_of_range_commands,
        ground_contacts: impacts.len(),
        max_impact_speed: impacts.iter().copied().reduce(f64::max),
    }
}

/// The closest any vehicle came to an obstacle's centre in x-y \[m\]; None without obstacles.
pub fn min_obstacle_distance<T>(traces: &[VehicleTrace<T>], obstacles: &[[f64; 2]]) -> Option<f64> {
    traces
        .iter()
        .flat_map(|trace| trace.states.iter())
        .flat_map(|x| {
            obstacles
                .iter()
                .map(move |o| (x[0] - o[0]).hypot(x[1] - o[1]))
        })
        .reduce(f64::min)
}

/// Payload metrics from its trace (`t`: the control-step times).
pub fn payload_metrics(t: &[f64], trace: &crate::trace::PayloadTrace) -> PayloadMetrics {
    let errors: Vec<f64> = trace
        .states
        .iter()
        .zip(&trace.references)
        .map(|(s, r)| (s.position - r.position).norm())
        .collect();
    let mut max_orientation: f64 = 0.0;
    let mut max_tilt: f64 = 0.0;
    for (s, r) in trace.states.iter().zip(&trace.references) {
        let desired = crate::payload::pose_orientation(r);
        max_orientation = max_orientation.max(desired.angle_to(&s.orientation));
        let normal = s.orientation * nalgebra::Vector3::z();
        let desired_normal = desired * nalgebra::Vector3::z();
        max_tilt = max_tilt.max(normal.angle(&desired_normal));
    }
    let last_change = (1..trace.references.len())
        .rev()
        .find(|&k| trace.references[k] != trace.references[k - 1])
        .unwrap_or(0);
    let arrival = errors
        .iter()
        .rposition(|&e| e > 0.1)
        .map_or(Some(last_change), |k| {
            (k + 1 < errors.len()).then_some(k + 1)
        })
        .filter(|&k| k >= last_change)
        .map(|k| t[k] - t[last_change]);
    PayloadMetrics {
        final_position_error: errors.last().copied().unwrap_or(0.0),
        max_position_error: errors.iter().copied().fold(0.0, f64::max),
        position_error_rms: if errors.is_empty() {
            0.0
        } else {
            (errors.iter().map(|e| e * e).sum::<f64>() / errors.len() as f64).sqrt()
        },
        max_orientation_error_deg: max_orientation.to_degrees(),
        max_tilt_error_deg: max_tilt.to_degrees(),
        max_swing_rate: trace
            .states
            .iter()
            .map(|s| s.angular_velocity.norm())
            .fold(0.0, f64::max),
        slack_events: trace.slack_events,
        min_tension: if trace.min_tension.is_finite() {
            trace.min_tension
        } else {
            0.0
        },
        max_tension: trace.max_tension,
        arrival_time: arrival,
    }
}

impl Metrics {
    /// The fastest touchdown of any vehicle \[m/s\] (0 without ground contact).
    pub fn max_impact_speed(&self) -> f64 {
        self.vehicles
            .iter()
            .filter_map(|v| v.max_impact_speed)
            .fold(0.0, f64::max)
    }

    /// The smallest distance between two vehicles at a control step \[m\] (∞ with one vehicle).
    pub fn min_separation(&self) -> f64 {
        self.min_inter_vehicle_distance.unwrap_or(f64::INFINITY)
    }

    /// Computes the metrics from the traces of a run (see the module docs), with the default TOA
    /// vicinity and no desired formation distances.
    pub fn compute<T>(
        t: &[f64],
        vehicles: &[VehicleTrace<T>],
        events: &[Event],
        control_dt: f64,
    ) -> Self {
        Self::compute_with(t, vehicles, events, control_dt, TOA_VICINITY, None)
    }

    /// [`Metrics::compute`] with the TOA `vicinity` \[m\] and the desired pair distances.
    pub fn compute_with<T>(
        t: &[f64],
        vehicles: &[VehicleTrace<T>],
        events: &[Event],
        control_dt: f64,
        vicinity: f64,
        distances: Option<&[Vec<f64>]>,
    ) -> Self {
        let per_vehicle = vehicles
            .iter()
            .enumerate()
            .map(|(i, trace)| vehicle_metrics(i, t, trace, events, control_dt))
            .collect();
        let mut min_distance: Option<f64> = None;
        for a in 0..vehicles.len() {
            for b in a + 1..vehicles.len() {
                for (sa, sb) in vehicles[a].states.iter().zip(&vehicles[b].states) {
                    let d = (sa.fixed_rows::<3>(0) - sb.fixed_rows::<3>(0)).norm();
                    min_distance = Some(min_distance.map_or(d, |m| m.min(d)));
                }
            }
        }
        // e_f (4.1), with norms.
        let e_f_per_vehicle: Vec<Option<f64>> = vehicles
            .iter()
            .map(|trace| {
                let errors: Vec<f64> = trace
                    .states
                    .iter()
                    .zip(&trace.formation_references)
                    .filter_map(|(s, f)| {
                        f.map(|f| ((s[0] - f[0]).powi(2) + (s[1] - f[1]).powi(2)).sqrt())
                    })
                    .collect();
                (!errors.is_empty()).then(|| errors.iter().sum::<f64>() / errors.len() as f64)
            })
            .collect();
        let e_f = e_f_per_vehicle
            .iter()
            .flatten()
            .copied()
            .reduce(|a, b| a + b);
        // Pair distance error from the true positions.
        let formation_distance_error = distances.and_then(|d| {
            let (mut sum, mut count) = (0.0, 0usize);
            for a in 0..vehicles.len() {
                for b in a + 1..vehicles.len() {
                    let want = d.get(a).and_then(|r| r.get(b)).copied().unwrap_or(0.0);
                    if want <= 0.0 {
                        continue;
                    }
                    for (sa, sb) in vehicles[a].states.iter().zip(&vehicles[b].states) {
                        let dist = ((sa[0] - sb[0]).powi(2) + (sa[1] - sb[1]).powi(2)).sqrt();
                        sum += (dist - want).abs();
                        count += 1;
                    }
                }
            }
            (count > 0).then(|| sum / count as f64)
        });
        // Target sets and TOA.
        let n = t.len().min(
            vehicles
                .iter()
                .map(|v| v.states.len().min(v.references.len()))
                .min()
                .unwrap_or(0),
        );
        let mut starts: Vec<usize> = Vec::new();
        if n > 0 && !vehicles.is_empty() {
            starts.push(0);
            for k in 1..n {
                let changed = vehicles.iter().any(|v| {
                    let (a, b) = (&v.references[k - 1].position, &v.references[k].position);
                    a[0] != b[0] || a[1] != b[1]
                });
                if changed {
                    starts.push(k);
                }
            }
        }
        // Against the set's own reference: an arrival schedule switches to the next set at the
        // very sample whose state arrived, so that sample (the next set's first) is searched too.
        let all_arrived = |k: usize, k0: usize| {
            vehicles
                .iter()
                .all(|v| xy_distance(&v.states[k], &v.references[k0].position) <= vicinity)
        };
        let mut toa = Vec::with_capacity(starts.len());
        let mut toa_final = None;
        for (s, &k0) in starts.iter().enumerate() {
            let end = starts.get(s + 1).map_or(n, |&e| e + 1);
            let hit = (k0..end).find(|&k| all_arrived(k, k0));
            toa.push(hit.map(|k| t[k] - t[k0]));
            if s + 1 == starts.len() {
                toa_final = hit.map(|k| t[k]);
            }
        }
        Self {
            vehicles: per_vehicle,
            min_inter_vehicle_distance: min_distance,
            min_distance,
            e_f,
            e_f_per_vehicle,
            formation_distance_error,
            target_sets: starts.iter().map(|&k| t[k]).collect(),
            toa,
            toa_final,
            toa_vicinity: vicinity,
            min_obstacle_distance: None,
            payload: None,
            pwm_headroom: vehicles
                .iter()
                .flat_map(|trace| {
                    let (lo, hi) = (trace.params.pwm_min, trace.params.pwm_max);
                    trace
                        .pwm
                        .iter()
                        .flat_map(move |u| u.iter().map(move |&v| (v - lo).min(hi - v)))
                })
                .fold(f64::INFINITY, f64::min),
        }
    }

    /// The metrics as a plain-text table (for the command line).
    pub fn table(&self) -> String {
        fn opt(v: Option<f64>, precision: usize) -> String {
            v.map_or_else(|| "-".to_string(), |v| format!("{v:.precision$}"))
        }
        let mut out = String::new();
        let _ = writeln!(
            out,
            "{:<7} {:<4} {:>9} {:>8} {:>9} {:>10} {:>10} {:>9}",
            "vehicle",
            "axis",
            "step",
            "rise[s]",
            "settle[s]",
            "overshoot%",
            "ss_error",
            "max_error"
        );
        for v in &self.vehicles {
            for (name, a) in [("x", &v.x), ("y", &v.y), ("z", &v.z), ("yaw", &v.yaw)] {
                let _ = writeln!(
                    out,
                    "{:<7} {:<4} {:>9} {:>8} {:>9} {:>10} {:>10.2e} {:>9.4}",
                    v.vehicle,
                    name,
                    opt(a.step_size, 3),
                    opt(a.rise_time, 3),
                    opt(a.settling_time, 3),
                    opt(a.overshoot, 2),
                    a.steady_state_error,
                    a.max_abs_error
                );
            }
        }
        for v in &self.vehicles {
            let _ = writeln!(
                out,
                "vehicle {}: max horizontal error {:.4} m, altitude dip {} m, saturated {:.3} s, \
                 PWM out of range {}, ground contacts {} (fastest impact {} m/s)",
                v.vehicle,
                v.max_horizontal_error,
                opt(v.altitude_dip, 4),
                v.time_saturated,
                v.pwm_out_of_range,
                v.ground_contacts,
                opt(v.max_impact_speed, 3)
            );
        }
        let _ = writeln!(
            out,
            "min inter-vehicle distance: {} m",
            opt(self.min_inter_vehicle_distance, 4)
        );
        if self.e_f.is_some() || self.formation_distance_error.is_some() {
            let per: Vec<String> = self.e_f_per_vehicle.iter().map(|e| opt(*e, 4)).collect();
            let _ = writeln!(
                out,
                "formation error e_f (4.1): {} m (per vehicle {}), pair distance error {} m",
                opt(self.e_f, 4),
                per.join(", "),
                opt(self.formation_distance_error, 4)
            );
        }
        if self.target_sets.len() > 1 || self.toa.first().is_some_and(|t| t.is_some()) {
            let sets: Vec<String> = self
                .target_sets
                .iter()
                .zip(&self.toa)
                .map(|(s, t)| format!("{s:.3}: {}", opt(*t, 3)))
                .collect();
            let _ = writeln!(
                out,
                "TOA within {} m per target set (start: s) [{}], final at {} s",
                self.toa_vicinity,
                sets.join("; "),
                opt(self.toa_final, 3)
            );
        }
        if let Some(p) = &self.payload {
            let _ = writeln!(
                out,
                "payload: final error {:.4} m (rms {:.4}, max {:.4}), orientation error max {:.2}° \
                 (tilt {:.2}°), swing max {:.3} rad/s, tensions [{:.3}, {:.3}] N, slack events {}, \
                 within 0.1 m after {} s",
                p.final_position_error,
                p.position_error_rms,
                p.max_position_error,
                p.max_orientation_error_deg,
                p.max_tilt_error_deg,
                p.max_swing_rate,
                p.min_tension,
                p.max_tension,
                p.slack_events,
                opt(p.arrival_time, 3)
            );
        }
        let _ = writeln!(
            out,
            "PWM headroom (min over the run): {:.2} %",
            self.pwm_headroom
        );
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn first_order(tau: f64, dt: f64, t_step: f64, t_end: f64, size: f64) -> AxisMetrics {
        let n = (t_end / dt).round() as usize;
        let t: Vec<f64> = (0..=n).map(|k| k as f64 * dt).collect();
        let r: Vec<f64> = t
            .iter()
            .map(|&t| if t >= t_step { size } else { 0.0 })
            .collect();
        let y: Vec<f64> = t
            .iter()
            .map(|&t| {
                if t >= t_step {
                    size * (1.0 - (-(t - t_step) / tau).exp())
                } else {
                    0.0
                }
            })
            .collect();
        axis_metrics(&t, &y, &r)
    }

    #[test]
    fn first_order_step_rise_is_tau_ln9_and_settling_tau_ln50() {
        let tau = 0.4;
        for size in [1.0, -2.5] {
            let m = first_order(tau, 1e-4, 1.0, 6.0, size);
            assert_eq!(m.step_time, Some(1.0));
            assert_eq!(m.step_size, Some(size));
            let rise = m.rise_time.unwrap();
            let settle = m.settling_time.unwrap();
            assert!((rise - tau * 9f64.ln()).abs() < 1e-6, "rise {rise}");
            assert!((settle - tau * 50f64.ln()).abs() < 1e-6, "settle {settle}");
            assert_eq!(m.overshoot, Some(0.0));
            assert!(m.steady_state_error < 1e-5 * size.abs());
            assert!((m.max_abs_error - size.abs()).abs() < 1e-3);
        }
    }

    #[test]
    fn overshoot_and_unsettled_signal() {
        // Second order, ζ = 0.5: overshoot e^{−πζ/√(1−ζ²)} = 16.3 %.
        let (wn, zeta) = (4.0f64, 0.5f64);
        let wd = wn * (1.0 - zeta * zeta).sqrt();
        let dt = 1e-4;
        let t: Vec<f64> = (0..=100_000).map(|k| k as f64 * dt).collect();
        let r = vec![1.0; t.len()];
        let y: Vec<f64> = t
            .iter()
            .map(|&t| {
                1.0 - (-zeta * wn * t).exp()
                    * ((wd * t).cos() + zeta / (1.0 - zeta * zeta).sqrt() * (wd * t).sin())
            })
            .collect();
        let m = axis_metrics(&t, &y, &r);
        // Constant reference, the signal starts 1 away: a step from the initial value at t = 0.
        assert_eq!(m.step_time, Some(0.0));
        let expected = 100.0 * (-std::f64::consts::PI * zeta / (1.0 - zeta * zeta).sqrt()).exp();
        assert!((m.overshoot.unwrap() - expected).abs() < 1e-3, "{m:?}");
        assert!(m.settling_time.unwrap() > 1.0);
        // Cut it before it settles: no settling time.
        let m = axis_metrics(&t[..3000], &y[..3000], &r[..3000]);
        assert_eq!(m.settling_time, None);
    }

    #[test]
    fn no_step_gives_no_step_metrics() {
        let t: Vec<f64> = (0..100).map(|k| k as f64 * 0.025).collect();
        let r = vec![2.0; 100];
        let y: Vec<f64> = (0..100).map(|k| 2.0 + 1e-4 * (k as f64).sin()).collect();
        let m = axis_metrics(&t, &y, &r);
        assert_eq!(m.step_time, None);
        assert_eq!(m.rise_time, None);
        assert_eq!(m.settling_time, None);
        assert_eq!(m.overshoot, None);
        assert!(m.max_abs_error <= 1e-4 && m.steady_state_error < 1e-4);
    }

    #[test]
    fn the_last_step_counts() {
        let t: Vec<f64> = (0..=400).map(|k| k as f64 * 0.025).collect();
        let r: Vec<f64> = t
            .iter()
            .map(|&t| {
                if t < 2.0 {
                    0.0
                } else if t < 5.0 {
                    1.0
                } else {
                    3.0
                }
            })
            .collect();
        let m = axis_metrics(&t, &r, &r);
        assert_eq!(m.step_time, Some(5.0));
        assert_eq!(m.step_size, Some(2.0));
        assert_eq!(m.settling_time, Some(0.0));
    }

    #[test]
    fn wrap_angle_is_in_minus_pi_pi() {
        use std::f64::consts::PI;
        assert!((wrap_angle(2.0 * PI + 0.1) - 0.1).abs() < 1e-12);
        assert!((wrap_angle(-PI - 0.1) - (PI - 0.1)).abs() < 1e-12);
        assert_eq!(wrap_angle(PI), PI);
    }
}

/// What a payload transport must meet (the bounds of a run flown on estimates; defaults: the
/// cooperative-transport acceptance of `results/payload.md`).
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct TransportBounds {
    /// The bounds on tilt, slack, altitude and PWM apply from this time on \[s\].
    pub from: f64,
    /// Largest distance of the payload from its target at the end \[m\].
    pub final_error: f64,
    /// Largest tilt error of the payload \[°\].
    pub tilt_deg: f64,
    /// Largest altitude error of any vehicle \[m\].
    pub altitude_error: f64,
    /// Smallest PWM headroom from either end of the range \[%\].
    pub pwm_headroom: f64,
    /// Smallest distance between two vehicles \[m\].
    pub separation: f64,
}

impl Default for TransportBounds {
    fn default() -> Self {
        Self {
            from: 1.0,
            final_error: 0.10,
            tilt_deg: 5.0,
            altitude_error: 0.15,
            pwm_headroom: 5.0,
            separation: 1.0,
        }
    }
}

/// How a payload run did against [`TransportBounds`], each figure over `t ≥ from` where the
/// bound says so.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct TransportCheck {
    /// The bounds checked.
    pub bounds: TransportBounds,
    /// Distance of the payload from its target at the end \[m\].
    pub final_error: f64,
    /// Largest tilt error of the payload (from `from`) \[°\].
    pub max_tilt_deg: f64,
    /// Tethers that went slack after `from`.
    pub slack_events: usize,
    /// Ground contacts of any vehicle (whole run).
    pub ground_contacts: usize,
    /// Largest `|z − z_ref|` of any vehicle (from `from`) \[m\].
    pub max_altitude_error: f64,
    /// Smallest distance of an applied PWM from 0 or 100 % (from `from`) \[%\].
    pub min_pwm_headroom: f64,
    /// Closest any vehicle came to an obstacle's centre, with the scenario's r_obs \[m\].
    pub obstacle: Option<(f64, f64)>,
    /// Closest two vehicles came (whole run) \[m\].
    pub min_separation: Option<f64>,
}

impl TransportCheck {
    /// Each bound not met, as a sentence naming the figure and the bound (empty: all met).
    pub fn violations(&self) -> Vec<String> {
        let b = &self.bounds;
        let mut out = Vec::new();
        if !(self.final_error <= b.final_error) {
            out.push(format!(
                "payload ends {:.3} m from its target (bound {:.2} m)",
                self.final_error, b.final_error
            ));
        }
        if !(self.max_tilt_deg < b.tilt_deg) {
            out.push(format!(
                "payload tilt error {:.2}° after {:.1} s (bound {:.1}°)",
                self.max_tilt_deg, b.from, b.tilt_deg
            ));
        }
        if self.slack_events > 0 {
            out.push(format!(
                "{} tether slack events after {:.1} s",
                self.slack_events, b.from
            ));
        }
        if self.ground_contacts > 0 {
            out.push(format!("{} ground contacts", self.ground_contacts));
        }
        if !(self.max_altitude_error < b.altitude_error) {
            out.push(format!(
                "altitude error {:.3} m after {:.1} s (bound {:.2} m)",
                self.max_altitude_error, b.from, b.altitude_error
            ));
        }
        if !(self.min_pwm_headroom >= b.pwm_headroom) {
            out.push(format!(
                "PWM headroom {:.1} % after {:.1} s (bound {:.1} %)",
                self.min_pwm_headroom, b.from, b.pwm_headroom
            ));
        }
        if let Some((d, r_obs)) = self.obstacle
            && !(d >= r_obs)
        {
            out.push(format!("{d:.3} m from an obstacle (r_obs {r_obs:.2} m)"));
        }
        if let Some(d) = self.min_separation
            && !(d >= b.separation)
        {
            out.push(format!(
                "vehicles {d:.3} m apart (bound {:.1} m)",
                b.separation
            ));
        }
        out
    }
}
