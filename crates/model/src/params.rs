//! Physical parameters of one quadcopter (thesis 3.6, Tables 3.9–3.12), validated.
//!
//! Parameter files are TOML with one key per field; every field must be present, unknown keys
//! are refused. Files can be layered: a shared file for the whole fleet, then a file per vehicle
//! type, then one per vehicle, each overriding the keys it names (see [`Params::from_toml_layers`]).

use serde::{Deserialize, Serialize};

/// Physical parameters of a quadcopter. Defaults are those of the thesis (see `SPEC.md`).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Params {
    /// Vehicle mass m \[kg\] (3.6.1).
    pub mass: f64,
    /// Gravitational acceleration g \[m/s²\].
    pub gravity: f64,
    /// Lift constant k: motor speed² → thrust (Table 3.9, 11.1 V).
    pub lift_constant: f64,
    /// Motor constant c_m: PWM percent → motor speed, re-identified from hover (3.82).
    pub motor_constant: f64,
    /// Drag constant b: motor speed² → yaw torque (3.6.3).
    pub drag_constant: f64,
    /// Arm length L, vehicle centre to motor \[m\] (Table 3.10: 0.25 m motor to motor).
    pub arm_length: f64,
    /// Moment of inertia I_xx \[kg m²\] (Table 3.12).
    pub inertia_xx: f64,
    /// Moment of inertia I_yy \[kg m²\] (Table 3.12).
    pub inertia_yy: f64,
    /// Moment of inertia I_zz \[kg m²\] (Table 3.11).
    pub inertia_zz: f64,
    /// Air friction k_d \[N s/m\], (3.3). Not given by the thesis: an assumption.
    pub air_friction: f64,
    /// Lowest PWM command \[%\].
    pub pwm_min: f64,
    /// Highest PWM command \[%\].
    pub pwm_max: f64,
    /// Time constant τ_m of the motors' first-order response to a PWM step \[s\] (ESC, motor
    /// and propeller), 0 for the thesis' instantaneous actuators. Not in the thesis: the
    /// observer's prediction runs on the commanded input through this lag, so that the thrust
    /// it predicts is the one the accelerometer sees (`docs/deviations.md` M-lag). Identify it
    /// from a thrust step on a test stand.
    pub motor_time_constant: f64,
}

impl Default for Params {
    fn default() -> Self {
        Self {
            mass: 0.4234,
            gravity: 9.81,
            lift_constant: 1.0107e-5,
            motor_constant: 31.9513,
            drag_constant: 3.3691e-7,
            arm_length: 0.125,
            inertia_xx: 0.001692037,
            inertia_yy: 0.001463176,
            inertia_zz: 0.0023,
            air_friction: 0.05,
            pwm_min: 0.0,
            pwm_max: 100.0,
            motor_time_constant: 0.0,
        }
    }
}

/// What is wrong with a parameter set. Each variant names the field.
#[derive(Clone, Copy, Debug, PartialEq, thiserror::Error)]
pub enum ParamError {
    /// The value is NaN or infinite.
    #[error("parameter `{field}` is not finite ({value})")]
    NotFinite {
        /// Field name as in the TOML file.
        field: &'static str,
        /// The value found.
        value: f64,
    },
    /// The value lies outside the accepted range.
    #[error("parameter `{field}` = {value} is outside {}", range_text(*.min, *.max))]
    OutOfRange {
        /// Field name as in the TOML file.
        field: &'static str,
        /// The value found.
        value: f64,
        /// Smallest accepted value.
        min: f64,
        /// Largest accepted value.
        max: f64,
    },
    /// The vehicle cannot hover within its PWM range.
    #[error("parameter `{field}`: hover needs {hover_pwm:.1} % PWM, above pwm_max = {pwm_max}")]
    CannotHover {
        /// The field blamed (the mass).
        field: &'static str,
        /// PWM needed to hover.
        hover_pwm: f64,
        /// Highest PWM available.
        pwm_max: f64,
    },
}

/// `(0, max]` for the strictly positive ranges (whose lower bound is the smallest positive
/// normal number, 2.2e-308, unreadable in full), `[min, max]` otherwise.
fn range_text(min: f64, max: f64) -> RangeText {
    RangeText(min, max)
}

struct RangeText(f64, f64);

impl core::fmt::Display for RangeText {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        if self.0 == f64::MIN_POSITIVE {
            write!(f, "(0, {}]", self.1)
        } else {
            write!(f, "[{}, {}]", self.0, self.1)
        }
    }
}

