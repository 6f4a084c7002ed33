//! The vehicle's tunable parameters as the MAVLink PARAM protocol sees them: every number of
//! the physical parameters (`config/params.toml`, [`model::Params`]) and of the controller
//! profile (`config/controller_<name>.toml`, [`CascadeConfig`]) under a MAVLink id of at most 16
//! characters, in a fixed order (the PARAM index).
//!
//! Ids: a physical key upper-cased (`MASS`, `INERTIA_XX`; `motor_time_constant` is `MOTOR_TAU`);
//! a controller key with its section's prefix (`POS_`, `ATT_`, `ALT_`, `MPC_` for the top
//! level), array entries numbered (`POS_Q0` … `POS_Q5`), long keys abbreviated
//! ([`ABBREVIATIONS`]). Booleans are 0 or 1, integers must be whole. The controller's
//! `rate_hz` is not a parameter: the scenario (or the vehicle file) fixes the loop rate.
//!
//! A set is validated exactly as at load time: the changed file text goes through the same
//! parser and `validate()` as [`model::Params::from_toml_str`] and
//! [`crate::config::parse_profile`]; a refused value leaves the table as it was.

use std::path::{Path, PathBuf};

use fmpc::cascade::CascadeConfig;
use toml::Value;

/// TOML keys whose MAVLink id is not their upper-cased name (ids are at most 16 characters).
pub const ABBREVIATIONS: [(&str, &str); 9] = [
    ("motor_time_constant", "MOTOR_TAU"),
    ("max_newton_steps", "KMAX"),
    ("tolerance", "TOL"),
    ("integrator_gain", "KI"),
    ("integrator_limit", "KI_MAX"),
    ("torque_share_roll_pitch", "TRQ_SHARE"),
    ("tilt_compensation", "TILT_COMP"),
    ("feedforward", "FF"),
    ("max_tilt_deg", "MAX_TILT"),
];

/// Controller keys that are not parameters.
const NOT_PARAMETERS: [&str; 1] = ["rate_hz"];

/// Whether the tasks apply a parameter set in `mode`: on the ground with the motors off, where
/// a rebuilt controller and a restarted observer cannot disturb a flight (the same rule for the
/// control and the sensor task, so they never fly different values).
pub fn applies_in(mode: crate::failsafe::Mode) -> bool {
    matches!(
        mode,
        crate::failsafe::Mode::Disarmed | crate::failsafe::Mode::Landed
    )
}

/// Why a parameter was not set.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ParameterError {
    /// No parameter has this id.
    #[error("no parameter `{0}`")]
    Unknown(String),
    /// The value is not finite.
    #[error("{name}: {value} is not a finite number")]
    NonFinite {
        /// The id.
        name: String,
        /// The value.
        value: f64,
    },
    /// An integer or boolean parameter given a fraction (or a boolean not 0 or 1).
    #[error("{name}: {value} is not a valid {kind}")]
    WrongKind {
        /// The id.
        name: String,
        /// The value.
        value: f64,
        /// "integer" or "boolean (0 or 1)".
        kind: &'static str,
    },
    /// The files' own validation refused it (the message names the field and the bound).
    #[error("{name} = {value} refused: {reason}")]
    Invalid {
        /// The id.
        name: String,
        /// The value.
        value: f64,
        /// What load-time validation said.
        reason: String,
    },
    /// A set of values for another table (a different length).
    #[error("{got} values for a table of {expected} parameters")]
    Mismatch {
        /// This table's length.
        expected: usize,
        /// The values given.
        got: usize,
    },
    /// Writing the files.
    #[error("writing {path}: {reason}")]
    Write {
        /// The file.
        path: PathBuf,
        /// The error.
        reason: String,
    },
}

/// Which file a parameter lives in.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Source {
    Physical,
    Controller,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Kind {
    Float,
    Integer,
    Boolean,
}

/// One parameter: its id, where it lives in its file's TOML, and its type.
#[derive(Debug, Clone, PartialEq)]
struct Entry {
    name: String,
    source: Source,
    /// Table keys from the file's root, and the index in an array.
    path: Vec<String>,
    index: Option<usize>,
    kind: Kind,
}

