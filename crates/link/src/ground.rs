//! The ground-station side of the link (docs/link.md, "Ground link"): the standard MAVLink
//! messages QGroundControl, pymavlink and MAVSDK speak, built from and parsed into the
//! project's values. Socket-free and clock-free like [`crate::codec`]: the comm task decides
//! when to send and what to do with a request.
//!
//! Frames: the project's world is z up ([`WorldConvention`], north-west-up by default), MAVLink's
//! NED with FRD bodies. Every builder takes world values and converts; every parser returns
//! world values. Positions and velocities map by the convention's matrix; attitudes go through
//! the quaternion (`R_ned = M R_world F`); body rates `(p, q, r)_FLU = (p, −q, −r)_FRD`.

use crate::codec::DropCounters;
use crate::dialect::{
    ATTITUDE_DATA, ATTITUDE_QUATERNION_DATA, ATTITUDE_TARGET_DATA, AttitudeTargetTypemask,
    COMMAND_ACK_DATA, COMMAND_LONG_DATA, HEARTBEAT_DATA, LOCAL_POSITION_NED_DATA, MavAutopilot,
    MavCmd, MavFrame, MavMessage, MavModeFlag, MavParamError, MavParamType, MavResult, MavSeverity,
    MavState, MavSysStatusSensor, MavSysStatusSensorExtended, MavType, PARAM_ERROR_DATA,
    PARAM_VALUE_DATA, POSITION_TARGET_LOCAL_NED_DATA, PositionTargetTypemask,
    SERVO_OUTPUT_RAW_DATA, SET_POSITION_TARGET_LOCAL_NED_DATA, STATUSTEXT_DATA, SYS_STATUS_DATA,
};
use crate::messages::{WorldConvention, euler_zyx_from_quat, quat_from_euler_zyx};

/// `param2` of `MAV_CMD_COMPONENT_ARM_DISARM` that makes a disarm a kill switch (the value
/// PX4 and ArduPilot use for "force").
pub const FORCE_DISARM_MAGIC: f32 = 21196.0;
/// Longest parameter id (MAVLink's `char[16]`).
pub const PARAM_ID_LEN: usize = 16;
/// Longest STATUSTEXT text in one chunk.
pub const STATUSTEXT_LEN: usize = 50;

/// What a ground station asks of the vehicle.
#[derive(Debug, Clone, PartialEq)]
pub enum GroundRequest {
    /// A `COMMAND_LONG` this vehicle must answer with `COMMAND_ACK`.
    Command(CommandRequest),
    /// `SET_POSITION_TARGET_LOCAL_NED`: fly to this world position.
    Target(TargetRequest),
    /// `PARAM_REQUEST_LIST`.
    ParamList,
    /// `PARAM_REQUEST_READ`.
    ParamRead(ParamRef),
    /// `PARAM_SET`.
    ParamSet {
        /// The parameter's id.
        name: String,
        /// The value asked for.
        value: f32,
    },
    /// A station's `HEARTBEAT` (it is alive; nothing to answer).
    StationHeartbeat,
}

/// A parameter named by id or by index.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum ParamRef {
    /// By id.
    Name(String),
    /// By index.
    Index(u16),
}

/// The vehicle commands of `COMMAND_LONG` this stack implements.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum VehicleCommand {
    /// `MAV_CMD_COMPONENT_ARM_DISARM`, param1 = 1.
    Arm,
    /// `MAV_CMD_COMPONENT_ARM_DISARM`, param1 = 0.
    Disarm,
    /// `MAV_CMD_NAV_TAKEOFF`.
    TakeOff,
    /// `MAV_CMD_NAV_LAND`.
    Land,
    /// `MAV_CMD_COMPONENT_ARM_DISARM` param1 = 0 with param2 = 21196, or
    /// `MAV_CMD_DO_FLIGHTTERMINATION` param1 = 1: motors off at once.
    Kill,
    /// `MAV_CMD_PREFLIGHT_STORAGE` param1 = 1: write the parameters to their files.
    StoreParameters,
    /// `MAV_CMD_SET_MESSAGE_INTERVAL`: send message `id` every `interval_us` (−1 stop, 0 default).
    SetMessageInterval {
        /// Message id.
        id: u32,
        /// Interval \[µs\], −1 to stop, 0 for the default.
        interval_us: i64,
    },
    /// Any other command (answered `MAV_RESULT_UNSUPPORTED`).
    Unsupported,
}

/// A `COMMAND_LONG` for this vehicle.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CommandRequest {
    /// What it asks.
    pub command: VehicleCommand,
    /// The MAVLink command id (echoed in the ack).
    pub id: MavCmd,
    /// The sender (the ack's target).
    pub from: (u8, u8),
    /// 0 for the first transmission, more for a retransmission (its ack was lost).
    pub confirmation: u8,
}

/// A position target in the world frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TargetRequest {
    /// Position \[m, world\].
    pub position: [f64; 3],
    /// Heading \[rad, world\], if the target sets it.
    pub yaw: Option<f64>,
}

