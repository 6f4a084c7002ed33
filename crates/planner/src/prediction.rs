//! Choosing a peer's shared predicted state from the measured communication delay (thesis 2.3.3,
//! 3.2.6, 4.1.2).
//!
//! In the distributed strategy each agent broadcasts, besides its current estimate x̂_k, its position-MPC
//! prediction x^p_{k+1:k+T} (T = 20, 3.2.6). A packet stamped at time t_s and received at t has delay
//!
//! ```text
//! t_z = round((t − t_s) / T_s)          [control steps, T_s = 0.025 s at 40 Hz]
//! ```
//!
//! and the path planner uses the prediction p steps into the packet's horizon, x^p_{k−t_z+p | k−t_z},
//! with p = t_z (the rule of 3.2.6) or p = t_z − 1 (the variant of Fig. 4.5, found better in the thesis).
//! p = 0 is the packet's current state estimate. p is clamped to the prediction length; a delay beyond
//! the horizon is flagged [`PredictionStatus::TooOld`] (the caller decides whether to drop the peer).
//! A peer without a prediction (decentralized strategy) yields its state estimate.

use nalgebra::SVector;
use serde::{Deserialize, Serialize};

/// Position-MPC horizon of the simulation, T = 20 (3.2.6, Table 4.1).
pub const HORIZON: usize = 20;

/// State size of the shared XY position state `[x, v_x, y, v_y]`, the state of model (3.45).
pub const XY_STATE: usize = 4;

/// Which prediction index to use for a delay of t_z steps (a scenario's
/// `[network] prediction_index`: `"delay"` or `"delay_minus_one"`).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum PredictionShift {
    /// p = t_z (3.2.6; default).
    #[default]
    Delay,
    /// p = t_z − 1, saturating at 0 (Fig. 4.5: better formation error in the thesis' benchmark).
    DelayMinusOne,
}

/// Parameters of the delay compensation.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct PredictionParams {
    /// Control period T_s [s]. Default 0.025 s (40 Hz, 3.2.7).
    pub ts: f64,
    /// Index rule. Default [`PredictionShift::Delay`] (p = t_z, the rule stated in 3.2.6 and used for the
    /// t_z = 5 runs of 4.1.2); switch to `DelayMinusOne` to reproduce the better curve of Fig. 4.5.
    pub shift: PredictionShift,
}

impl Default for PredictionParams {
    fn default() -> Self {
        Self {
            ts: 0.025,
            shift: PredictionShift::Delay,
        }
    }
}

/// A peer's shared information: id, time stamp, state estimate and (optionally) its prediction.
///
/// `S` is the state size (default [`XY_STATE`]), `T` the prediction capacity (default [`HORIZON`]).
/// `prediction[k]` is the state predicted k + 1 control steps after `timestamp_us`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PeerInfo<const S: usize = XY_STATE, const T: usize = HORIZON> {
    /// Agent ID of the sender.
    pub id: u32,
    /// Sender's time stamp of `state` [µs], in the common (synchronised) clock.
    pub timestamp_us: u64,
    /// Sender's state estimate at `timestamp_us`.
    pub state: SVector<f64, S>,
    /// Predicted states x_1 … x_T; only the first `len` entries are valid.
    pub prediction: [SVector<f64, S>; T],
    /// Number of valid predictions (0 for the decentralized strategy, which shares no prediction).
    pub len: usize,
}

impl<const S: usize, const T: usize> PeerInfo<S, T> {
    /// A packet with a state estimate and no prediction (decentralized strategy).
    pub fn without_prediction(id: u32, timestamp_us: u64, state: SVector<f64, S>) -> Self {
        Self {
            id,
            timestamp_us,
            state,
            prediction: [SVector::zeros(); T],
            len: 0,
        }
    }

    /// A packet with a state and a prediction; at most `T` predictions are kept.
    pub fn with_prediction(
        id: u32,
        timestamp_us: u64,
        state: SVector<f64, S>,
        predicted: &[SVector<f64, S>],
    ) -> Self {
        let mut p = Self::without_prediction(id, timestamp_us, state);
        let n = predicted.len().min(T);
        p.prediction[..n].copy_from_slice(&predicted[..n]);
        p.len = n;
        p
    }
}

/// Why the selected state is what it is.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum PredictionStatus {
    /// The prediction at index p was used (or the state, for p = 0).
    Nominal,
    /// The peer shared no prediction: its state estimate is used.
    NoPrediction,
    /// p was beyond the shared prediction: the last prediction is used (the packet is too old).
    TooOld,
    /// The packet's time stamp is in the future (clock skew): treated as delay 0.
    FutureTimestamp,
    /// The selected entry was non-finite: the state estimate (or zero) is used instead.
    NonFinite,
    /// T_s was invalid (non-finite or ≤ 0): 0.025 s used.
    InvalidPeriod,
}

/// Result of [`select_prediction`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SelectedPrediction<const S: usize> {
    /// The state to use for the peer now. Always finite.
    pub state: SVector<f64, S>,
    /// Measured delay t_z in control steps (saturated at `u32::MAX`).
    pub delay_steps: u32,
    /// Index p actually used (0 = state estimate, k = `prediction[k − 1]`).
    pub index: usize,
    /// What happened.
    pub status: PredictionStatus,
}