/// The parameters of one vehicle: the current physical parameters and controller profile,
/// and the table that names their numbers.
#[derive(Debug, Clone)]
pub struct ParameterTable {
    entries: Vec<Entry>,
    physical: Value,
    controller: Value,
    params: model::Params,
    config: CascadeConfig,
}

fn id_of(key: &str) -> String {
    ABBREVIATIONS
        .iter()
        .find(|(k, _)| *k == key)
        .map_or_else(|| key.to_ascii_uppercase(), |(_, id)| (*id).to_owned())
}

fn prefix_of(section: &str) -> String {
    match section {
        "position" => "POS".into(),
        "attitude" => "ATT".into(),
        "altitude" => "ALT".into(),
        other => other
            .chars()
            .take(3)
            .collect::<String>()
            .to_ascii_uppercase(),
    }
}

fn kind_of(v: &Value) -> Option<Kind> {
    match v {
        Value::Float(_) => Some(Kind::Float),
        Value::Integer(_) => Some(Kind::Integer),
        Value::Boolean(_) => Some(Kind::Boolean),
        _ => None,
    }
}

/// Every number under `table` (`path` from the root) as entries.
fn collect(
    table: &toml::Table,
    source: Source,
    path: &[String],
    prefix: &str,
    out: &mut Vec<Entry>,
) {
    for (key, value) in table {
        if source == Source::Controller && path.is_empty() && NOT_PARAMETERS.contains(&key.as_str())
        {
            continue;
        }
        let mut here = path.to_vec();
        here.push(key.clone());
        let id = format!("{prefix}{}", id_of(key));
        match value {
            Value::Table(t) => collect(t, source, &here, &format!("{}_", prefix_of(key)), out),
            Value::Array(items) => {
                for (i, item) in items.iter().enumerate() {
                    if let Some(kind) = kind_of(item) {
                        out.push(Entry {
                            name: format!("{id}{i}"),
                            source,
                            path: here.clone(),
                            index: Some(i),
                            kind,
                        });
                    }
                }
            }
            v => {
                if let Some(kind) = kind_of(v) {
                    out.push(Entry {
                        name: id,
                        source,
                        path: here,
                        index: None,
                        kind,
                    });
                }
            }
        }
    }
}

fn leaf<'a>(root: &'a Value, entry: &Entry) -> Option<&'a Value> {
    let mut v = root;
    for key in &entry.path {
        v = v.get(key)?;
    }
    match entry.index {
        Some(i) => v.get(i),
        None => Some(v),
    }
}

fn leaf_mut<'a>(root: &'a mut Value, entry: &Entry) -> Option<&'a mut Value> {
    let mut v = root;
    for key in &entry.path {
        v = v.get_mut(key)?;
    }
    match entry.index {
        Some(i) => v.get_mut(i),
        None => Some(v),
    }
}

/// The TOML value of `value` for `entry`: finite, whole for an integer, 0 or 1 for a boolean.
fn leaf_value(entry: &Entry, value: f64) -> Result<Value, ParameterError> {
    if !value.is_finite() {
        return Err(ParameterError::NonFinite {
            name: entry.name.clone(),
            value,
        });
    }
    Ok(match entry.kind {
        Kind::Float => Value::Float(value),
        Kind::Integer if value.fract() == 0.0 && value.abs() < 1e15 => Value::Integer(value as i64),
        Kind::Boolean if value == 0.0 || value == 1.0 => Value::Boolean(value == 1.0),
        kind => {
            return Err(ParameterError::WrongKind {
                name: entry.name.clone(),
                value,
                kind: if kind == Kind::Integer {
                    "integer"
                } else {
                    "boolean (0 or 1)"
                },
            });
        }
    })
}

fn number(v: &Value) -> f64 {
    match v {
        Value::Float(x) => *x,
        Value::Integer(i) => *i as f64,
        Value::Boolean(b) => f64::from(u8::from(*b)),
        _ => f64::NAN,
    }
}