/// Why a request was refused before it reached the vehicle's logic.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum RequestError {
    /// A `SET_POSITION_TARGET_LOCAL_NED` in another frame than `MAV_FRAME_LOCAL_NED`.
    #[error("position targets must be in MAV_FRAME_LOCAL_NED")]
    UnsupportedFrame,
    /// A target that ignores its position (velocity or acceleration only).
    #[error("position targets must set x, y and z")]
    PositionIgnored,
    /// A non-finite value.
    #[error("{0} is not finite")]
    NonFinite(&'static str),
    /// A parameter id that is not UTF-8.
    #[error("parameter id is not UTF-8")]
    BadParamId,
}

fn addressed_to(own: u8, target_system: u8, target_component: u8) -> bool {
    (target_system == 0 || target_system == own) && matches!(target_component, 0 | 1)
}

fn param_id(id: &[u8]) -> Result<String, RequestError> {
    let end = id.iter().position(|b| *b == 0).unwrap_or(id.len());
    core::str::from_utf8(&id[..end])
        .map(str::to_owned)
        .map_err(|_| RequestError::BadParamId)
}

/// The ground request in `msg` from system `sender` (component `component`), if it is one and
/// is addressed to system `own` (or to all, target 0). Messages for other systems, and messages
/// that are not requests (telemetry of other vehicles), give `Ok(None)`.
pub fn request(
    msg: &MavMessage,
    own: u8,
    sender: (u8, u8),
    convention: WorldConvention,
) -> Result<Option<GroundRequest>, RequestError> {
    Ok(Some(match msg {
        MavMessage::COMMAND_LONG(d) => {
            if !addressed_to(own, d.target_system, d.target_component) {
                return Ok(None);
            }
            GroundRequest::Command(CommandRequest {
                command: vehicle_command(d),
                id: d.command,
                from: sender,
                confirmation: d.confirmation,
            })
        }
        // QGroundControl and MAVSDK send some commands as COMMAND_INT: none is implemented,
        // but each gets its answer (they would retry until a timeout otherwise).
        MavMessage::COMMAND_INT(d) => {
            if !addressed_to(own, d.target_system, d.target_component) {
                return Ok(None);
            }
            GroundRequest::Command(CommandRequest {
                command: VehicleCommand::Unsupported,
                id: d.command,
                from: sender,
                confirmation: 0,
            })
        }
        MavMessage::SET_POSITION_TARGET_LOCAL_NED(d) => {
            if !addressed_to(own, d.target_system, d.target_component) {
                return Ok(None);
            }
            if d.coordinate_frame != MavFrame::MAV_FRAME_LOCAL_NED {
                return Err(RequestError::UnsupportedFrame);
            }
            let ignored = PositionTargetTypemask::POSITION_TARGET_TYPEMASK_X_IGNORE
                | PositionTargetTypemask::POSITION_TARGET_TYPEMASK_Y_IGNORE
                | PositionTargetTypemask::POSITION_TARGET_TYPEMASK_Z_IGNORE;
            if d.type_mask.intersects(ignored) {
                return Err(RequestError::PositionIgnored);
            }
            let ned = [f64::from(d.x), f64::from(d.y), f64::from(d.z)];
            if ned.iter().any(|v| !v.is_finite()) {
                return Err(RequestError::NonFinite("position target"));
            }
            let yaw = if d
                .type_mask
                .contains(PositionTargetTypemask::POSITION_TARGET_TYPEMASK_YAW_IGNORE)
            {
                None
            } else if d.yaw.is_finite() {
                Some(yaw_from_ned(f64::from(d.yaw), convention))
            } else {
                return Err(RequestError::NonFinite("yaw target"));
            };
            GroundRequest::Target(TargetRequest {
                position: convention.position_from_ned(ned),
                yaw,
            })
        }
        MavMessage::PARAM_REQUEST_LIST(d) => {
            if !addressed_to(own, d.target_system, d.target_component) {
                return Ok(None);
            }
            GroundRequest::ParamList
        }
        MavMessage::PARAM_REQUEST_READ(d) => {
            if !addressed_to(own, d.target_system, d.target_component) {
                return Ok(None);
            }
            GroundRequest::ParamRead(match u16::try_from(d.param_index) {
                Ok(i) => ParamRef::Index(i),
                Err(_) => ParamRef::Name(param_id(&d.param_id[..])?),
            })
        }
        MavMessage::PARAM_SET(d) => {
            if !addressed_to(own, d.target_system, d.target_component) {
                return Ok(None);
            }
            GroundRequest::ParamSet {
                name: param_id(&d.param_id[..])?,
                value: d.param_value,
            }
        }
        MavMessage::HEARTBEAT(d) if d.mavtype == MavType::MAV_TYPE_GCS => {
            GroundRequest::StationHeartbeat
        }
        _ => return Ok(None),
    }))
}

