//! The topic catalogue: every message that crosses a task boundary of the vehicle (sensor,
//! control and comm tasks, the logger) is defined here and nowhere else.
//!
//! Each message is `#[repr(C)]`, derives iceoryx2's [`ZeroCopySend`] (so it can live in shared
//! memory and is identified across processes by its versioned `type_name`), holds only plain
//! fixed-size fields (no heap, no `String`, no `Option`, no `bool`: an enum or a flag is a `u8`
//! with documented values, so any byte pattern another process writes is a valid value and is
//! checked on receipt) and starts with a [`Stamp`]: the `CLOCK_MONOTONIC` time of the data \[ns\]
//! ([`crate::rt::now_ns`]) and a per-publisher sequence number.
//!
//! Units are SI, radians, world frame z up, PWM in percent (the project's conventions). Every
//! topic implements [`Topic`]: its service name and a validation run at the boundary (finite
//! values, codes in range), so a task never acts on a corrupt message. Conversions from the
//! in-crate types ([`mission::ImuSample`], [`model::Pwm`], [`model::State`], [`mission::RangeSample`],
//! [`planner::PeerInfo`]) validate too and return a typed [`TopicError`].
//!
//! Changing a layout means bumping the `.vN` suffix of its `type_name`: processes built from
//! different layouts then refuse to connect (`IncompatibleTypes`) instead of misreading memory.

use core::fmt::Debug;

use iceoryx2::prelude::ZeroCopySend;
use nalgebra::{Vector3, Vector4};

/// Maximum number of points of a shared prediction: the position-MPC horizon T = 20 (Table 4.1),
/// [`mission::PREDICTION_CAPACITY`].
pub const MAX_PREDICTION: usize = mission::PREDICTION_CAPACITY;

// One prediction length from the planner to the wire: the MAVLink dialect's array holds it.
const _: () = assert!(
    link::messages::PREDICTION_POINTS == MAX_PREDICTION,
    "the dialect's prediction array differs from the planner's horizon"
);
/// Maximum number of UWB anchors in a [`PositionFix`] (as the simulator's UWB model).
pub const MAX_ANCHORS: usize = mission::sensors::MAX_ANCHORS;
/// States of the model (3.11)–(3.22): x, y, z, v_x, v_y, v_z, φ, θ, ψ, ω_φ, ω_θ, ω_ψ.
pub const STATES: usize = 12;
/// Estimated states plus the 3 world-frame disturbance accelerations of the EKF (3.4.2).
pub const ESTIMATED: usize = STATES + 3;
/// Size of one shared prediction point: the XY state `[x, v_x, y, v_y]` of model (3.45), as
/// [`planner::PeerInfo`] uses it.
pub const XY_STATE: usize = planner::XY_STATE;

/// Service names, one per topic, below a per-vehicle prefix ([`service_name`]).
pub mod service {
    /// [`super::ImuSample`]: sensor task → (sensor fusion, logger), 100 Hz.
    pub const IMU: &str = "imu";
    /// [`super::StateEstimate`]: sensor task → control task, 100 Hz.
    pub const STATE_ESTIMATE: &str = "state_estimate";
    /// [`super::PwmCommand`]: control task → sensor task (PWM thread), 40 Hz.
    pub const PWM_COMMAND: &str = "pwm_command";
    /// [`super::Prediction`]: control task → comm task (out to the peers), 40 Hz.
    pub const PREDICTION: &str = "prediction";
    /// [`super::PeerState`]: comm task → control task, one per received peer packet.
    pub const PEER_STATE: &str = "peer_state";
    /// [`super::PositionFix`]: comm task → sensor task, at the positioning system's rate.
    pub const POSITION_FIX: &str = "position_fix";
    /// [`super::FailsafeEvent`]: any task → all, on every mode change.
    pub const FAILSAFE: &str = "failsafe";
    /// [`super::LoopTiming`]: every periodic loop → logger, about once a second.
    pub const LOOP_TIMING: &str = "loop_timing";
    /// [`super::OperatorCommand`]: ground link or supervisor → sensor task (the failsafe).
    pub const OPERATOR_COMMAND: &str = "operator_command";
    /// [`super::CommandAnswer`]: sensor task → the command's sender.
    pub const COMMAND_ANSWER: &str = "command_answer";
    /// [`super::TargetReference`]: ground link (comm task) → control task.
    pub const TARGET_REFERENCE: &str = "target_reference";
    /// [`super::ControlTarget`]: control task → ground link (comm task), logger, 40 Hz.
    pub const CONTROL_TARGET: &str = "control_target";
    /// [`super::ParameterValues`]: ground link (comm task) → control and sensor tasks.
    pub const PARAMETER_VALUES: &str = "parameter_values";
    /// [`super::ControlStep`]: control task → logger, 40 Hz: what each step consumed.
    pub const CONTROL_STEP: &str = "control_step";
    /// [`super::ImuSample`] from the simulated IMU (`flight sil`) → sensor task, in place of the
    /// MPU9250 driver.
    pub const HW_IMU: &str = "hw/imu";
    /// [`super::PwmCommand`] from the sensor task → the simulated motors (`flight sil`), in
    /// place of the PCA9685 driver.
    pub const HW_MOTORS: &str = "hw/motors";
    /// Suffix of the event service paired with each publish-subscribe service (wake-ups).
    pub const EVENT_SUFFIX: &str = "/event";
    /// Root of every service of this project.
    pub const ROOT: &str = "quadswarm";
}

/// The service name of `topic` for vehicle `vehicle` under `namespace` (usually
/// [`service::ROOT`]; tests use a unique one): `"{namespace}/v{vehicle}/{topic}"`.
pub fn service_name(namespace: &str, vehicle: u8, topic: &str) -> String {
    format!("{namespace}/v{vehicle}/{topic}")
}

/// Why a message or a conversion was refused.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum TopicError {
    /// A field holds NaN or ±∞.
    #[error("{topic}.{field} is not finite")]
    NonFinite {
        /// The topic.
        topic: &'static str,
        /// The field.
        field: &'static str,
    },
    /// A field is outside its physical range.
    #[error("{topic}.{field} = {value} is outside [{min}, {max}]")]
    OutOfRange {
        /// The topic.
        topic: &'static str,
        /// The field.
        field: &'static str,
        /// The value.
        value: f64,
        /// Lower bound.
        min: f64,
        /// Upper bound.
        max: f64,
    },
    /// A `u8` code that names no variant.
    #[error("{topic}.{field} = {value} is not a valid code")]
    InvalidCode {
        /// The topic.
        topic: &'static str,
        /// The field.
        field: &'static str,
        /// The code.
        value: u8,
    },
    /// A length field above its array's capacity.
    #[error("{topic}.{field} = {len} exceeds the capacity {max}")]
    TooLong {
        /// The topic.
        topic: &'static str,
        /// The field.
        field: &'static str,
        /// The length.
        len: usize,
        /// The capacity.
        max: usize,
    },
}