impl ParameterTable {
    /// The table of `params` and `config`.
    pub fn new(params: model::Params, config: CascadeConfig) -> Self {
        // Both serialise to TOML tables (their files' own format); a failure would be a bug in
        // their serde derives, and leaves that file without parameters rather than panicking.
        let physical = Value::try_from(params).unwrap_or(Value::Table(toml::Table::new()));
        let controller = Value::try_from(config).unwrap_or(Value::Table(toml::Table::new()));
        let mut entries = Vec::new();
        if let Value::Table(t) = &physical {
            collect(t, Source::Physical, &[], "", &mut entries);
        }
        if let Value::Table(t) = &controller {
            collect(t, Source::Controller, &[], "MPC_", &mut entries);
        }
        Self {
            entries,
            physical,
            controller,
            params,
            config,
        }
    }

    /// Number of parameters.
    pub fn len(&self) -> usize {
        self.entries.len()
    }

    /// Whether there are none.
    pub fn is_empty(&self) -> bool {
        self.entries.is_empty()
    }

    /// The id of parameter `index`.
    pub fn name(&self, index: usize) -> Option<&str> {
        self.entries.get(index).map(|e| e.name.as_str())
    }

    /// The index of parameter `name`.
    pub fn index_of(&self, name: &str) -> Option<usize> {
        self.entries.iter().position(|e| e.name == name)
    }

    /// The value of parameter `index`.
    pub fn value(&self, index: usize) -> Option<f64> {
        let entry = self.entries.get(index)?;
        let root = match entry.source {
            Source::Physical => &self.physical,
            Source::Controller => &self.controller,
        };
        leaf(root, entry).map(number)
    }

    /// The physical parameters now.
    pub fn params(&self) -> &model::Params {
        &self.params
    }

    /// The controller profile now.
    pub fn config(&self) -> &CascadeConfig {
        &self.config
    }

    /// Sets `name` to `value`, validated as at load time. Returns the index set; on an error
    /// nothing changed.
    pub fn set(&mut self, name: &str, value: f64) -> Result<usize, ParameterError> {
        let index = self
            .index_of(name)
            .ok_or_else(|| ParameterError::Unknown(name.to_owned()))?;
        self.apply(&[(index, value)])?;
        Ok(index)
    }

    /// Sets every parameter to `values` (by index) at once, validated together as at load
    /// time: a set of values that is only valid as a whole (a higher `PWM_MAX` with a heavier
    /// `MASS`) is accepted, whatever the order. Returns whether anything changed; on an error
    /// nothing changed.
    pub fn set_all(&mut self, values: &[f64]) -> Result<bool, ParameterError> {
        if values.len() != self.len() {
            return Err(ParameterError::Mismatch {
                expected: self.len(),
                got: values.len(),
            });
        }
        let changes: Vec<(usize, f64)> = values
            .iter()
            .enumerate()
            .filter(|(i, v)| self.value(*i) != Some(**v))
            .map(|(i, v)| (i, *v))
            .collect();
        if changes.is_empty() {
            return Ok(false);
        }
        self.apply(&changes)?;
        Ok(true)
    }

    /// Writes `changes` (index, value) into copies of both files, validates each changed file
    /// once, and keeps them only if all pass.
    fn apply(&mut self, changes: &[(usize, f64)]) -> Result<(), ParameterError> {
        let mut physical = self.physical.clone();
        let mut controller = self.controller.clone();
        let (mut physical_changed, mut controller_changed) = (false, false);
        for &(index, value) in changes {
            let entry = &self.entries[index];
            let new_leaf = leaf_value(entry, value)?;
            let root = match entry.source {
                Source::Physical => {
                    physical_changed = true;
                    &mut physical
                }
                Source::Controller => {
                    controller_changed = true;
                    &mut controller
                }
            };
            if let Some(v) = leaf_mut(root, entry) {
                *v = new_leaf;
            }
        }
        // Errors name the (first) parameter set and the value.
        let (first, value) = changes[0];
        let invalid = |reason: String| ParameterError::Invalid {
            name: self.entries[first].name.clone(),
            value,
            reason,
        };
        let params = if physical_changed {
            let text = toml::to_string(&physical).map_err(|e| invalid(e.to_string()))?;
            model::Params::from_toml_str(&text).map_err(|e| invalid(e.to_string()))?
        } else {
            self.params
        };
        let config = if controller_changed {
            let text = toml::to_string(&controller).map_err(|e| invalid(e.to_string()))?;
            crate::config::parse_profile(&text, Path::new("(parameter set)")).map_err(
                |e| match e {
                    crate::config::ConfigError::Invalid { source, .. } => {
                        invalid(source.to_string())
                    }
                    other => invalid(other.to_string()),
                },
            )?
        } else {
            self.config
        };
        (self.physical, self.controller) = (physical, controller);
        (self.params, self.config) = (params, config);
        Ok(())
    }