fn vehicle_command(d: &COMMAND_LONG_DATA) -> VehicleCommand {
    match d.command {
        MavCmd::MAV_CMD_COMPONENT_ARM_DISARM if d.param1 >= 0.5 => VehicleCommand::Arm,
        MavCmd::MAV_CMD_COMPONENT_ARM_DISARM if d.param2 == FORCE_DISARM_MAGIC => {
            VehicleCommand::Kill
        }
        MavCmd::MAV_CMD_COMPONENT_ARM_DISARM => VehicleCommand::Disarm,
        MavCmd::MAV_CMD_NAV_TAKEOFF => VehicleCommand::TakeOff,
        MavCmd::MAV_CMD_NAV_LAND => VehicleCommand::Land,
        MavCmd::MAV_CMD_DO_FLIGHTTERMINATION if d.param1 >= 0.5 => VehicleCommand::Kill,
        MavCmd::MAV_CMD_PREFLIGHT_STORAGE if d.param1 == 1.0 => VehicleCommand::StoreParameters,
        // A message id is a whole number below 2^24; the interval finite and at least −1.
        MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL
            if d.param1.fract() == 0.0
                && (0.0..16_777_216.0).contains(&d.param1)
                && d.param2.is_finite()
                && d.param2 >= -1.0 =>
        {
            VehicleCommand::SetMessageInterval {
                id: d.param1 as u32,
                interval_us: d.param2.min(1e12) as i64,
            }
        }
        _ => VehicleCommand::Unsupported,
    }
}

/// A heading about the world's z axis from a NED yaw.
pub fn yaw_from_ned(yaw_ned: f64, convention: WorldConvention) -> f64 {
    euler_from_ned([0.0, 0.0, yaw_ned], convention)[2]
}

/// A heading about the world's z axis as a NED yaw.
pub fn yaw_to_ned(yaw: f64, convention: WorldConvention) -> f64 {
    euler_to_ned([0.0, 0.0, yaw], convention)[2]
}

/// World/FLU Euler angles (Z-Y-X: roll, pitch, yaw) as NED/FRD Euler angles.
pub fn euler_to_ned(euler: [f64; 3], convention: WorldConvention) -> [f64; 3] {
    let q = quat_from_euler_zyx(euler[0], euler[1], euler[2]);
    euler_zyx_from_quat(convention.attitude_to_ned(q))
}

/// NED/FRD Euler angles as world/FLU Euler angles.
pub fn euler_from_ned(euler: [f64; 3], convention: WorldConvention) -> [f64; 3] {
    let q = quat_from_euler_zyx(euler[0], euler[1], euler[2]);
    euler_zyx_from_quat(convention.attitude_from_ned(q))
}

/// Body rates FLU → FRD (the same rotation both ways).
pub fn rates_to_frd(rates: [f64; 3]) -> [f64; 3] {
    [rates[0], -rates[1], -rates[2]]
}

/// The vehicle's state as the ground station sees it: the failsafe mode and what it means.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct VehicleStatus {
    /// The failsafe mode's code (sent as `custom_mode`).
    pub mode: u8,
    /// Motors enabled (`MAV_MODE_FLAG_SAFETY_ARMED`).
    pub armed: bool,
    /// In the air.
    pub airborne: bool,
    /// A failsafe reaction is in force (`MAV_STATE_CRITICAL`).
    pub failsafe: bool,
}

/// `HEARTBEAT` of a quadrotor with a generic autopilot and the failsafe mode as custom mode.
pub fn heartbeat(status: &VehicleStatus) -> MavMessage {
    let mut base_mode = MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED;
    if status.armed {
        base_mode |= MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED;
    }
    let system_status = if status.failsafe {
        MavState::MAV_STATE_CRITICAL
    } else if status.airborne {
        MavState::MAV_STATE_ACTIVE
    } else {
        MavState::MAV_STATE_STANDBY
    };
    MavMessage::HEARTBEAT(HEARTBEAT_DATA {
        custom_mode: u32::from(status.mode),
        mavtype: MavType::MAV_TYPE_QUADROTOR,
        autopilot: MavAutopilot::MAV_AUTOPILOT_GENERIC,
        base_mode,
        system_status,
        mavlink_version: 3,
    })
}

/// Which parts of the vehicle work, for `SYS_STATUS`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Health {
    /// The estimator is calibrated and the attitude valid.
    pub attitude: bool,
    /// Position fixes arrive.
    pub position: bool,
    /// The control task's commands arrive.
    pub control: bool,
    /// The motors are enabled.
    pub motors: bool,
}

fn saturate_u16(n: u64) -> u16 {
    u16::try_from(n).unwrap_or(u16::MAX)
}