fn finite(topic: &'static str, field: &'static str, v: &[f64]) -> Result<(), TopicError> {
    if v.iter().all(|x| x.is_finite()) {
        Ok(())
    } else {
        Err(TopicError::NonFinite { topic, field })
    }
}

fn seconds_to_ns(topic: &'static str, t: f64) -> Result<u64, TopicError> {
    if !t.is_finite() {
        return Err(TopicError::NonFinite { topic, field: "t" });
    }
    // u64 ns hold 584 years.
    let max = u64::MAX as f64 / 1e9;
    if !(0.0..=max).contains(&t) {
        return Err(TopicError::OutOfRange {
            topic,
            field: "t",
            value: t,
            min: 0.0,
            max,
        });
    }
    Ok((t * 1e9).round() as u64)
}

/// A message of the catalogue.
pub trait Topic: ZeroCopySend + Copy + Debug + Send + 'static {
    /// Service name below the vehicle prefix (one of [`service`]).
    const SERVICE: &'static str;
    /// The message's stamp.
    fn stamp(&self) -> Stamp;
    /// Checks the message at the boundary: finite values, codes and lengths in range.
    fn validate(&self) -> Result<(), TopicError>;
}

/// Time and sequence number at the head of every message.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, ZeroCopySend)]
#[repr(C)]
#[type_name("quadswarm::Stamp.v1")]
pub struct Stamp {
    /// Time of the data (not of sending) \[ns, `CLOCK_MONOTONIC`\]; in simulation, the simulated
    /// time.
    pub t_ns: u64,
    /// Sequence number, +1 per message of one publisher (a gap is a lost message).
    pub seq: u64,
}

impl Stamp {
    /// A stamp.
    pub const fn new(t_ns: u64, seq: u64) -> Self {
        Self { t_ns, seq }
    }

    /// Now ([`crate::rt::now_ns`]) with sequence number `seq`.
    pub fn now(seq: u64) -> Self {
        Self::new(crate::rt::now_ns(), seq)
    }

    /// Time in seconds.
    pub fn seconds(&self) -> f64 {
        self.t_ns as f64 * 1e-9
    }
}

// ---------------------------------------------------------------------------------------------
// IMU
// ---------------------------------------------------------------------------------------------

/// Bits of [`ImuSample::saturation`].
pub mod imu_saturation {
    /// Accelerometer x at its range limit.
    pub const ACCEL_X: u8 = 1 << 0;
    /// Accelerometer y at its range limit.
    pub const ACCEL_Y: u8 = 1 << 1;
    /// Accelerometer z at its range limit.
    pub const ACCEL_Z: u8 = 1 << 2;
    /// Gyroscope x at its range limit.
    pub const GYRO_X: u8 = 1 << 3;
    /// Gyroscope y at its range limit.
    pub const GYRO_Y: u8 = 1 << 4;
    /// Gyroscope z at its range limit.
    pub const GYRO_Z: u8 = 1 << 5;
    /// Every defined bit.
    pub const ALL: u8 = 0x3f;
}

/// One IMU sample (MPU9250 gyroscope and accelerometer, AK8963 magnetometer), sensor task,
/// 100 Hz.
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("quadswarm::ImuSample.v2")]
pub struct ImuSample {
    /// Time of the sample and sequence number.
    pub stamp: Stamp,
    /// Body angular rates \[rad/s\].
    pub gyro: [f64; 3],
    /// Specific force in the body frame \[m/s²\] (≈ (0, 0, g) at hover).
    pub accel: [f64; 3],
    /// Magnetic field in the body frame \[µT\]; meaningful when `mag_fresh` is 1.
    pub mag: [f64; 3],
    /// Axes at their range limit ([`imu_saturation`] bits).
    pub saturation: u8,
    /// 1: `mag` is a new magnetometer sample; 0: none (no magnetometer, or no new data).
    pub mag_fresh: u8,
    /// Zero.
    pub reserved: [u8; 6],
}

impl Topic for ImuSample {
    const SERVICE: &'static str = service::IMU;
    fn stamp(&self) -> Stamp {
        self.stamp
    }
    fn validate(&self) -> Result<(), TopicError> {
        finite("ImuSample", "gyro", &self.gyro)?;
        finite("ImuSample", "accel", &self.accel)?;
        if self.saturation & !imu_saturation::ALL != 0 {
            return Err(TopicError::InvalidCode {
                topic: "ImuSample",
                field: "saturation",
                value: self.saturation,
            });
        }
        match self.mag_fresh {
            0 => {}
            1 => finite("ImuSample", "mag", &self.mag)?,
            value => {
                return Err(TopicError::InvalidCode {
                    topic: "ImuSample",
                    field: "mag_fresh",
                    value,
                });
            }
        }
        Ok(())
    }
}

impl ImuSample {
    /// From the simulator's sample (its time `t` \[s\] becomes the stamp), validated.
    pub fn from_sim(s: &mission::ImuSample, seq: u64) -> Result<Self, TopicError> {
        let mut saturation = 0;
        for (i, bit) in [
            imu_saturation::ACCEL_X,
            imu_saturation::ACCEL_Y,
            imu_saturation::ACCEL_Z,
        ]
        .into_iter()
        .enumerate()
        {
            if s.accel_saturated[i] {
                saturation |= bit;
            }
        }
        let m = Self {
            stamp: Stamp::new(seconds_to_ns("ImuSample", s.t)?, seq),
            gyro: s.gyro.into(),
            accel: s.accel.into(),
            mag: s.mag.map_or([0.0; 3], Into::into),
            saturation,
            mag_fresh: u8::from(s.mag.is_some()),
            reserved: [0; 6],
        };
        m.validate()?;
        Ok(m)
    }

    /// To the simulator's sample (what the observer consumes), validated.
    pub fn to_sim(&self) -> Result<mission::ImuSample, TopicError> {
        self.validate()?;
        let sat = |bit: u8| self.saturation & bit != 0;
        Ok(mission::ImuSample {
            t: self.stamp.seconds(),
            gyro: Vector3::from(self.gyro),
            accel: Vector3::from(self.accel),
            accel_saturated: [
                sat(imu_saturation::ACCEL_X),
                sat(imu_saturation::ACCEL_Y),
                sat(imu_saturation::ACCEL_Z),
            ],
            mag: (self.mag_fresh == 1).then(|| Vector3::from(self.mag)),
        })
    }
}