/// Delay in control steps between a stamp and `now_us`, rounded to the nearest step.
/// Returns `None` when the stamp is in the future.
pub fn delay_steps(timestamp_us: u64, now_us: u64, ts: f64) -> Option<u32> {
    let dt = now_us.checked_sub(timestamp_us)?;
    let steps = libm::round(dt as f64 * 1e-6 / ts);
    Some(if steps >= u32::MAX as f64 {
        u32::MAX
    } else {
        steps as u32
    })
}

/// Select the peer state to use at `now_us` (see the module docs for the rule).
pub fn select_prediction<const S: usize, const T: usize>(
    peer: &PeerInfo<S, T>,
    now_us: u64,
    params: &PredictionParams,
) -> SelectedPrediction<S> {
    let (ts, ts_ok) = if params.ts.is_finite() && params.ts > 0.0 {
        (params.ts, true)
    } else {
        (PredictionParams::default().ts, false)
    };
    let (delay, mut status) = match delay_steps(peer.timestamp_us, now_us, ts) {
        Some(d) => (d, PredictionStatus::Nominal),
        None => (0, PredictionStatus::FutureTimestamp),
    };
    let wanted = match params.shift {
        PredictionShift::Delay => delay as usize,
        PredictionShift::DelayMinusOne => (delay as usize).saturating_sub(1),
    };
    let len = peer.len.min(T);
    let index = if wanted == 0 {
        0
    } else if len == 0 {
        status = PredictionStatus::NoPrediction;
        0
    } else if wanted > len {
        status = PredictionStatus::TooOld;
        len
    } else {
        wanted
    };
    let mut state = if index == 0 {
        peer.state
    } else {
        peer.prediction[index - 1]
    };
    let mut index = index;
    if !state.iter().all(|v| v.is_finite()) {
        status = PredictionStatus::NonFinite;
        index = 0;
        state = if peer.state.iter().all(|v| v.is_finite()) {
            peer.state
        } else {
            SVector::zeros()
        };
    }
    if !ts_ok && status == PredictionStatus::Nominal {
        status = PredictionStatus::InvalidPeriod;
    }
    SelectedPrediction {
        state,
        delay_steps: delay,
        index,
        status,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Vector4;

    fn peer() -> PeerInfo {
        let pred: [Vector4<f64>; HORIZON] =
            core::array::from_fn(|k| Vector4::new((k + 1) as f64, 0.0, 0.0, 0.0));
        PeerInfo::with_prediction(7, 1_000_000, Vector4::zeros(), &pred)
    }

    #[test]
    fn delay_selects_index() {
        let p = peer();
        let prm = PredictionParams::default();
        // 5 steps of 25 ms = 125 ms (4.1.2).
        let s = select_prediction(&p, 1_125_000, &prm);
        assert_eq!(
            (s.delay_steps, s.index, s.status),
            (5, 5, PredictionStatus::Nominal)
        );
        assert_eq!(s.state[0], 5.0);
        let prm1 = PredictionParams {
            shift: PredictionShift::DelayMinusOne,
            ..prm
        };
        let s = select_prediction(&p, 1_125_000, &prm1);
        assert_eq!((s.index, s.state[0]), (4, 4.0));
        // Rounding: 5.4 steps -> 5.
        assert_eq!(select_prediction(&p, 1_135_000, &prm).index, 5);
    }

    #[test]
    fn zero_delay_is_current_state() {
        let p = peer();
        let s = select_prediction(&p, 1_000_000, &PredictionParams::default());
        assert_eq!((s.index, s.status), (0, PredictionStatus::Nominal));
        assert_eq!(s.state, Vector4::zeros());
        let s1 = select_prediction(
            &p,
            1_025_000,
            &PredictionParams {
                shift: PredictionShift::DelayMinusOne,
                ..Default::default()
            },
        );
        assert_eq!(s1.index, 0);
    }

    #[test]
    fn too_old_clamps_and_flags() {
        let p = peer();
        let s = select_prediction(&p, 1_000_000 + 25_000 * 30, &PredictionParams::default());
        assert_eq!(
            (s.delay_steps, s.index, s.status),
            (30, 20, PredictionStatus::TooOld)
        );
        assert_eq!(s.state[0], 20.0);
        let s = select_prediction(&p, u64::MAX, &PredictionParams::default());
        assert_eq!(s.status, PredictionStatus::TooOld);
    }

    #[test]
    fn edge_cases_are_defined() {
        let p = PeerInfo::<4, 20>::without_prediction(1, 10, Vector4::new(1.0, 2.0, 3.0, 4.0));
        let s = select_prediction(&p, 10 + 100_000, &PredictionParams::default());
        assert_eq!((s.index, s.status), (0, PredictionStatus::NoPrediction));
        assert_eq!(s.state, p.state);
        let s = select_prediction(&p, 0, &PredictionParams::default());
        assert_eq!(s.status, PredictionStatus::FutureTimestamp);
        let mut q = peer();
        q.prediction[2][1] = f64::NAN;
        let s = select_prediction(&q, 1_075_000, &PredictionParams::default());
        assert_eq!((s.index, s.status), (0, PredictionStatus::NonFinite));
        let s = select_prediction(
            &peer(),
            1_075_000,
            &PredictionParams {
                ts: -1.0,
                ..Default::default()
            },
        );
        assert_eq!((s.index, s.status), (3, PredictionStatus::InvalidPeriod));
    }
}