/// `SYS_STATUS`: sensors and controllers present, enabled and healthy; no battery monitor
/// (`voltage_battery` = `UINT16_MAX`, current and remaining −1); the ground link's drops:
/// `errors_comm` all of them, `errors_count1` unsigned, `errors_count2` bad signature,
/// `errors_count3` replayed or stale, `errors_count4` any other; `drop_rate_comm` the share
/// dropped \[0.01 %\].
pub fn sys_status(health: &Health, counters: &DropCounters) -> MavMessage {
    type S = MavSysStatusSensor;
    let present = S::MAV_SYS_STATUS_SENSOR_3D_GYRO
        | S::MAV_SYS_STATUS_SENSOR_3D_ACCEL
        | S::MAV_SYS_STATUS_SENSOR_VISION_POSITION
        | S::MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL
        | S::MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
        | S::MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL
        | S::MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
        | S::MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS;
    let mut healthy = S::empty();
    if health.attitude {
        healthy |= S::MAV_SYS_STATUS_SENSOR_3D_GYRO | S::MAV_SYS_STATUS_SENSOR_3D_ACCEL;
    }
    if health.position {
        healthy |= S::MAV_SYS_STATUS_SENSOR_VISION_POSITION;
    }
    if health.control {
        healthy |= S::MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL
            | S::MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
            | S::MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL
            | S::MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL;
    }
    let mut enabled = present;
    if health.motors {
        healthy |= S::MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS;
    } else {
        enabled.remove(S::MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS);
    }
    let dropped = counters.dropped();
    // Frames refused by the typed layer are in both `accepted` and `dropped`.
    let seen = dropped + counters.accepted - counters.invalid_value.min(counters.accepted);
    let drop_rate = (dropped * 10_000).checked_div(seen).map_or(0, saturate_u16);
    let other =
        dropped - counters.unsigned - counters.bad_signature - counters.replayed - counters.stale;
    MavMessage::SYS_STATUS(SYS_STATUS_DATA {
        onboard_control_sensors_present: present,
        onboard_control_sensors_enabled: enabled,
        onboard_control_sensors_health: healthy,
        load: 0,
        voltage_battery: u16::MAX,
        current_battery: -1,
        drop_rate_comm: drop_rate,
        errors_comm: saturate_u16(dropped),
        errors_count1: saturate_u16(counters.unsigned),
        errors_count2: saturate_u16(counters.bad_signature),
        errors_count3: saturate_u16(counters.replayed + counters.stale),
        errors_count4: saturate_u16(other),
        battery_remaining: -1,
        // Explicitly empty: the generated Default of a bitflags field is its first flag.
        onboard_control_sensors_present_extended: MavSysStatusSensorExtended::empty(),
        onboard_control_sensors_enabled_extended: MavSysStatusSensorExtended::empty(),
        onboard_control_sensors_health_extended: MavSysStatusSensorExtended::empty(),
    })
}

fn f32s<const N: usize>(v: [f64; N]) -> [f32; N] {
    // Telemetry only: a value beyond f32 (never a real one) saturates rather than failing.
    v.map(|x| x as f32)
}

/// `ATTITUDE` from world/FLU Euler angles and body rates.
pub fn attitude(
    time_boot_ms: u32,
    euler: [f64; 3],
    rates: [f64; 3],
    convention: WorldConvention,
) -> MavMessage {
    let [roll, pitch, yaw] = f32s(euler_to_ned(euler, convention));
    let [p, q, r] = f32s(rates_to_frd(rates));
    MavMessage::ATTITUDE(ATTITUDE_DATA {
        time_boot_ms,
        roll,
        pitch,
        yaw,
        rollspeed: p,
        pitchspeed: q,
        yawspeed: r,
    })
}

/// `ATTITUDE_QUATERNION` from world/FLU Euler angles and body rates.
pub fn attitude_quaternion(
    time_boot_ms: u32,
    euler: [f64; 3],
    rates: [f64; 3],
    convention: WorldConvention,
) -> MavMessage {
    let q = quat_from_euler_zyx(euler[0], euler[1], euler[2]);
    let [q1, q2, q3, q4] = f32s(convention.attitude_to_ned(q));
    let [p, qr, r] = f32s(rates_to_frd(rates));
    MavMessage::ATTITUDE_QUATERNION(ATTITUDE_QUATERNION_DATA {
        time_boot_ms,
        q1,
        q2,
        q3,
        q4,
        rollspeed: p,
        pitchspeed: qr,
        yawspeed: r,
        ..Default::default()
    })
}

/// `LOCAL_POSITION_NED` from a world position and velocity.
pub fn local_position(
    time_boot_ms: u32,
    position: [f64; 3],
    velocity: [f64; 3],
    convention: WorldConvention,
) -> MavMessage {
    let [x, y, z] = f32s(convention.position_to_ned(position));
    let [vx, vy, vz] = f32s(convention.position_to_ned(velocity));
    MavMessage::LOCAL_POSITION_NED(LOCAL_POSITION_NED_DATA {
        time_boot_ms,
        x,
        y,
        z,
        vx,
        vy,
        vz,
    })
}