impl TryFrom<&mission::ImuSample> for ImuSample {
    type Error = TopicError;
    /// [`ImuSample::from_sim`] with sequence number 0.
    fn try_from(s: &mission::ImuSample) -> Result<Self, TopicError> {
        Self::from_sim(s, 0)
    }
}

impl TryFrom<&ImuSample> for mission::ImuSample {
    type Error = TopicError;
    fn try_from(m: &ImuSample) -> Result<Self, TopicError> {
        m.to_sim()
    }
}

// ---------------------------------------------------------------------------------------------
// State estimate
// ---------------------------------------------------------------------------------------------

/// Bits of [`StateEstimate::flags`].
pub mod estimate_flags {
    /// The gyro-bias calibration at start is done.
    pub const CALIBRATED: u32 = 1 << 0;
    /// Attitude from Madgwick is valid.
    pub const ATTITUDE_VALID: u32 = 1 << 1;
    /// Position has been corrected by a fix (UWB or mocap) at least once.
    pub const POSITION_VALID: u32 = 1 << 2;
    /// No position fix for longer than the failsafe's limit: position is dead reckoning.
    pub const POSITION_STALE: u32 = 1 << 3;
    /// The disturbance estimate is active.
    pub const DISTURBANCE_VALID: u32 = 1 << 4;
    /// Every defined bit.
    pub const ALL: u32 = 0x1f;
}

/// The EKF's estimate (thesis 3.4): 12 states, the world-frame disturbance, and the diagonal of
/// the covariance; sensor task → control task, 100 Hz.
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("quadswarm::StateEstimate.v1")]
pub struct StateEstimate {
    /// Time the estimate refers to and sequence number.
    pub stamp: Stamp,
    /// x, y, z \[m\], v_x, v_y, v_z \[m/s\], φ, θ, ψ \[rad\], ω_φ, ω_θ, ω_ψ \[rad/s\]
    /// ([`model::StateIndex`] order).
    pub state: [f64; STATES],
    /// Disturbance d̃ as a world-frame acceleration \[m/s²\] (3.4.2).
    pub disturbance: [f64; 3],
    /// Diagonal of the covariance: the 12 states, then the 3 disturbances (units squared).
    pub covariance: [f64; ESTIMATED],
    /// [`estimate_flags`] bits.
    pub flags: u32,
    /// Zero.
    pub reserved: [u8; 4],
}

impl Topic for StateEstimate {
    const SERVICE: &'static str = service::STATE_ESTIMATE;
    fn stamp(&self) -> Stamp {
        self.stamp
    }
    fn validate(&self) -> Result<(), TopicError> {
        finite("StateEstimate", "state", &self.state)?;
        finite("StateEstimate", "disturbance", &self.disturbance)?;
        // A variance may be +∞ (unobserved), never NaN or negative.
        if let Some(&v) = self.covariance.iter().find(|v| !(**v >= 0.0)) {
            return Err(if v.is_nan() {
                TopicError::NonFinite {
                    topic: "StateEstimate",
                    field: "covariance",
                }
            } else {
                TopicError::OutOfRange {
                    topic: "StateEstimate",
                    field: "covariance",
                    value: v,
                    min: 0.0,
                    max: f64::INFINITY,
                }
            });
        }
        if self.flags & !estimate_flags::ALL != 0 {
            return Err(TopicError::InvalidCode {
                topic: "StateEstimate",
                field: "flags",
                value: (self.flags & 0xff) as u8,
            });
        }
        Ok(())
    }
}

impl StateEstimate {
    /// From the model's state, disturbance and covariance diagonal, validated.
    pub fn new(
        stamp: Stamp,
        state: &model::State,
        disturbance: &Vector3<f64>,
        covariance: &[f64; ESTIMATED],
        flags: u32,
    ) -> Result<Self, TopicError> {
        let m = Self {
            stamp,
            state: (*state).into(),
            disturbance: (*disturbance).into(),
            covariance: *covariance,
            flags,
            reserved: [0; 4],
        };
        m.validate()?;
        Ok(m)
    }

    /// The 12 states as the model's vector, validated.
    pub fn model_state(&self) -> Result<model::State, TopicError> {
        finite("StateEstimate", "state", &self.state)?;
        Ok(model::State::from(self.state))
    }
}

// ---------------------------------------------------------------------------------------------
// PWM
// ---------------------------------------------------------------------------------------------

/// The mixer's command to the four ESCs \[%\]; control task → sensor task (PWM thread), 40 Hz.
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("quadswarm::PwmCommand.v2")]
pub struct PwmCommand {
    /// Time of the state the command was computed from, and sequence number.
    pub stamp: Stamp,
    /// PWM of motors 1–4 \[%\], each in [0, 100] (the mixer's order, [`model::mixer`]).
    pub pwm: [f64; 4],
    /// Motors the mixer clipped: bit i for motor i + 1.
    pub clipped: u8,
    /// Zero.
    pub reserved: u8,
    /// The control loop's current streak of consecutive deadline misses (the failsafe's
    /// `DeadlineMisses` trigger).
    pub miss_streak: u16,
    /// Zero.
    pub reserved2: [u8; 4],
}

impl Topic for PwmCommand {
    const SERVICE: &'static str = service::PWM_COMMAND;
    fn stamp(&self) -> Stamp {
        self.stamp
    }
    fn validate(&self) -> Result<(), TopicError> {
        finite("PwmCommand", "pwm", &self.pwm)?;
        if let Some(&v) = self.pwm.iter().find(|v| !(0.0..=100.0).contains(*v)) {
            return Err(TopicError::OutOfRange {
                topic: "PwmCommand",
                field: "pwm",
                value: v,
                min: 0.0,
                max: 100.0,
            });
        }
        if self.clipped & !0x0f != 0 {
            return Err(TopicError::InvalidCode {
                topic: "PwmCommand",
                field: "clipped",
                value: self.clipped,
            });
        }
        Ok(())
    }
}

impl PwmCommand {
    /// From the model's PWM vector, validated (finite, within [0, 100] %).
    pub fn from_pwm(
        stamp: Stamp,
        pwm: &model::Pwm,
        clipped: [bool; 4],
    ) -> Result<Self, TopicError> {
        let mut bits = 0;
        for (i, c) in clipped.iter().enumerate() {
            if *c {
                bits |= 1 << i;
            }
        }
        let m = Self {
            stamp,
            pwm: (*pwm).into(),
            clipped: bits,
            reserved: 0,
            miss_streak: 0,
            reserved2: [0; 4],
        };
        m.validate()?;
        Ok(m)
    }

