//! Controller profiles: `config/controller_<name>.toml`, parsed into [`CascadeConfig`] and
//! validated; every error names the file and the field.

use fmpc::cascade::CascadeConfig;
use std::path::{Path, PathBuf};

/// Environment variable that points at another configuration folder.
pub const CONFIG_DIR_ENV: &str = "QUAD_CONFIG_DIR";

/// Why a controller profile could not be loaded.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    /// The file could not be read.
    #[error("cannot read controller profile {path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The I/O error.
        source: std::io::Error,
    },
    /// Not TOML, an unknown or missing key, or a wrong type (the message names the key).
    #[error("controller profile {path}: {message}")]
    Parse {
        /// The file.
        path: PathBuf,
        /// The parser's message.
        message: String,
    },
    /// A value is out of range.
    #[error("controller profile {path}: {source}")]
    Invalid {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        source: fmpc::cascade::CascadeError,
    },
}

/// The configuration folder: `$QUAD_CONFIG_DIR`, else the workspace's `config/`.
pub fn config_dir() -> PathBuf {
    std::env::var_os(CONFIG_DIR_ENV)
        .map(PathBuf::from)
        .unwrap_or_else(|| Path::new(env!("CARGO_MANIFEST_DIR")).join("../../config"))
}

/// The file of profile `name_or_path`: a path to a `.toml` file, or a profile name looked up as
/// `controller_<name>.toml` in [`config_dir`].
pub fn profile_path(name_or_path: &str) -> PathBuf {
    let as_path = Path::new(name_or_path);
    if as_path.extension().is_some_and(|e| e == "toml") {
        as_path.to_path_buf()
    } else {
        config_dir().join(format!("controller_{name_or_path}.toml"))
    }
}

/// Parses and validates a controller profile given as text.
pub fn parse_profile(text: &str, origin: &Path) -> Result<CascadeConfig, ConfigError> {
    let config: CascadeConfig = toml::from_str(text).map_err(|e| ConfigError::Parse {
        path: origin.to_path_buf(),
        message: e.to_string(),
    })?;
    config.validate().map_err(|source| ConfigError::Invalid {
        path: origin.to_path_buf(),
        source,
    })?;
    Ok(config)
}

/// Loads profile `name_or_path` (see [`profile_path`]); returns it with its file text, which logs
/// store as metadata.
pub fn load_profile(name_or_path: &str) -> Result<(CascadeConfig, String), ConfigError> {
    let path = profile_path(name_or_path);
    let text = std::fs::read_to_string(&path).map_err(|source| ConfigError::Io {
        path: path.clone(),
        source,
    })?;
    Ok((parse_profile(&text, &path)?, text))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn shipped_table_4_1_profile_is_the_thesis_table() {
        let (config, _) = load_profile("table4_1").unwrap();
        assert_eq!(config, CascadeConfig::thesis_simulation());
    }

    #[test]
    fn shipped_sim_profile_differs_from_table_4_1_only_in_the_position_weights() {
        // C1: velocity weights 1 → 5000; C14: input weights 100 → 500 (no limit cycle).
        let (config, _) = load_profile("sim").unwrap();
        let mut expected = CascadeConfig::thesis_simulation();
        expected.position.q[1] = 5000.0;
        expected.position.q[3] = 5000.0;
        expected.position.r = [500.0, 500.0];
        assert_eq!(config, expected);
    }

    #[test]
    fn shipped_flight_profile_is_table_4_4() {
        let (config, _) = load_profile("flight").unwrap();
        assert_eq!(config.position.q, [750.0, 500.0, 750.0, 500.0, 1.0, 1.0]);
        assert_eq!(config.attitude.r, [1.0, 1.0, 100.0]);
        assert_eq!(config.attitude.horizon, 10);
    }

    #[test]
    fn bad_profiles_name_the_field() {
        let (_, text) = load_profile("sim").unwrap();
        let origin = Path::new("test.toml");
        let err =
            parse_profile(&text.replace("max_tilt_deg", "max_tilt_degs"), origin).unwrap_err();
        assert!(err.to_string().contains("max_tilt_degs"), "{err}");
        let err = parse_profile(&text.replace("kappa = 0.1", "kappa = nan"), origin).unwrap_err();
        assert!(err.to_string().contains("position"), "{err}");
        let mut table: toml::Table = toml::from_str(&text).unwrap();
        table["attitude"]["horizon"] = toml::Value::Integer(0);
        let err = parse_profile(&toml::to_string(&table).unwrap(), origin).unwrap_err();
        assert!(err.to_string().contains("attitude"), "{err}");
        assert!(matches!(
            load_profile("no_such_profile"),
            Err(ConfigError::Io { .. })
        ));
    }
}