/// `POSITION_TARGET_LOCAL_NED`: the position reference and heading the controller flies
/// (velocity, acceleration and yaw rate marked ignored).
pub fn position_target(
    time_boot_ms: u32,
    position: [f64; 3],
    yaw: f64,
    convention: WorldConvention,
) -> MavMessage {
    let [x, y, z] = f32s(convention.position_to_ned(position));
    MavMessage::POSITION_TARGET_LOCAL_NED(POSITION_TARGET_LOCAL_NED_DATA {
        time_boot_ms,
        x,
        y,
        z,
        yaw: yaw_to_ned(yaw, convention) as f32,
        type_mask: position_only(true),
        coordinate_frame: MavFrame::MAV_FRAME_LOCAL_NED,
        ..Default::default()
    })
}

/// The type mask of a position target: velocity, acceleration and yaw rate ignored, and the
/// yaw too unless `with_yaw`.
fn position_only(with_yaw: bool) -> PositionTargetTypemask {
    type M = PositionTargetTypemask;
    let mut mask = M::POSITION_TARGET_TYPEMASK_VX_IGNORE
        | M::POSITION_TARGET_TYPEMASK_VY_IGNORE
        | M::POSITION_TARGET_TYPEMASK_VZ_IGNORE
        | M::POSITION_TARGET_TYPEMASK_AX_IGNORE
        | M::POSITION_TARGET_TYPEMASK_AY_IGNORE
        | M::POSITION_TARGET_TYPEMASK_AZ_IGNORE
        | M::POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE;
    if !with_yaw {
        mask |= M::POSITION_TARGET_TYPEMASK_YAW_IGNORE;
    }
    mask
}

/// `SET_POSITION_TARGET_LOCAL_NED` of a station: fly system `target_system` (0: all) to the
/// world `position`, at heading `yaw` if given (the inverse of [`request`]'s parsing).
pub fn set_position_target(
    target_system: u8,
    position: [f64; 3],
    yaw: Option<f64>,
    convention: WorldConvention,
) -> MavMessage {
    let [x, y, z] = f32s(convention.position_to_ned(position));
    MavMessage::SET_POSITION_TARGET_LOCAL_NED(SET_POSITION_TARGET_LOCAL_NED_DATA {
        x,
        y,
        z,
        yaw: yaw.map_or(0.0, |y| yaw_to_ned(y, convention) as f32),
        type_mask: position_only(yaw.is_some()),
        target_system,
        target_component: 1,
        coordinate_frame: MavFrame::MAV_FRAME_LOCAL_NED,
        ..Default::default()
    })
}

/// `ATTITUDE_TARGET`: the attitude reference (world/FLU Euler) and the collective thrust as a
/// fraction of the maximum, body rates ignored.
pub fn attitude_target(
    time_boot_ms: u32,
    euler: [f64; 3],
    thrust_fraction: f64,
    convention: WorldConvention,
) -> MavMessage {
    type M = AttitudeTargetTypemask;
    let q = quat_from_euler_zyx(euler[0], euler[1], euler[2]);
    MavMessage::ATTITUDE_TARGET(ATTITUDE_TARGET_DATA {
        time_boot_ms,
        q: f32s(convention.attitude_to_ned(q)),
        thrust: thrust_fraction.clamp(0.0, 1.0) as f32,
        type_mask: M::ATTITUDE_TARGET_TYPEMASK_BODY_ROLL_RATE_IGNORE
            | M::ATTITUDE_TARGET_TYPEMASK_BODY_PITCH_RATE_IGNORE
            | M::ATTITUDE_TARGET_TYPEMASK_BODY_YAW_RATE_IGNORE,
        ..Default::default()
    })
}

/// The pulse width of a PWM command in percent: 1000 µs at 0 %, 2000 µs at 100 %.
pub fn pulse_us(percent: f64) -> u16 {
    if percent.is_finite() {
        (1000.0 + 10.0 * percent.clamp(0.0, 100.0)).round() as u16
    } else {
        1000
    }
}

/// `SERVO_OUTPUT_RAW` of the four ESCs (port 0) from their PWM in percent.
pub fn servo_output(time_usec: u32, pwm_percent: [f64; 4]) -> MavMessage {
    let [servo1_raw, servo2_raw, servo3_raw, servo4_raw] = pwm_percent.map(pulse_us);
    MavMessage::SERVO_OUTPUT_RAW(SERVO_OUTPUT_RAW_DATA {
        time_usec,
        servo1_raw,
        servo2_raw,
        servo3_raw,
        servo4_raw,
        port: 0,
        ..Default::default()
    })
}