    /// From the mixer's output, validated.
    pub fn from_mixer(stamp: Stamp, out: &model::MixerOutput) -> Result<Self, TopicError> {
        Self::from_pwm(stamp, &out.pwm, out.clipped)
    }

    /// The model's PWM vector, validated.
    pub fn to_pwm(&self) -> Result<model::Pwm, TopicError> {
        self.validate()?;
        Ok(Vector4::from(self.pwm))
    }
}

impl TryFrom<&PwmCommand> for model::Pwm {
    type Error = TopicError;
    fn try_from(m: &PwmCommand) -> Result<Self, TopicError> {
        m.to_pwm()
    }
}

// ---------------------------------------------------------------------------------------------
// Predictions and peers
// ---------------------------------------------------------------------------------------------

/// A predicted XY trajectory of the position MPC: `points[k]` is `[x, v_x, y, v_y]` predicted
/// k + 1 control steps after the stamp (3.2.6); only the first `len` are valid.
///
/// The brief asked for x-y points; the velocities ride along because the planner's
/// [`planner::PeerInfo`] (delay compensation, avoidance) takes the XY state (3.45).
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("quadswarm::Trajectory.v1")]
pub struct Trajectory {
    /// Step between points \[ns\] (the control period, 25 ms).
    pub step_ns: u64,
    /// Number of valid points (≤ [`MAX_PREDICTION`]); 0 for the decentralized strategy.
    pub len: u32,
    /// Zero.
    pub reserved: [u8; 4],
    /// The points `[x, v_x, y, v_y]` \[m, m/s\].
    pub points: [[f64; XY_STATE]; MAX_PREDICTION],
}

impl Trajectory {
    /// The valid points.
    pub fn valid(&self) -> &[[f64; XY_STATE]] {
        &self.points[..(self.len as usize).min(MAX_PREDICTION)]
    }

    fn validate(&self, topic: &'static str) -> Result<(), TopicError> {
        if self.len as usize > MAX_PREDICTION {
            return Err(TopicError::TooLong {
                topic,
                field: "len",
                len: self.len as usize,
                max: MAX_PREDICTION,
            });
        }
        for p in self.valid() {
            finite(topic, "points", p)?;
        }
        Ok(())
    }

    /// From XY states (at most [`MAX_PREDICTION`] kept), validated.
    pub fn from_xy(step_ns: u64, points: &[Vector4<f64>]) -> Result<Self, TopicError> {
        let mut t = Self {
            step_ns,
            ..Self::default()
        };
        let n = points.len().min(MAX_PREDICTION);
        for (dst, src) in t.points.iter_mut().zip(&points[..n]) {
            *dst = (*src).into();
        }
        t.len = n as u32;
        t.validate("Trajectory")?;
        Ok(t)
    }
}

/// Our predicted trajectory, for the peers; control task → comm task, 40 Hz.
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("quadswarm::Prediction.v2")]
pub struct Prediction {
    /// Time of the state the prediction starts from, and sequence number.
    pub stamp: Stamp,
    /// The state the control step flew on (sent to the peers with the prediction).
    pub state: [f64; STATES],
    /// The prediction.
    pub trajectory: Trajectory,
}

impl Topic for Prediction {
    const SERVICE: &'static str = service::PREDICTION;
    fn stamp(&self) -> Stamp {
        self.stamp
    }
    fn validate(&self) -> Result<(), TopicError> {
        finite("Prediction", "state", &self.state)?;
        self.trajectory.validate("Prediction")
    }
}

/// A peer's packet as the comm task received it; comm task → control task.
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("quadswarm::PeerState.v1")]
pub struct PeerState {
    /// Time of receipt (our clock) and our sequence number.
    pub stamp: Stamp,
    /// The sender's time stamp of `state` \[ns\], in the common (synchronised) clock.
    pub sender_t_ns: u64,
    /// The sender's vehicle id.
    pub sender: u32,
    /// Zero.
    pub reserved: [u8; 4],
    /// The sender's 12-state estimate ([`model::StateIndex`] order).
    pub state: [f64; STATES],
    /// The sender's prediction (`len` 0 for the decentralized strategy).
    pub prediction: Trajectory,
}

impl Topic for PeerState {
    const SERVICE: &'static str = service::PEER_STATE;
    fn stamp(&self) -> Stamp {
        self.stamp
    }
    fn validate(&self) -> Result<(), TopicError> {
        finite("PeerState", "state", &self.state)?;
        self.prediction.validate("PeerState")
    }
}

impl PeerState {
    /// What the planner takes ([`planner::select_prediction`]): id, the sender's stamp in µs,
    /// its XY state `[x, v_x, y, v_y]` and prediction; validated.
    pub fn to_peer_info(&self) -> Result<planner::PeerInfo, TopicError> {
        self.validate()?;
        use model::StateIndex as S;
        let s = &self.state;
        let xy = Vector4::new(
            s[S::X as usize],
            s[S::Vx as usize],
            s[S::Y as usize],
            s[S::Vy as usize],
        );
        let mut info =
            planner::PeerInfo::without_prediction(self.sender, self.sender_t_ns / 1000, xy);
        for (dst, src) in info.prediction.iter_mut().zip(self.prediction.valid()) {
            *dst = Vector4::from(*src);
        }
        info.len = self.prediction.valid().len();
        Ok(info)
    }
}

// ---------------------------------------------------------------------------------------------
// Position fixes
// ---------------------------------------------------------------------------------------------

/// What a [`PositionFix`] carries ([`PositionFix::kind`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u8)]
pub enum FixKind {
    /// 1: a position with its variance (mocap, ATT_POS_MOCAP / VISION_POSITION_ESTIMATE).
    Position = 1,
    /// 2: raw ranges to UWB anchors (the EKF multilaterates).
    Ranges = 2,
}

impl TryFrom<u8> for FixKind {
    type Error = u8;
    fn try_from(v: u8) -> Result<Self, u8> {
        match v {
            1 => Ok(Self::Position),
            2 => Ok(Self::Ranges),
            other => Err(other),
        }
    }
}

/// A position fix from the positioning system; comm task → sensor task.
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("quadswarm::PositionFix.v1")]
pub struct PositionFix {
    /// Time of the measurement and sequence number.
    pub stamp: Stamp,
    /// [`FixKind`] code: 1 position, 2 ranges.
    pub kind: u8,
    /// Zero.
    pub reserved: [u8; 3],
    /// Number of valid anchors (kind 2; ≤ [`MAX_ANCHORS`]).
    pub anchor_count: u32,
    /// World position \[m\] (kind 1).
    pub position: [f64; 3],
    /// Variance of each axis \[m²\] (kind 1).
    pub variance: [f64; 3],
    /// Anchor positions \[m\] (kind 2, first `anchor_count`).
    pub anchors: [[f64; 3]; MAX_ANCHORS],
    /// Measured ranges \[m\] (kind 2, first `anchor_count`).
    pub ranges: [f64; MAX_ANCHORS],
}