    /// Writes the physical parameters and the controller profile as TOML files that load as
    /// `config/params.toml` and a controller profile do.
    pub fn save(&self, physical: &Path, controller: &Path) -> Result<(), ParameterError> {
        for (path, value, what) in [
            (physical, &self.physical, "physical parameters"),
            (controller, &self.controller, "controller profile"),
        ] {
            let write_error = |reason: String| ParameterError::Write {
                path: path.to_path_buf(),
                reason,
            };
            let body = toml::to_string_pretty(value).map_err(|e| write_error(e.to_string()))?;
            let text = format!(
                "# The vehicle's {what}, written by the ground link (MAV_CMD_PREFLIGHT_STORAGE).\n{body}"
            );
            if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
                std::fs::create_dir_all(dir).map_err(|e| write_error(e.to_string()))?;
            }
            std::fs::write(path, text).map_err(|e| write_error(e.to_string()))?;
        }
        Ok(())
    }
}

/// A value as it arrives over MAVLink (f32) as the f64 it was meant to be: the shortest
/// decimal that round-trips the f32 (0.4234f32 is 0.4234, not 0.42339998483657837).
pub fn from_wire(value: f32) -> f64 {
    if value.is_finite() {
        value.to_string().parse().unwrap_or(f64::from(value))
    } else {
        f64::from(value)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn table() -> ParameterTable {
        let params = model::Params::default();
        let (config, _) = crate::config::load_profile("flight").expect("the flight profile");
        ParameterTable::new(params, config)
    }

    #[test]
    fn ids_are_unique_mavlink_ids_and_cover_both_files() {
        let t = table();
        let mut names: Vec<&str> = (0..t.len()).filter_map(|i| t.name(i)).collect();
        for n in &names {
            assert!(n.len() <= 16, "{n} is longer than MAVLink's 16 characters");
            assert!(n.is_ascii(), "{n}");
        }
        for expected in [
            "MASS",
            "MOTOR_TAU",
            "INERTIA_XX",
            "POS_Q0",
            "POS_Q5",
            "POS_R1",
        ] {
            assert!(
                names.contains(&expected),
                "{expected} missing from {names:?}"
            );
        }
        for expected in [
            "ATT_R2",
            "ALT_Q1",
            "POS_KMAX",
            "MPC_MAX_TILT",
            "MPC_KI",
            "MPC_FF",
        ] {
            assert!(
                names.contains(&expected),
                "{expected} missing from {names:?}"
            );
        }
        assert!(!names.contains(&"MPC_RATE_HZ"));
        let n = names.len();
        names.sort_unstable();
        names.dedup();
        assert_eq!(names.len(), n, "duplicate ids");
        assert_eq!(t.value(t.index_of("MASS").unwrap()), Some(t.params().mass));
    }

    #[test]
    fn a_valid_set_changes_the_value_and_the_typed_config() {
        let mut t = table();
        let i = t.set("MPC_MAX_TILT", 12.0).unwrap();
        assert_eq!(t.value(i), Some(12.0));
        assert_eq!(t.config().max_tilt_deg, 12.0);
        t.set("MASS", 0.5).unwrap();
        assert_eq!(t.params().mass, 0.5);
        t.set("POS_KMAX", 8.0).unwrap();
        assert_eq!(t.config().position.max_newton_steps, 8);
        t.set("MPC_FF", 0.0).unwrap();
        assert!(!t.config().feedforward);
    }

    #[test]
    fn invalid_values_are_refused_and_the_old_value_stays() {
        let mut t = table();
        let mass = t.params().mass;
        let q0 = t.value(t.index_of("POS_Q0").unwrap()).unwrap();
        for (name, value) in [
            ("MASS", -1.0),
            ("MASS", f64::NAN),
            ("POS_Q0", f64::NAN),
            ("POS_Q0", -5.0),
            ("POS_KMAX", 2.5),
            ("MPC_FF", 0.5),
        ] {
            let e = t.set(name, value).unwrap_err();
            assert!(e.to_string().contains(name), "{e}");
        }
        // The positive range reads as such (not its 2.2e-308 lower bound in full).
        let e = t.set("MASS", -1.0).unwrap_err().to_string();
        assert!(e.contains("(0, 100]") && e.len() < 80, "{e}");
        assert!(matches!(
            t.set("NO_SUCH", 1.0),
            Err(ParameterError::Unknown(_))
        ));
        assert_eq!(t.params().mass, mass);
        assert_eq!(t.value(t.index_of("POS_Q0").unwrap()), Some(q0));
    }

    #[test]
    fn a_set_valid_only_as_a_whole_is_applied_at_once() {
        let mut ground = table();
        ground.set("PWM_MAX", 80.0).unwrap();
        let mut vehicle = ground.clone();
        // A mass that needs more than 80 % PWM to hover, less than 100 %.
        let hovers = |mass: f64, pwm_max: f64| {
            let mut p = *ground.params();
            (p.mass, p.pwm_max) = (mass, pwm_max);
            p.validate().is_ok()
        };
        let heavy = (1..200)
            .map(|k| 0.4234 + 0.01 * f64::from(k))
            .find(|m| !hovers(*m, 80.0) && hovers(*m, 100.0))
            .expect("a mass between the two limits");
        // The ground table takes PWM_MAX = 100, then the heavy MASS…
        ground.set("PWM_MAX", 100.0).unwrap();
        ground.set("MASS", heavy).unwrap();
        let values: Vec<f64> = (0..ground.len())
            .map(|i| ground.value(i).unwrap())
            .collect();
        // …and the vehicle's copy takes both together, although MASS comes first by index and
        // is refused alone.
        assert!(vehicle.clone().set("MASS", heavy).is_err());
        assert_eq!(vehicle.set_all(&values), Ok(true));
        assert_eq!(vehicle.params().mass, heavy);
        assert_eq!(vehicle.set_all(&values), Ok(false));
        assert!(matches!(
            vehicle.set_all(&values[1..]),
            Err(ParameterError::Mismatch { .. })
        ));
        // A refused whole leaves everything as it was.
        let mut bad = values.clone();
        bad[vehicle.index_of("MASS").unwrap()] = -1.0;
        bad[vehicle.index_of("MPC_MAX_TILT").unwrap()] = 15.0;
        assert!(vehicle.set_all(&bad).is_err());
        assert_ne!(vehicle.config().max_tilt_deg, 15.0);
        assert!(vehicle.len() <= 64, "ParameterValues carries at most 64");
    }

    #[test]
    fn saved_files_load_back_with_the_new_values() {
        let mut t = table();
        t.set("MASS", from_wire(0.4321f32)).unwrap();
        t.set("ALT_R0", 0.2).unwrap();
        let dir = std::env::temp_dir().join(format!("params-{}", std::process::id()));
        let (p, c) = (dir.join("params.toml"), dir.join("controller.toml"));
        t.save(&p, &c).unwrap();
        let params = model::Params::from_toml_str(&std::fs::read_to_string(&p).unwrap()).unwrap();
        assert_eq!(params.mass, 0.4321);
        let config =
            crate::config::parse_profile(&std::fs::read_to_string(&c).unwrap(), &c).unwrap();
        assert_eq!(config.altitude.r[0], 0.2);
        let _ = std::fs::remove_dir_all(dir);
    }
}