/// `STATUSTEXT` of `text`: one message when it fits in 50 bytes (id 0), else chunks of at most
/// 50 bytes cut on character boundaries, numbered by `chunk_seq` under the non-zero `id`, the
/// last one shorter than 50 bytes (an empty one follows a last chunk of exactly 50), as
/// MAVLink 2 reassembles them.
pub fn statustext(severity: MavSeverity, text: &str, id: u16) -> impl Iterator<Item = MavMessage> {
    let one = text.len() <= STATUSTEXT_LEN;
    // A chunk shorter than 50 bytes ends the text: a long text is cut in ASCII (anything else
    // as '?'), so every chunk but the last is exactly 50 bytes.
    let text: String = if one {
        text.to_owned()
    } else {
        text.chars()
            .map(|c| if c.is_ascii() { c } else { '?' })
            .collect()
    };
    let id = if one { 0 } else { id.max(1) };
    let mut rest = Some(0usize);
    let mut seq = 0u8;
    core::iter::from_fn(move || {
        let t = &text[rest?..];
        let mut end = t.len().min(STATUSTEXT_LEN);
        while !t.is_char_boundary(end) {
            end -= 1;
        }
        let (chunk, tail) = t.split_at(end);
        // The end is a chunk shorter than 50 bytes (its NUL ends the text).
        let consumed = text.len() - tail.len();
        rest = (!one && (chunk.len() == STATUSTEXT_LEN || !tail.is_empty()) && seq < u8::MAX)
            .then_some(consumed);
        let msg = MavMessage::STATUSTEXT(STATUSTEXT_DATA {
            severity,
            text: chunk.into(),
            id,
            chunk_seq: seq,
        });
        seq = seq.wrapping_add(1);
        Some(msg)
    })
}

/// `COMMAND_ACK` of `request` with `result` and the command-specific reason `reason`
/// (`result_param2`: 0 none, 1 not allowed in this mode, 2 not ready).
pub fn command_ack(request: &CommandRequest, result: MavResult, reason: i32) -> MavMessage {
    MavMessage::COMMAND_ACK(COMMAND_ACK_DATA {
        command: request.id,
        result,
        progress: 0,
        result_param2: reason,
        target_system: request.from.0,
        target_component: request.from.1,
    })
}

/// `PARAM_VALUE` of parameter `index` of `count` (all sent as `MAV_PARAM_TYPE_REAL32`).
pub fn param_value(name: &str, value: f64, index: u16, count: u16) -> MavMessage {
    MavMessage::PARAM_VALUE(PARAM_VALUE_DATA {
        param_value: value as f32,
        param_count: count,
        param_index: index,
        param_id: name_field(name).into(),
        param_type: MavParamType::MAV_PARAM_TYPE_REAL32,
    })
}

/// `PARAM_ERROR` for a request about `name` (index −1 when unknown) from `to`.
pub fn param_error(
    name: &str,
    index: Option<u16>,
    error: MavParamError,
    to: (u8, u8),
) -> MavMessage {
    MavMessage::PARAM_ERROR(PARAM_ERROR_DATA {
        param_index: index.map_or(-1, |i| i16::try_from(i).unwrap_or(i16::MAX)),
        target_system: to.0,
        target_component: to.1,
        param_id: name_field(name).into(),
        error,
    })
}