impl Topic for PositionFix {
    const SERVICE: &'static str = service::POSITION_FIX;
    fn stamp(&self) -> Stamp {
        self.stamp
    }
    fn validate(&self) -> Result<(), TopicError> {
        const T: &str = "PositionFix";
        match FixKind::try_from(self.kind) {
            Ok(FixKind::Position) => {
                finite(T, "position", &self.position)?;
                if let Some(&v) = self
                    .variance
                    .iter()
                    .find(|v| !(**v >= 0.0 && v.is_finite()))
                {
                    return Err(if v.is_finite() {
                        TopicError::OutOfRange {
                            topic: T,
                            field: "variance",
                            value: v,
                            min: 0.0,
                            max: f64::MAX,
                        }
                    } else {
                        TopicError::NonFinite {
                            topic: T,
                            field: "variance",
                        }
                    });
                }
            }
            Ok(FixKind::Ranges) => {
                let n = self.anchor_count as usize;
                if n > MAX_ANCHORS {
                    return Err(TopicError::TooLong {
                        topic: T,
                        field: "anchor_count",
                        len: n,
                        max: MAX_ANCHORS,
                    });
                }
                for a in &self.anchors[..n] {
                    finite(T, "anchors", a)?;
                }
                finite(T, "ranges", &self.ranges[..n])?;
                if let Some(&r) = self.ranges[..n].iter().find(|r| **r < 0.0) {
                    return Err(TopicError::OutOfRange {
                        topic: T,
                        field: "ranges",
                        value: r,
                        min: 0.0,
                        max: f64::MAX,
                    });
                }
            }
            Err(code) => {
                return Err(TopicError::InvalidCode {
                    topic: T,
                    field: "kind",
                    value: code,
                });
            }
        }
        Ok(())
    }
}

impl PositionFix {
    /// A position fix with its per-axis variance, validated.
    pub fn position(
        stamp: Stamp,
        position: &Vector3<f64>,
        variance: &Vector3<f64>,
    ) -> Result<Self, TopicError> {
        let m = Self {
            stamp,
            kind: FixKind::Position as u8,
            position: (*position).into(),
            variance: (*variance).into(),
            ..Self::default()
        };
        m.validate()?;
        Ok(m)
    }

    /// From the simulator's UWB ranges (its time `t` \[s\] becomes the stamp), validated.
    pub fn from_ranges(s: &mission::RangeSample, seq: u64) -> Result<Self, TopicError> {
        let n = s.count.min(MAX_ANCHORS);
        if s.count > MAX_ANCHORS {
            return Err(TopicError::TooLong {
                topic: "PositionFix",
                field: "anchor_count",
                len: s.count,
                max: MAX_ANCHORS,
            });
        }
        let mut m = Self {
            stamp: Stamp::new(seconds_to_ns("PositionFix", s.t)?, seq),
            kind: FixKind::Ranges as u8,
            anchor_count: n as u32,
            ..Self::default()
        };
        for i in 0..n {
            m.anchors[i] = s.anchors[i].into();
            m.ranges[i] = s.ranges[i];
        }
        m.validate()?;
        Ok(m)
    }

    /// The simulator's range sample (kind 2 only), validated.
    pub fn to_ranges(&self) -> Result<mission::RangeSample, TopicError> {
        self.validate()?;
        if self.kind != FixKind::Ranges as u8 {
            return Err(TopicError::InvalidCode {
                topic: "PositionFix",
                field: "kind",
                value: self.kind,
            });
        }
        let n = self.anchor_count as usize;
        let mut s = mission::RangeSample {
            t: self.stamp.seconds(),
            count: n,
            anchors: [Vector3::zeros(); MAX_ANCHORS],
            ranges: [0.0; MAX_ANCHORS],
        };
        for i in 0..n {
            s.anchors[i] = Vector3::from(self.anchors[i]);
            s.ranges[i] = self.ranges[i];
        }
        Ok(s)
    }
}

// ---------------------------------------------------------------------------------------------
// Failsafe
// ---------------------------------------------------------------------------------------------

pub use vehicle::failsafe::{Mode, Reaction, Trigger};

/// A mode change of the failsafe state machine; the task that decides → all tasks and the logger.
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("quadswarm::FailsafeEvent.v2")]
pub struct FailsafeEvent {
    /// Time of the change and sequence number.
    pub stamp: Stamp,
    /// Where the reaction holds or descends (the estimate when it began) \[m, world\].
    pub anchor: [f64; 3],
    /// A trigger-specific detail, e.g. the lost peer's id or the number of misses.
    pub detail: u32,
    /// New [`Mode`] code.
    pub mode: u8,
    /// Previous [`Mode`] code.
    pub previous: u8,
    /// [`Trigger`] code.
    pub trigger: u8,
    /// [`Reaction`] code.
    pub reaction: u8,
}

impl Topic for FailsafeEvent {
    const SERVICE: &'static str = service::FAILSAFE;
    fn stamp(&self) -> Stamp {
        self.stamp
    }
    fn validate(&self) -> Result<(), TopicError> {
        finite("FailsafeEvent", "anchor", &self.anchor)?;
        self.decode().map(|_| ())
    }
}

impl FailsafeEvent {
    /// An event.
    pub fn new(
        stamp: Stamp,
        previous: Mode,
        mode: Mode,
        trigger: Trigger,
        reaction: Reaction,
        detail: u32,
    ) -> Self {
        Self {
            stamp,
            anchor: [0.0; 3],
            detail,
            mode: mode as u8,
            previous: previous as u8,
            trigger: trigger as u8,
            reaction: reaction as u8,
        }
    }

    /// The codes decoded: (previous, mode, trigger, reaction).
    pub fn decode(&self) -> Result<(Mode, Mode, Trigger, Reaction), TopicError> {
        const T: &str = "FailsafeEvent";
        let bad = |field, value| TopicError::InvalidCode {
            topic: T,
            field,
            value,
        };
        Ok((
            Mode::try_from(self.previous).map_err(|v| bad("previous", v))?,
            Mode::try_from(self.mode).map_err(|v| bad("mode", v))?,
            Trigger::try_from(self.trigger).map_err(|v| bad("trigger", v))?,
            Reaction::try_from(self.reaction).map_err(|v| bad("reaction", v))?,
        ))
    }
}

