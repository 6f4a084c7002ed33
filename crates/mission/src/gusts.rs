//! `[gusts]`: the turbulence a scenario declares (not in the thesis). The world draws it
//! (`sim::gusts`); no autopilot is told it.

use serde::Deserialize;

/// `[gusts]`: the turbulence of a scenario.
#[derive(Clone, Copy, Debug, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Gusts {
    /// Stationary standard deviation of the force per world axis x, y, z \[N\].
    pub std: [f64; 3],
    /// Correlation time τ \[s\].
    pub time_constant: f64,
}

impl Gusts {
    /// `Err((field, message))` naming the offending key.
    pub fn check(&self) -> Result<(), (String, String)> {
        if !self.std.iter().all(|s| s.is_finite() && *s >= 0.0) {
            return Err((
                "gusts.std".to_owned(),
                format!("must be finite and ≥ 0 N per axis (is {:?})", self.std),
            ));
        }
        if !(self.time_constant.is_finite() && self.time_constant > 0.0) {
            return Err((
                "gusts.time_constant".to_owned(),
                format!("must be finite and > 0 s (is {})", self.time_constant),
            ));
        }
        Ok(())
    }
}