fn name_field(name: &str) -> [u8; PARAM_ID_LEN] {
    let mut field = [0u8; PARAM_ID_LEN];
    for (dst, src) in field.iter_mut().zip(name.bytes()) {
        *dst = src;
    }
    field
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::dialect::{COMMAND_LONG_DATA, PARAM_SET_DATA};

    const NWU: WorldConvention = WorldConvention::Nwu;

    #[test]
    fn world_motion_is_reported_as_the_matching_ned_motion() {
        // +x, +y, +z in the project's north-west-up world: north, west (−east), up (−down).
        let MavMessage::LOCAL_POSITION_NED(d) =
            local_position(5, [1.0, 2.0, 3.0], [0.5, 0.25, 1.5], NWU)
        else {
            panic!("not LOCAL_POSITION_NED");
        };
        assert_eq!((d.x, d.y, d.z), (1.0, -2.0, -3.0));
        assert_eq!((d.vx, d.vy, d.vz), (0.5, -0.25, -1.5));
        // ENU (ROS): +x east, +y north, +z up.
        let MavMessage::LOCAL_POSITION_NED(e) =
            local_position(5, [1.0, 2.0, 3.0], [0.5, 0.25, 1.5], WorldConvention::Enu)
        else {
            panic!("not LOCAL_POSITION_NED");
        };
        assert_eq!((e.x, e.y, e.z), (2.0, 1.0, -3.0));
        assert_eq!((e.vx, e.vy, e.vz), (0.25, 0.5, -1.5));
    }

    #[test]
    fn attitude_in_ned_keeps_roll_and_flips_pitch_and_yaw() {
        let MavMessage::ATTITUDE(a) = attitude(0, [0.1, 0.2, 0.5], [0.01, 0.02, 0.03], NWU) else {
            panic!("not ATTITUDE");
        };
        for (got, want) in [(a.roll, 0.1), (a.pitch, -0.2), (a.yaw, -0.5)] {
            assert!((f64::from(got) - want).abs() < 1e-6, "{got} vs {want}");
        }
        assert_eq!(
            (a.rollspeed, a.pitchspeed, a.yawspeed),
            (0.01, -0.02, -0.03)
        );
        // The quaternion message is the same attitude.
        let MavMessage::ATTITUDE_QUATERNION(q) =
            attitude_quaternion(0, [0.1, 0.2, 0.5], [0.0; 3], NWU)
        else {
            panic!("not ATTITUDE_QUATERNION");
        };
        let e = euler_zyx_from_quat([q.q1, q.q2, q.q3, q.q4].map(f64::from));
        assert!(
            (e[0] - 0.1).abs() < 1e-6 && (e[1] + 0.2).abs() < 1e-6 && (e[2] + 0.5).abs() < 1e-6
        );
    }

    #[test]
    fn a_ned_target_becomes_a_world_target() {
        let msg = MavMessage::SET_POSITION_TARGET_LOCAL_NED(SET_POSITION_TARGET_LOCAL_NED_DATA {
            x: 1.0,
            y: 2.0,
            z: -1.5,
            yaw: 0.3,
            type_mask: PositionTargetTypemask::empty(),
            target_system: 2,
            coordinate_frame: MavFrame::MAV_FRAME_LOCAL_NED,
            ..Default::default()
        });
        let got = request(&msg, 2, (255, 190), NWU);
        let Ok(Some(GroundRequest::Target(t))) = got else {
            panic!("not a target: {got:?}");
        };
        assert_eq!(t.position, [1.0, -2.0, 1.5]);
        assert!((t.yaw.unwrap() + 0.3).abs() < 1e-6);
        // For another vehicle: not ours.
        assert_eq!(request(&msg, 3, (255, 190), NWU), Ok(None));
        // Velocity-only targets and other frames are refused with a reason.
        let MavMessage::SET_POSITION_TARGET_LOCAL_NED(mut d) = msg.clone() else {
            unreachable!()
        };
        d.type_mask = PositionTargetTypemask::POSITION_TARGET_TYPEMASK_Z_IGNORE;
        assert_eq!(
            request(
                &MavMessage::SET_POSITION_TARGET_LOCAL_NED(d.clone()),
                2,
                (255, 0),
                NWU
            ),
            Err(RequestError::PositionIgnored)
        );
        d.type_mask = PositionTargetTypemask::empty();
        d.x = f32::NAN;
        assert_eq!(
            request(
                &MavMessage::SET_POSITION_TARGET_LOCAL_NED(d.clone()),
                2,
                (255, 0),
                NWU
            ),
            Err(RequestError::NonFinite("position target"))
        );
        d.x = 0.0;
        d.coordinate_frame = MavFrame::MAV_FRAME_BODY_FRD;
        assert_eq!(
            request(
                &MavMessage::SET_POSITION_TARGET_LOCAL_NED(d),
                2,
                (255, 0),
                NWU
            ),
            Err(RequestError::UnsupportedFrame)
        );
    }

    #[test]
    fn a_station_target_parses_back_to_itself() {
        for yaw in [None, Some(0.7)] {
            let msg = set_position_target(3, [1.0, -2.0, 1.5], yaw, NWU);
            let Ok(Some(GroundRequest::Target(t))) = request(&msg, 3, (255, 190), NWU) else {
                panic!("{msg:?}");
            };
            assert_eq!(t.position, [1.0, -2.0, 1.5]);
            assert_eq!(
                t.yaw.map(|y| (y * 1e6).round()),
                yaw.map(|y| (y * 1e6).round())
            );
        }
    }

    fn command(command: MavCmd, param1: f32, param2: f32, target: u8) -> MavMessage {
        MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
            param1,
            param2,
            command,
            target_system: target,
            target_component: 1,
            ..Default::default()
        })
    }

    #[test]
    fn commands_map_to_vehicle_commands_for_this_system_or_all() {
        let cases = [
            (
                MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
                1.0,
                0.0,
                VehicleCommand::Arm,
            ),
            (
                MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
                0.0,
                0.0,
                VehicleCommand::Disarm,
            ),
            (
                MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
                0.0,
                FORCE_DISARM_MAGIC,
                VehicleCommand::Kill,
            ),
            (
                MavCmd::MAV_CMD_DO_FLIGHTTERMINATION,
                1.0,
                0.0,
                VehicleCommand::Kill,
            ),
            (
                MavCmd::MAV_CMD_NAV_TAKEOFF,
                0.0,
                0.0,
                VehicleCommand::TakeOff,
            ),
            (MavCmd::MAV_CMD_NAV_LAND, 0.0, 0.0, VehicleCommand::Land),
            (
                MavCmd::MAV_CMD_PREFLIGHT_STORAGE,
                1.0,
                0.0,
                VehicleCommand::StoreParameters,
            ),
            (
                MavCmd::MAV_CMD_PREFLIGHT_STORAGE,
                0.0,
                0.0,
                VehicleCommand::Unsupported,
            ),
            (
                MavCmd::MAV_CMD_DO_SET_HOME,
                0.0,
                0.0,
                VehicleCommand::Unsupported,
            ),
            (
                MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL,
                32.0,
                100_000.0,
                VehicleCommand::SetMessageInterval {
                    id: 32,
                    interval_us: 100_000,
                },
            ),
        ];
        // Message intervals with an id that is no message id are unsupported (not HEARTBEAT).
        for (p1, p2) in [(-1.0, -1.0), (0.5, 1000.0), (f32::NAN, 0.0), (30.0, -2.0)] {
            let Ok(Some(GroundRequest::Command(c))) = request(
                &command(MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL, p1, p2, 4),
                4,
                (255, 0),
                NWU,
            ) else {
                panic!("{p1} {p2}");
            };
            assert_eq!(c.command, VehicleCommand::Unsupported, "{p1} {p2}");
        }
        for (cmd, p1, p2, want) in cases {
            for target in [0, 4] {
                let Ok(Some(GroundRequest::Command(c))) =
                    request(&command(cmd, p1, p2, target), 4, (255, 190), NWU)
                else {
                    panic!("{cmd:?} to {target}");
                };
                assert_eq!(c.command, want, "{cmd:?} {p1} {p2}");
                assert_eq!(c.from, (255, 190));
            }
            assert_eq!(
                request(&command(cmd, p1, p2, 5), 4, (255, 190), NWU),
                Ok(None)
            );
        }
    }

    #[test]
    fn param_set_reads_its_id() {
        let msg = MavMessage::PARAM_SET(PARAM_SET_DATA {
            param_value: 0.5,
            target_system: 1,
            target_component: 1,
            param_id: name_field("MASS").into(),
            param_type: MavParamType::MAV_PARAM_TYPE_REAL32,
        });
        assert_eq!(
            request(&msg, 1, (255, 0), NWU),
            Ok(Some(GroundRequest::ParamSet {
                name: "MASS".into(),
                value: 0.5
            }))
        );
        // A 16-character id has no terminator.
        let MavMessage::PARAM_VALUE(v) = param_value("ABCDEFGHIJKLMNOP", 1.0, 3, 9) else {
            unreachable!()
        };
        assert_eq!(param_id(&v.param_id[..]).unwrap(), "ABCDEFGHIJKLMNOP");
    }

    #[test]
    fn pulse_widths_and_status_text_are_bounded() {
        assert_eq!(pulse_us(0.0), 1000);
        assert_eq!(pulse_us(55.0), 1550);
        assert_eq!(pulse_us(150.0), 2000);
        assert_eq!(pulse_us(f64::NAN), 1000);
        let texts = |text: &str| -> Vec<(String, u16, u8)> {
            statustext(MavSeverity::MAV_SEVERITY_INFO, text, 7)
                .map(|m| match m {
                    MavMessage::STATUSTEXT(s) => {
                        (s.text.to_str().unwrap().to_owned(), s.id, s.chunk_seq)
                    }
                    _ => unreachable!(),
                })
                .collect()
        };
        assert_eq!(texts("short"), vec![("short".to_owned(), 0, 0)]);
        // A long text in chunks of exactly 50 bytes but the last (a shorter chunk ends it),
        // non-ASCII as '?' so no character is split.
        let long = format!("{}{}", "é".repeat(40), "x".repeat(40));
        let chunks = texts(&long);
        assert_eq!(chunks.len(), 2);
        assert_eq!((chunks[0].0.len(), chunks[0].1, chunks[0].2), (50, 7, 0));
        assert_eq!((chunks[1].0.len(), chunks[1].1, chunks[1].2), (30, 7, 1));
        assert_eq!(
            format!("{}{}", chunks[0].0, chunks[1].0),
            format!("{}{}", "?".repeat(40), "x".repeat(40))
        );
        // A short text keeps its characters.
        assert_eq!(texts("é").len(), 1);
        // Exactly 100 bytes: an empty chunk says where it ends.
        let chunks = texts(&"a".repeat(100));
        assert_eq!(
            chunks.iter().map(|c| c.0.len()).collect::<Vec<_>>(),
            vec![50, 50, 0]
        );
    }

    #[test]
    fn sys_status_counts_the_drops_by_kind() {
        let counters = DropCounters {
            accepted: 90,
            unsigned: 4,
            bad_signature: 3,
            replayed: 2,
            stale: 1,
            bad_crc: 5,
            ..Default::default()
        };
        let MavMessage::SYS_STATUS(s) = sys_status(&Health::default(), &counters) else {
            unreachable!()
        };
        assert_eq!(s.errors_comm, 15);
        assert_eq!(
            (
                s.errors_count1,
                s.errors_count2,
                s.errors_count3,
                s.errors_count4
            ),
            (4, 3, 3, 5)
        );
        assert_eq!(s.drop_rate_comm, 1428); // 15 / 105 in 0.01 %
    }
}