/// An operator's command to the failsafe state machine ([`vehicle::failsafe::Command`]); the
/// ground link or the SIL supervisor → sensor task.
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("quadswarm::OperatorCommand.v2")]
pub struct OperatorCommand {
    /// When it was sent and sequence number.
    pub stamp: Stamp,
    /// Chosen by the sender, echoed in the [`CommandAnswer`] (several senders share the topic:
    /// the ground link, `flight command`).
    pub request_id: u64,
    /// 1 arm, 2 disarm, 3 take-off, 4 land, 5 kill.
    pub command: u8,
    /// Zero.
    pub reserved: [u8; 7],
}

impl Topic for OperatorCommand {
    const SERVICE: &'static str = service::OPERATOR_COMMAND;
    fn stamp(&self) -> Stamp {
        self.stamp
    }
    fn validate(&self) -> Result<(), TopicError> {
        self.decode().map(|_| ())
    }
}

impl OperatorCommand {
    /// The message for `command`.
    pub fn new(stamp: Stamp, command: vehicle::failsafe::Command) -> Self {
        use vehicle::failsafe::Command as C;
        let code = match command {
            C::Arm => 1,
            C::Disarm => 2,
            C::TakeOff => 3,
            C::Land => 4,
            C::Kill => 5,
        };
        Self {
            stamp,
            request_id: 0,
            command: code,
            reserved: [0; 7],
        }
    }

    /// The message for `command` with the sender's `request_id`.
    pub fn request(stamp: Stamp, command: vehicle::failsafe::Command, request_id: u64) -> Self {
        Self {
            request_id,
            ..Self::new(stamp, command)
        }
    }

    /// The command, if the code names one.
    pub fn decode(&self) -> Result<vehicle::failsafe::Command, TopicError> {
        use vehicle::failsafe::Command as C;
        Ok(match self.command {
            1 => C::Arm,
            2 => C::Disarm,
            3 => C::TakeOff,
            4 => C::Land,
            5 => C::Kill,
            value => {
                return Err(TopicError::InvalidCode {
                    topic: "OperatorCommand",
                    field: "command",
                    value,
                });
            }
        })
    }
}

/// What the failsafe answered to an [`OperatorCommand`]; sensor task → the command's sender
/// (the ground link acknowledges with it, `flight command` prints it).
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("quadswarm::CommandAnswer.v1")]
pub struct CommandAnswer {
    /// When the failsafe decided, and sequence number.
    pub stamp: Stamp,
    /// The command's [`OperatorCommand::request_id`].
    pub request_id: u64,
    /// The command's code ([`OperatorCommand::command`]).
    pub command: u8,
    /// [`answer_codes`]: accepted, refused in this mode, not ready.
    pub outcome: u8,
    /// The [`Mode`] code after the decision.
    pub mode: u8,
    /// Zero.
    pub reserved: [u8; 5],
}

/// Codes of [`CommandAnswer::outcome`].
pub mod answer_codes {
    /// The failsafe made the transition.
    pub const ACCEPTED: u8 = 0;
    /// The command does not apply in the current mode.
    pub const NOT_IN_MODE: u8 = 1;
    /// Arming needs a calibrated estimator and a recent position fix.
    pub const NOT_READY: u8 = 2;
}

impl Topic for CommandAnswer {
    const SERVICE: &'static str = service::COMMAND_ANSWER;
    fn stamp(&self) -> Stamp {
        self.stamp
    }
    fn validate(&self) -> Result<(), TopicError> {
        let bad = |field, value| TopicError::InvalidCode {
            topic: "CommandAnswer",
            field,
            value,
        };
        if self.outcome > answer_codes::NOT_READY {
            return Err(bad("outcome", self.outcome));
        }
        Mode::try_from(self.mode).map_err(|v| bad("mode", v))?;
        Ok(())
    }
}

impl CommandAnswer {
    /// The answer to `command` (the failsafe's result, the mode after it).
    pub fn new(
        stamp: Stamp,
        command: &OperatorCommand,
        result: Result<(), vehicle::failsafe::Refusal>,
        mode: Mode,
    ) -> Self {
        use vehicle::failsafe::Refusal;
        Self {
            stamp,
            request_id: command.request_id,
            command: command.command,
            outcome: match result {
                Ok(()) => answer_codes::ACCEPTED,
                Err(Refusal::NotInMode { .. }) => answer_codes::NOT_IN_MODE,
                Err(Refusal::NotReady(_)) => answer_codes::NOT_READY,
            },
            mode: mode as u8,
            reserved: [0; 5],
        }
    }
}

/// An operator's position target (ground link `SET_POSITION_TARGET_LOCAL_NED`); comm task →
/// control task, which flies it in place of the mission's reference until the next target.
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("quadswarm::TargetReference.v1")]
pub struct TargetReference {
    /// When it was received, and sequence number.
    pub stamp: Stamp,
    /// Position \[m, world\].
    pub position: [f64; 3],
    /// Heading \[rad, world\], used when [`TargetReference::has_yaw`] is 1.
    pub yaw: f64,
    /// 1 when the target sets the heading, 0 to keep the mission's.
    pub has_yaw: u8,
    /// Zero.
    pub reserved: [u8; 7],
}

/// The lowest operator target \[m\]: half the take-off altitude (landing is a command; a
/// target on the ground would press a flying vehicle into it with the motors on).
pub const MIN_TARGET_ALTITUDE: f64 = 0.5;
/// How far from the origin an operator target may be \[m\].
pub const MAX_TARGET_DISTANCE: f64 = 100.0;

impl Topic for TargetReference {
    const SERVICE: &'static str = service::TARGET_REFERENCE;
    fn stamp(&self) -> Stamp {
        self.stamp
    }
    fn validate(&self) -> Result<(), TopicError> {
        const T: &str = "TargetReference";
        finite(T, "position", &self.position)?;
        finite(T, "yaw", &[self.yaw])?;
        let distance = self.position.iter().map(|v| v * v).sum::<f64>().sqrt();
        if distance > MAX_TARGET_DISTANCE {
            return Err(TopicError::OutOfRange {
                topic: T,
                field: "position",
                value: distance,
                min: 0.0,
                max: MAX_TARGET_DISTANCE,
            });
        }
        if self.position[2] < MIN_TARGET_ALTITUDE {
            return Err(TopicError::OutOfRange {
                topic: T,
                field: "position z",
                value: self.position[2],
                min: MIN_TARGET_ALTITUDE,
                max: MAX_TARGET_DISTANCE,
            });
        }
        if self.has_yaw > 1 {
            return Err(TopicError::InvalidCode {
                topic: T,
                field: "has_yaw",
                value: self.has_yaw,
            });
        }
        Ok(())
    }
}