impl Params {
    /// Field names with their accepted ranges. Strictly positive physical constants use the
    /// smallest positive normal number as lower bound.
    fn ranges(&self) -> [(&'static str, f64, f64, f64); 13] {
        let pos = f64::MIN_POSITIVE;
        [
            ("mass", self.mass, pos, 100.0),
            ("gravity", self.gravity, pos, 100.0),
            ("lift_constant", self.lift_constant, pos, 1.0),
            ("motor_constant", self.motor_constant, pos, 1.0e4),
            ("drag_constant", self.drag_constant, pos, 1.0),
            ("arm_length", self.arm_length, pos, 10.0),
            ("inertia_xx", self.inertia_xx, pos, 10.0),
            ("inertia_yy", self.inertia_yy, pos, 10.0),
            ("inertia_zz", self.inertia_zz, pos, 10.0),
            ("air_friction", self.air_friction, 0.0, 100.0),
            ("pwm_min", self.pwm_min, 0.0, 100.0),
            ("pwm_max", self.pwm_max, 0.0, 100.0),
            ("motor_time_constant", self.motor_time_constant, 0.0, 1.0),
        ]
    }

    /// Checks every field: finite, in range, `pwm_min < pwm_max`, and hover reachable.
    pub fn validate(&self) -> Result<(), ParamError> {
        for (field, value, min, max) in self.ranges() {
            if !value.is_finite() {
                return Err(ParamError::NotFinite { field, value });
            }
            if value < min || value > max {
                return Err(ParamError::OutOfRange {
                    field,
                    value,
                    min,
                    max,
                });
            }
        }
        if self.pwm_max <= self.pwm_min {
            return Err(ParamError::OutOfRange {
                field: "pwm_max",
                value: self.pwm_max,
                min: self.pwm_min,
                max: 100.0,
            });
        }
        let hover_pwm = self.hover_pwm();
        if !(hover_pwm < self.pwm_max) {
            return Err(ParamError::CannotHover {
                field: "mass",
                hover_pwm,
                pwm_max: self.pwm_max,
            });
        }
        Ok(())
    }

    /// Every field with its name, in file order.
    pub fn fields(&self) -> [(&'static str, f64); 13] {
        self.ranges().map(|(name, value, _, _)| (name, value))
    }

    /// The field called `name`, for editing by name (parameter protocols, Python); `None` when
    /// there is no such field. Call [`Params::validate`] after editing.
    pub fn field_mut(&mut self, name: &str) -> Option<&mut f64> {
        Some(match name {
            "mass" => &mut self.mass,
            "gravity" => &mut self.gravity,
            "lift_constant" => &mut self.lift_constant,
            "motor_constant" => &mut self.motor_constant,
            "drag_constant" => &mut self.drag_constant,
            "arm_length" => &mut self.arm_length,
            "inertia_xx" => &mut self.inertia_xx,
            "inertia_yy" => &mut self.inertia_yy,
            "inertia_zz" => &mut self.inertia_zz,
            "air_friction" => &mut self.air_friction,
            "pwm_min" => &mut self.pwm_min,
            "pwm_max" => &mut self.pwm_max,
            "motor_time_constant" => &mut self.motor_time_constant,
            _ => return None,
        })
    }

    /// Thrust of one motor per PWM percent squared, `k c_m` in f_i = k c_m u_i² (3.7).
    pub fn thrust_per_pwm_squared(&self) -> f64 {
        self.lift_constant * self.motor_constant
    }

    /// PWM at which the four motors together carry the vehicle's weight:
    /// `u = √(m g / (4 k c_m))` (3.59).
    pub fn hover_pwm(&self) -> f64 {
        libm::sqrt(self.mass * self.gravity / (4.0 * self.thrust_per_pwm_squared()))
    }

    /// Largest total thrust \[N\], all motors at `pwm_max`.
    pub fn max_thrust(&self) -> f64 {
        4.0 * self.thrust_per_pwm_squared() * self.pwm_max * self.pwm_max
    }
}

#[cfg(feature = "std")]
pub use self::loading::LoadError;

#[cfg(feature = "std")]
mod loading {
    use super::{ParamError, Params};
    use std::string::{String, ToString};

    /// Why a parameter file could not be loaded.
    #[derive(Debug, thiserror::Error)]
    pub enum LoadError {
        /// A file could not be read.
        #[error("cannot read parameter file {path}: {source}")]
        Io {
            /// The file.
            path: String,
            /// The I/O error.
            source: std::io::Error,
        },
        /// A layer is not valid TOML, misses a field, or has an unknown or mistyped key.
        #[error("parameter layer {layer}: {message}")]
        Toml {
            /// Which layer (file name, or its index when given as text).
            layer: String,
            /// The parser's message, naming the key.
            message: String,
        },
        /// The merged parameters are out of range.
        #[error(transparent)]
        Invalid(#[from] ParamError),
    }

    /// Recursively writes `over` onto `base`: tables merge key by key, other values replace.
    pub(crate) fn merge_tables(base: &mut toml::Table, over: toml::Table) {
        for (key, value) in over {
            match (base.get_mut(&key), value) {
                (Some(toml::Value::Table(b)), toml::Value::Table(o)) => merge_tables(b, o),
                (_, value) => {
                    base.insert(key, value);
                }
            }
        }
    }

    impl Params {
        /// Parses and validates one complete parameter file.
        pub fn from_toml_str(text: &str) -> Result<Self, LoadError> {
            Self::from_toml_layers(&[("<text>", text)])
        }

        /// Parses layers (name, TOML text), later layers overriding earlier ones key by key
        /// (fleet → vehicle type → vehicle), then deserialises and validates the result.
        /// Unknown keys are refused in every layer; a key missing from all layers is an error.
        pub fn from_toml_layers(layers: &[(&str, &str)]) -> Result<Self, LoadError> {
            let mut merged = toml::Table::new();
            for (name, text) in layers {
                let table: toml::Table = toml::from_str(text).map_err(|e| LoadError::Toml {
                    layer: name.to_string(),
                    message: e.to_string(),
                })?;
                // Checking each layer against the schema names the layer holding a misspelt key.
                let mut probe = Params::default();
                if let Some(key) = table.keys().find(|k| probe.field_mut(k).is_none()) {
                    let names = Params::default().fields().map(|(name, _)| name);
                    return Err(LoadError::Toml {
                        layer: name.to_string(),
                        message: std::format!("unknown field `{key}`, expected one of {names:?}"),
                    });
                }
                merge_tables(&mut merged, table);
            }
            // Round-trip through text so the deserialiser's messages quote the offending key.
            let text = toml::to_string(&merged).map_err(|e| LoadError::Toml {
                layer: "merged".to_string(),
                message: e.to_string(),
            })?;
            let params: Params = toml::from_str(&text).map_err(|e| LoadError::Toml {
                layer: "merged".to_string(),
                message: e.to_string(),
            })?;
            params.validate()?;
            Ok(params)
        }

        /// Loads layered parameter files, later files overriding earlier ones.
        pub fn from_files<P: AsRef<std::path::Path>>(paths: &[P]) -> Result<Self, LoadError> {
            let mut texts = std::vec::Vec::new();
            for path in paths {
                let path = path.as_ref();
                let text = std::fs::read_to_string(path).map_err(|source| LoadError::Io {
                    path: path.display().to_string(),
                    source,
                })?;
                texts.push((path.display().to_string(), text));
            }
            let layers: std::vec::Vec<(&str, &str)> = texts
                .iter()
                .map(|(n, t)| (n.as_str(), t.as_str()))
                .collect();
            Self::from_toml_layers(&layers)
        }

        /// The parameters as a complete TOML file.
        pub fn to_toml_string(&self) -> String {
            // Serialising a struct of f64 fields cannot fail.
            toml::to_string(self).unwrap_or_default()
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_are_valid_and_hover_at_56_7_percent() {
        let p = Params::default();
        p.validate().unwrap();
        assert!(
            (p.hover_pwm() - 56.7).abs() < 0.05,
            "hover {}",
            p.hover_pwm()
        );
    }

    #[test]
    fn negative_mass_is_named() {
        let p = Params {
            mass: -1.0,
            ..Params::default()
        };
        let err = p.validate().unwrap_err();
        assert!(
            matches!(err, ParamError::OutOfRange { field: "mass", .. }),
            "{err:?}"
        );
    }

    #[test]
    fn nan_is_named() {
        let p = Params {
            inertia_yy: f64::NAN,
            ..Params::default()
        };
        assert!(matches!(
            p.validate(),
            Err(ParamError::NotFinite {
                field: "inertia_yy",
                ..
            })
        ));
    }

    #[test]
    fn too_heavy_to_hover_is_refused() {
        let p = Params {
            mass: 2.0,
            ..Params::default()
        };
        assert!(matches!(
            p.validate(),
            Err(ParamError::CannotHover { field: "mass", .. })
        ));
    }

    #[test]
    fn every_field_is_reachable_by_name() {
        let mut p = Params::default();
        for (name, value) in Params::default().fields() {
            assert_eq!(*p.field_mut(name).unwrap(), value);
        }
        assert!(p.field_mut("masss").is_none());
    }

    #[test]
    fn pwm_range_must_be_ordered() {
        let p = Params {
            pwm_min: 60.0,
            pwm_max: 50.0,
            ..Params::default()
        };
        assert!(matches!(
            p.validate(),
            Err(ParamError::OutOfRange {
                field: "pwm_max",
                ..
            })
        ));
    }
}