/// What the controller flies at a control step: its position reference and the attitude and
/// thrust the position and altitude MPCs ask for; control task → ground link, logger, 40 Hz.
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("quadswarm::ControlTarget.v1")]
pub struct ControlTarget {
    /// Time of the state the step flew on, and sequence number.
    pub stamp: Stamp,
    /// Position reference \[m, world\] (after the ramp and the failsafe's setpoint).
    pub position: [f64; 3],
    /// Heading reference \[rad\].
    pub yaw: f64,
    /// Attitude reference `[φ̄, θ̄, ψ̄]` \[rad\] (after feed-forward).
    pub attitude: [f64; 3],
    /// Collective thrust \[N\].
    pub thrust: f64,
    /// Collective thrust as a fraction of all four motors at full PWM.
    pub thrust_fraction: f64,
}

impl Topic for ControlTarget {
    const SERVICE: &'static str = service::CONTROL_TARGET;
    fn stamp(&self) -> Stamp {
        self.stamp
    }
    fn validate(&self) -> Result<(), TopicError> {
        const T: &str = "ControlTarget";
        finite(T, "position", &self.position)?;
        finite(T, "attitude", &self.attitude)?;
        finite(
            T,
            "yaw, thrust",
            &[self.yaw, self.thrust, self.thrust_fraction],
        )
    }
}

/// The inputs one control step consumed, by reference to the messages of their topics: control
/// task → logger, 40 Hz. `flight replay` feeds the logged messages it names through the same
/// step ([`crate::tasks::control::ControlLoop`]) and compares the outputs with the logged ones.
///
/// Each input topic's messages drained by the step are `consumed_count[i]` messages of that
/// topic's publisher from sequence number `consumed_first[i]` on (index [`control_inputs`]).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, ZeroCopySend)]
#[repr(C)]
#[type_name("quadswarm::ControlStep.v1")]
pub struct ControlStep {
    /// The step's wake-up time, and the step's index since the control task started.
    pub stamp: Stamp,
    /// Deadlines skipped before this release (the deadline-miss streak grows on them).
    pub skipped: u64,
    /// Sequence number of the state estimate the step flew on ([`NO_MESSAGE`]: none yet).
    pub estimate_seq: u64,
    /// First sequence number drained per input ([`control_inputs`]).
    pub consumed_first: [u64; control_inputs::COUNT],
    /// Messages drained per input.
    pub consumed_count: [u32; control_inputs::COUNT],
}

/// `ControlStep::estimate_seq` of a step before the first estimate.
pub const NO_MESSAGE: u64 = u64::MAX;

/// The control step's drained inputs, as indices of [`ControlStep::consumed_first`].
pub mod control_inputs {
    /// [`super::PeerState`].
    pub const PEER_STATE: usize = 0;
    /// [`super::FailsafeEvent`].
    pub const FAILSAFE: usize = 1;
    /// [`super::TargetReference`].
    pub const TARGET_REFERENCE: usize = 2;
    /// [`super::ParameterValues`].
    pub const PARAMETER_VALUES: usize = 3;
    /// Inputs.
    pub const COUNT: usize = 4;
    /// Their topics, by index.
    pub const TOPICS: [&str; COUNT] = [
        super::service::PEER_STATE,
        super::service::FAILSAFE,
        super::service::TARGET_REFERENCE,
        super::service::PARAMETER_VALUES,
    ];
}

impl Topic for ControlStep {
    const SERVICE: &'static str = service::CONTROL_STEP;
    fn stamp(&self) -> Stamp {
        self.stamp
    }
    fn validate(&self) -> Result<(), TopicError> {
        Ok(())
    }
}

/// Most parameters a [`ParameterValues`] carries (the table has about 50).
pub const MAX_PARAMETERS: usize = 64;

/// Every value of the vehicle's [`vehicle::parameters::ParameterTable`], in its order, after a
/// parameter was set over the ground link; comm task → control and sensor tasks, which apply
/// them on the ground.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("quadswarm::ParameterValues.v1")]
pub struct ParameterValues {
    /// When the set was accepted, and sequence number.
    pub stamp: Stamp,
    /// Entries of `values` in use (the table's length).
    pub count: u32,
    /// Zero.
    pub reserved: [u8; 4],
    /// The values, by parameter index.
    pub values: [f64; MAX_PARAMETERS],
}

impl Default for ParameterValues {
    fn default() -> Self {
        Self {
            stamp: Stamp::default(),
            count: 0,
            reserved: [0; 4],
            values: [0.0; MAX_PARAMETERS],
        }
    }
}

impl Topic for ParameterValues {
    const SERVICE: &'static str = service::PARAMETER_VALUES;
    fn stamp(&self) -> Stamp {
        self.stamp
    }
    fn validate(&self) -> Result<(), TopicError> {
        let n = self.count as usize;
        if n > MAX_PARAMETERS {
            return Err(TopicError::OutOfRange {
                topic: "ParameterValues",
                field: "count",
                value: n as f64,
                min: 0.0,
                max: MAX_PARAMETERS as f64,
            });
        }
        finite("ParameterValues", "values", &self.values[..n])
    }
}

impl ParameterValues {
    /// The values of `table` (at most [`MAX_PARAMETERS`]).
    pub fn of(stamp: Stamp, table: &vehicle::parameters::ParameterTable) -> Self {
        let mut m = Self {
            stamp,
            ..Self::default()
        };
        let n = table.len().min(MAX_PARAMETERS);
        for i in 0..n {
            m.values[i] = table.value(i).unwrap_or(f64::NAN);
        }
        m.count = n as u32;
        m
    }

    /// Applies the values to `table`, all at once ([`vehicle::parameters::ParameterTable::set_all`]).
    /// Returns whether anything changed; a message for another table or a refused set is an
    /// error, and the table keeps what it had.
    pub fn apply_to(
        &self,
        table: &mut vehicle::parameters::ParameterTable,
    ) -> Result<bool, vehicle::parameters::ParameterError> {
        let n = (self.count as usize).min(MAX_PARAMETERS);
        table.set_all(&self.values[..n])
    }
}

// ---------------------------------------------------------------------------------------------
// Loop timing
// ---------------------------------------------------------------------------------------------

/// Which loop a [`LoopTiming`] describes (wire code in parentheses).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u8)]
pub enum LoopId {
    /// 0: sensor fusion, 100 Hz.
    SensorFusion = 0,
    /// 1: control, 40 Hz.
    Control = 1,
    /// 2: the UDP broadcast of the comm task.
    UdpWrite = 2,
}

impl TryFrom<u8> for LoopId {
    type Error = u8;
    fn try_from(v: u8) -> Result<Self, u8> {
        Ok(match v {
            0 => Self::SensorFusion,
            1 => Self::Control,
            2 => Self::UdpWrite,
            other => return Err(other),
        })
    }
}

/// The timing statistics of one periodic loop since its start; each loop → logger, ~1 Hz.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, ZeroCopySend)]
#[repr(C)]
#[type_name("quadswarm::LoopTiming.v1")]
pub struct LoopTiming {
    /// Time of the report and sequence number.
    pub stamp: Stamp,
    /// Nominal period \[ns\].
    pub period_ns: u64,
    /// Last measured period \[ns\].
    pub last_period_ns: u64,
    /// Iterations released.
    pub iterations: u64,
    /// Iterations that overran their deadline.
    pub deadline_misses: u64,
    /// Deadlines skipped after overruns.
    pub skipped_periods: u64,
    /// |period − nominal|, median \[ns\].
    pub jitter_p50_ns: u64,
    /// |period − nominal|, 99th percentile \[ns\].
    pub jitter_p99_ns: u64,
    /// |period − nominal|, maximum \[ns\].
    pub jitter_max_ns: u64,
    /// Wake-up latency after the deadline, 99th percentile \[ns\].
    pub latency_p99_ns: u64,
    /// Wake-up latency after the deadline, maximum \[ns\].
    pub latency_max_ns: u64,
    /// [`LoopId`] code.
    pub loop_id: u8,
    /// What the real-time request got ([`crate::rt::rt_flags`] bits).
    pub rt_flags: u8,
    /// Zero.
    pub reserved: [u8; 6],
}

impl Topic for LoopTiming {
    const SERVICE: &'static str = service::LOOP_TIMING;
    fn stamp(&self) -> Stamp {
        self.stamp
    }
    fn validate(&self) -> Result<(), TopicError> {
        LoopId::try_from(self.loop_id).map_err(|v| TopicError::InvalidCode {
            topic: "LoopTiming",
            field: "loop_id",
            value: v,
        })?;
        Ok(())
    }
}

impl LoopTiming {
    /// A report of `stats` for loop `id`.
    pub fn from_stats(
        stamp: Stamp,
        id: LoopId,
        stats: &crate::rt::LoopStats,
        rt_flags: u8,
    ) -> Self {
        let j = stats.jitter_percentiles();
        let l = stats.latency_percentiles();
        Self {
            stamp,
            period_ns: stats.period_ns,
            last_period_ns: stats.last_period_ns,
            iterations: stats.iterations,
            deadline_misses: stats.deadline_misses,
            skipped_periods: stats.skipped_periods,
            jitter_p50_ns: j.p50,
            jitter_p99_ns: j.p99,
            jitter_max_ns: j.max,
            latency_p99_ns: l.p99,
            latency_max_ns: l.max,
            loop_id: id as u8,
            rt_flags,
            reserved: [0; 6],
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn layouts_have_no_implicit_padding() {
        use core::mem::size_of;
        assert_eq!(size_of::<Stamp>(), 16);
        assert_eq!(size_of::<ImuSample>(), 16 + 72 + 8);
        assert_eq!(size_of::<StateEstimate>(), 16 + 8 * (12 + 3 + 15) + 8);
        assert_eq!(size_of::<PwmCommand>(), 16 + 32 + 8);
        assert_eq!(size_of::<Trajectory>(), 16 + 8 * 4 * MAX_PREDICTION);
        assert_eq!(size_of::<PositionFix>(), 16 + 8 + 48 + 8 * 4 * MAX_ANCHORS);
        assert_eq!(size_of::<FailsafeEvent>(), 48);
        assert_eq!(size_of::<LoopTiming>(), 16 + 8 * 10 + 8);
        assert_eq!(size_of::<OperatorCommand>(), 16 + 8 + 8);
        assert_eq!(size_of::<CommandAnswer>(), 16 + 8 + 8);
        assert_eq!(size_of::<TargetReference>(), 16 + 8 * 4 + 8);
        assert_eq!(size_of::<ControlTarget>(), 16 + 8 * 9);
        assert_eq!(size_of::<ParameterValues>(), 16 + 8 + 8 * MAX_PARAMETERS);
    }

    #[test]
    fn operator_targets_are_validated() {
        let mut t = TargetReference {
            position: [1.0, -2.0, 1.5],
            ..TargetReference::default()
        };
        assert!(t.validate().is_ok());
        t.position[2] = -0.1; // below the ground
        assert!(t.validate().is_err());
        t.position[2] = 0.2; // on it: landing is a command
        assert!(t.validate().is_err());
        t.position = [150.0, 0.0, 1.0];
        assert!(t.validate().is_err());
        t.position = [0.0, f64::NAN, 1.0];
        assert!(t.validate().is_err());
        t.position = [0.0, 0.0, 1.0];
        t.has_yaw = 2;
        assert!(t.validate().is_err());
    }

    #[test]
    fn parameter_values_carry_a_set_to_another_table() {
        let params = model::Params::default();
        let config = fmpc::cascade::CascadeConfig::thesis_simulation();
        let mut ground = vehicle::parameters::ParameterTable::new(params, config);
        let mut control = ground.clone();
        ground.set("MPC_MAX_TILT", 12.0).unwrap();
        ground.set("MASS", 0.5).unwrap();
        let values = ParameterValues::of(Stamp::new(1, 0), &ground);
        assert!(values.validate().is_ok());
        assert_eq!(values.apply_to(&mut control), Ok(true));
        assert_eq!(control.config().max_tilt_deg, 12.0);
        assert_eq!(control.params().mass, 0.5);
        // Again: nothing changes.
        assert_eq!(values.apply_to(&mut control), Ok(false));
        // A corrupt value is refused by the table's validation.
        let mut bad = values;
        bad.values[control.index_of("MASS").unwrap()] = -1.0;
        assert!(bad.apply_to(&mut control).is_err());
        assert_eq!(control.params().mass, 0.5);
    }

    #[test]
    fn codes_round_trip() {
        for m in 0..=5u8 {
            assert_eq!(Mode::try_from(m).map(|v| v as u8), Ok(m));
        }
        assert_eq!(Mode::try_from(6), Err(6));
        for t in 0..=5u8 {
            assert_eq!(Trigger::try_from(t).map(|v| v as u8), Ok(t));
        }
        for r in 0..=4u8 {
            assert_eq!(Reaction::try_from(r).map(|v| v as u8), Ok(r));
        }
        let e = FailsafeEvent {
            mode: 9,
            ..FailsafeEvent::default()
        };
        assert!(matches!(
            e.validate(),
            Err(TopicError::InvalidCode { field: "mode", .. })
        ));
    }
}
