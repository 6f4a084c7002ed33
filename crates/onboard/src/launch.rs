//! `onboard run --config <vehicle.toml>` (or `flight run`): the vehicle itself. The same task processes as SIL
//! (sensor, control, comm, logger), with the hardware task ([`crate::tasks::hardware`]: MPU9250 and
//! PCA9685 on the I²C bus) where SIL has the simulator, the vehicles' network addresses where
//! SIL has loopback ports, and the mission file (a scenario: references, formation, anchors,
//! network strategy) for this vehicle's index. The vehicle starts on the ground, disarmed
//! ([`Plan::ground_start`]): `flight command arm`, then `takeoff`.
//!
//! ```toml
//! vehicle = 0                                   # this vehicle's index in the mission
//! mission = "scenarios/sil_formation.toml"      # references, formation, anchors
//! key_file = "/etc/quadswarm/swarm.key"         # the swarm's MAVLink signing key, 64 hex digits
//! # profile = "flight"                          # controller profile (default: the mission's)
//! # duration = 120.0                            # s (default: until SIGINT / SIGTERM)
//! # report_dir = "results/run"                  # plan.json, task reports, logs
//! # realtime = true                             # SCHED_FIFO and mlockall (needs root)
//!
//! [network]
//! listen = "0.0.0.0:14600"                      # this vehicle's comm socket
//! vehicles = ["192.168.8.10:14600", "192.168.8.11:14600", "192.168.8.12:14600"]  # by index
//!
//! [hardware]                                    # defaults: the thesis' Pi hat (hardware.rs)
//! i2c_bus = "/dev/i2c-1"
//! ```

use std::path::{Path, PathBuf};
use std::time::Duration;

use serde::Deserialize;

use crate::rt::now_ns;
use crate::tasks::hardware::HardwareSettings;
use crate::tasks::process::{Running, start_task};
use crate::tasks::{Plan, TaskError, TaskKind};

/// Longest flight without a `duration`: the tasks stop at SIGINT / SIGTERM before.
const UNTIL_STOPPED_S: f64 = 24.0 * 3600.0;

/// Seconds between starting the processes and flight time zero.
const STARTUP_S: f64 = 2.0;

/// The vehicle's configuration file (module docs).
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct VehicleConfig {
    /// This vehicle's index among the mission's vehicles.
    pub vehicle: usize,
    /// The mission: a scenario file.
    pub mission: PathBuf,
    /// File holding the swarm's signing key (64 hex digits).
    pub key_file: PathBuf,
    /// Controller profile (default: the mission's).
    #[serde(default)]
    pub profile: Option<String>,
    /// Flight length \[s\] (default: until SIGINT / SIGTERM).
    #[serde(default)]
    pub duration: Option<f64>,
    /// Where the plan, the task reports and the logs go.
    #[serde(default = "default_report_dir")]
    pub report_dir: PathBuf,
    /// Ask for SCHED_FIFO and mlockall.
    #[serde(default = "default_true")]
    pub realtime: bool,
    /// The log goes on in a new file after this long \[s\] (default 300: [`Plan::log_segment_s`]).
    #[serde(default = "default_log_segment_s")]
    pub log_segment_s: f64,
    /// The vehicles' network.
    pub network: NetworkSettings,
    /// The I²C devices.
    #[serde(default)]
    pub hardware: HardwareSettings,
    /// The ground-station link (none without this section).
    #[serde(default)]
    pub ground: Option<GroundConfig>,
}

/// `[ground]` of [`VehicleConfig`]: the MAVLink link to QGroundControl, pymavlink, MAVSDK.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GroundConfig {
    /// Where the ground link binds (`0.0.0.0:<port>`).
    pub listen: String,
    /// Stations the telemetry goes to (QGroundControl listens on port 14550).
    #[serde(default)]
    pub stations: Vec<String>,
    /// File holding the ground key (64 hex digits).
    pub key_file: PathBuf,
    /// Accept unsigned frames (a lab bench only).
    #[serde(default)]
    pub allow_unsigned: bool,
}

fn default_report_dir() -> PathBuf {
    PathBuf::from("results/run")
}

fn default_log_segment_s() -> f64 {
    crate::tasks::DEFAULT_LOG_SEGMENT_S
}

fn default_true() -> bool {
    true
}

/// `[network]` of [`VehicleConfig`].
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct NetworkSettings {
    /// Where this vehicle's comm task binds (`0.0.0.0:<port>`).
    pub listen: String,
    /// Every vehicle's comm address, `host:port`, by mission index (this one included).
    pub vehicles: Vec<String>,
}

/// A configuration refused, naming the key.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    /// The file could not be read.
    #[error("{path}: {source}")]
    Read {
        /// The file.
        path: PathBuf,
        /// The error.
        source: std::io::Error,
    },
    /// Not valid TOML for [`VehicleConfig`].
    #[error("{path}: {detail}")]
    Parse {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        detail: String,
    },
    /// A value is wrong.
    #[error("{path}: `{key}`: {reason}")]
    Invalid {
        /// The file.
        path: PathBuf,
        /// The key.
        key: &'static str,
        /// Why.
        reason: String,
    },
}

impl VehicleConfig {
    /// Reads and checks a configuration file: the mission loads and has this vehicle, every
    /// vehicle has an address that resolves, the key file holds a valid key, the hardware
    /// settings validate.
    pub fn load(path: &Path) -> Result<(Self, link::SigningKey), ConfigError> {
        let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Read {
            path: path.to_path_buf(),
            source,
        })?;
        let config: Self = toml::from_str(&text).map_err(|e| ConfigError::Parse {
            path: path.to_path_buf(),
            detail: e.to_string(),
        })?;
        let key = config.check(path)?;
        Ok((config, key))
    }

    fn check(&self, path: &Path) -> Result<link::SigningKey, ConfigError> {
        let invalid = |key: &'static str, reason: String| ConfigError::Invalid {
            path: path.to_path_buf(),
            key,
            reason,
        };
        let mission = mission::scenario::load_scenario(&self.mission.to_string_lossy(), &[])
            .map_err(|e| invalid("mission", e.to_string()))?
            .0;
        if !mission.faults.is_empty() {
            // The tasks inject a mission's faults (deadline misses, packet loss, dropped
            // sensors): a simulator's and the SIL's test, never a real vehicle's flight.
            return Err(invalid(
                "mission",
                format!(
                    "`faults`: {} [[faults]] in {}; fault injection is for `flight sim` and \
                     `flight sil`, not a vehicle: remove them",
                    mission.faults.len(),
                    self.mission.display()
                ),
            ));
        }
        let n = mission.vehicles.len();
        if self.vehicle >= n {
            return Err(invalid(
                "vehicle",
                format!("{} but the mission has {n} vehicles", self.vehicle),
            ));
        }
        if self.network.vehicles.len() != n {
            return Err(invalid(
                "network.vehicles",
                format!(
                    "{} addresses for the mission's {n} vehicles",
                    self.network.vehicles.len()
                ),
            ));
        }
        for address in self.network.vehicles.iter().chain([&self.network.listen]) {
            crate::tasks::resolve(address).map_err(|e| invalid("network", e))?;
        }
        if let Some(d) = self.duration
            && !(d.is_finite() && d > 0.0)
        {
            return Err(invalid("duration", format!("must be > 0 s (is {d})")));
        }
        crate::tasks::logger::segment_ns(self.log_segment_s)
            .map_err(|e| invalid("log_segment_s", e))?;
        if let Some(g) = &self.ground {
            for address in g.stations.iter().chain([&g.listen]) {
                crate::tasks::resolve(address).map_err(|e| invalid("ground", e))?;
            }
            let text = std::fs::read_to_string(&g.key_file).map_err(|e| {
                invalid("ground.key_file", format!("{}: {e}", g.key_file.display()))
            })?;
            link::SigningKey::from_hex(&text).map_err(|e| {
                invalid(
                    "ground.key_file",
                    format!("{}: {e} (64 hex digits)", g.key_file.display()),
                )
            })?;
        }
        self.hardware
            .validate()
            .map_err(|e| invalid("hardware", format!("{}: {}", e.field, e.reason)))?;
        if mission.payload.is_some() && self.hardware.accel_range_g < 8.0 {
            return Err(invalid(
                "hardware",
                format!(
                    "accel_range_g: ±{} g saturates with the mission's payload (1.8 g at hover): \
                     set 8 or 16",
                    self.hardware.accel_range_g
                ),
            ));
        }
        let text = std::fs::read_to_string(&self.key_file)
            .map_err(|e| invalid("key_file", format!("{}: {e}", self.key_file.display())))?;
        link::SigningKey::from_hex(&text).map_err(|e| {
            invalid(
                "key_file",
                format!("{}: {e} (64 hex digits)", self.key_file.display()),
            )
        })
    }

    /// The flight's plan for this vehicle, starting [`STARTUP_S`] from now.
    pub fn plan(&self, key: &link::SigningKey) -> Plan {
        let epoch_ns = now_ns() + (STARTUP_S * 1e9) as u64;
        let duration = self.duration.unwrap_or(UNTIL_STOPPED_S);
        Plan {
            namespace: format!("quadswarm-v{}", self.vehicle),
            scenario_path: self.mission.clone(),
            overrides: Vec::new(),
            profile: self.profile.clone(),
            epoch_ns,
            end_ns: epoch_ns + (duration * 1e9) as u64,
            comm_addresses: self.network.vehicles.clone(),
            comm_bind: Some(self.network.listen.clone()),
            ground_start: true,
            ground: self.ground.as_ref().and_then(|g| {
                // Checked by `load`; a key file changed since then leaves the link off.
                let key = std::fs::read_to_string(&g.key_file).ok()?;
                let key = link::SigningKey::from_hex(&key).ok()?;
                Some(crate::tasks::ground_link::GroundSettings {
                    // The plan's list is by vehicle index; this plan flies one vehicle.
                    bind: vec![g.listen.clone(); self.vehicle + 1],
                    stations: g.stations.clone(),
                    key_hex: key.to_hex(),
                    allow_unsigned: g.allow_unsigned,
                    param_dir: None,
                })
            }),
            hardware: Some(self.hardware.clone()),
            key_hex: key.to_hex(),
            report_dir: self.report_dir.clone(),
            realtime: self.realtime,
            faults: Vec::new(),
            log_segment_s: self.log_segment_s,
        }
    }
}

/// What ran: each task's exit.
#[derive(Debug, Clone, PartialEq)]
pub struct RunOutcome {
    /// (task, exit code or `None` when killed by a signal).
    pub exits: Vec<(TaskKind, Option<i32>)>,
    /// Where the plan and the reports are.
    pub report_dir: PathBuf,
}

impl RunOutcome {
    /// Whether every task ended cleanly.
    pub fn success(&self) -> bool {
        self.exits.iter().all(|(_, code)| *code == Some(0))
    }
}

/// Runs the vehicle of `config_path` until its duration passes or a stop is requested. The
/// hardware task starts first (it holds the ESCs at their minimum pulse); if any task fails,
/// the others are told to stop (SIGTERM) and the run ends.
pub fn run(config_path: &Path) -> Result<RunOutcome, TaskError> {
    let (config, key) = VehicleConfig::load(config_path).map_err(|e| TaskError::Plan {
        path: config_path.to_path_buf(),
        detail: e.to_string(),
    })?;
    std::fs::create_dir_all(&config.report_dir).map_err(|source| TaskError::Io {
        what: format!("creating {}", config.report_dir.display()),
        source,
    })?;
    let plan = config.plan(&key);
    let plan_path = config.report_dir.join("plan.json");
    plan.save(&plan_path)?;
    let _ = crate::ipc::cleanup_dead_nodes();
    let vehicle = config.vehicle;
    let mut running: Vec<(TaskKind, std::process::Child)> = Vec::new();
    for kind in [TaskKind::Hardware].into_iter().chain(TaskKind::ALL) {
        match start_task(kind, vehicle, &plan, &plan_path, false) {
            Ok(Running::Process(child)) => running.push((kind, child)),
            Ok(Running::Thread(_)) => {}
            Err(e) => {
                stop_all(&mut running);
                return Err(e);
            }
        }
        if kind == TaskKind::Hardware {
            // The ESCs arm on the minimum pulse before anything may command them.
            std::thread::sleep(Duration::from_millis(300));
        }
    }
    let mut exits: Vec<(TaskKind, Option<i32>)> = Vec::new();
    let mut stopping = false;
    while !running.is_empty() {
        let mut i = 0;
        while i < running.len() {
            match running[i].1.try_wait() {
                Ok(Some(status)) => {
                    let (kind, _) = running.remove(i);
                    exits.push((kind, status.code()));
                    if status.code() != Some(0) && !stopping {
                        eprintln!(
                            "flight run: the {} task ended with {status}: stopping the others",
                            kind.name()
                        );
                        stopping = true;
                        terminate_all(&running);
                    }
                }
                Ok(None) => i += 1,
                Err(_) => i += 1,
            }
        }
        if !stopping && crate::tasks::stop_requested() {
            stopping = true;
            terminate_all(&running);
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    Ok(RunOutcome {
        exits,
        report_dir: config.report_dir.clone(),
    })
}

/// SIGTERM to every task: each stops at its next loop and writes its report (the hardware
/// task last stops the motors).
fn terminate_all(running: &[(TaskKind, std::process::Child)]) {
    for (_, child) in running {
        if let Ok(pid) = i32::try_from(child.id()) {
            let _ = nix::sys::signal::kill(
                nix::unistd::Pid::from_raw(pid),
                nix::sys::signal::Signal::SIGTERM,
            );
        }
    }
}

fn stop_all(running: &mut Vec<(TaskKind, std::process::Child)>) {
    terminate_all(running);
    for (_, child) in running.iter_mut() {
        let _ = child.wait();
    }
    running.clear();
}

#[cfg(test)]
mod tests {
    use super::*;

    fn write(dir: &Path, name: &str, text: &str) -> PathBuf {
        let path = dir.join(name);
        std::fs::write(&path, text).unwrap();
        path
    }

    fn fixture(name: &str) -> PathBuf {
        let dir = std::env::temp_dir().join(format!("quadswarm-run-{name}-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        write(&dir, "swarm.key", &"ab".repeat(32));
        dir
    }

    fn config(dir: &Path, vehicle: usize, addresses: &str, extra: &str) -> PathBuf {
        let mission =
            Path::new(env!("CARGO_MANIFEST_DIR")).join("../../scenarios/sil_formation.toml");
        write(
            dir,
            "vehicle.toml",
            &format!(
                "vehicle = {vehicle}\nmission = {:?}\nkey_file = {:?}\n{extra}\n[network]\nlisten = \"0.0.0.0:14600\"\nvehicles = [{addresses}]\n",
                mission.to_string_lossy(),
                dir.join("swarm.key").to_string_lossy()
            ),
        )
    }

    const THREE: &str = "\"127.0.0.1:14600\", \"127.0.0.1:14601\", \"127.0.0.1:14602\"";

    #[test]
    fn a_valid_configuration_gives_a_ground_start_plan_with_the_hardware() {
        let dir = fixture("valid");
        let (config, key) =
            VehicleConfig::load(&config(&dir, 1, THREE, "duration = 30.0")).unwrap();
        let plan = config.plan(&key);
        assert!(plan.ground_start);
        assert_eq!(plan.comm_addresses.len(), 3);
        assert_eq!(plan.comm_bind.as_deref(), Some("0.0.0.0:14600"));
        assert_eq!(plan.hardware, Some(HardwareSettings::default()));
        assert_eq!(plan.end_ns - plan.epoch_ns, 30_000_000_000);
        assert_eq!(plan.key().unwrap(), key);
        assert_eq!(plan.log_segment_s, crate::tasks::DEFAULT_LOG_SEGMENT_S);
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn a_ground_section_gives_the_plan_a_ground_link() {
        let dir = fixture("ground");
        write(&dir, "ground.key", &"cd".repeat(32));
        let section = format!(
            "[ground]\nlisten = \"0.0.0.0:14560\"\nstations = [\"127.0.0.1:14550\"]\nkey_file = {:?}\n",
            dir.join("ground.key").to_string_lossy()
        );
        let (vehicle, key) = VehicleConfig::load(&config(&dir, 2, THREE, &section)).unwrap();
        let ground = vehicle.plan(&key).ground.expect("a ground link");
        assert_eq!(ground.bind[2], "0.0.0.0:14560");
        assert_eq!(ground.stations, vec!["127.0.0.1:14550".to_owned()]);
        assert_eq!(ground.key_hex, "cd".repeat(32));
        assert!(!ground.allow_unsigned);
        // A missing ground key is named.
        let missing = section.replace("ground.key", "absent.key");
        let e = VehicleConfig::load(&config(&dir, 2, THREE, &missing))
            .unwrap_err()
            .to_string();
        assert!(e.contains("`ground.key_file`"), "{e}");
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn a_payload_mission_needs_an_accelerometer_range_it_does_not_saturate() {
        let dir = fixture("payload");
        let mission =
            Path::new(env!("CARGO_MANIFEST_DIR")).join("../../scenarios/sil_payload.toml");
        let with = |hardware: &str| {
            write(
                &dir,
                "vehicle.toml",
                &format!(
                    "vehicle = 0\nmission = {:?}\nkey_file = {:?}\n[network]\nlisten = \"0.0.0.0:14600\"\nvehicles = [{THREE}]\n{hardware}",
                    mission.to_string_lossy(),
                    dir.join("swarm.key").to_string_lossy()
                ),
            )
        };
        let e = VehicleConfig::load(&with("[hardware]\naccel_range_g = 2.0\n"))
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("`hardware`") && e.contains("accel_range_g"),
            "{e}"
        );
        // The default, ±8 g, carries the plate.
        assert!(VehicleConfig::load(&with("")).is_ok());
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn a_mission_with_faults_is_refused_naming_them() {
        let dir = fixture("faults");
        let base = std::fs::read_to_string(
            Path::new(env!("CARGO_MANIFEST_DIR")).join("../../scenarios/sil_formation.toml"),
        )
        .unwrap();
        let mission = write(
            &dir,
            "mission.toml",
            &format!(
                "{base}\n[[faults]]\nkind = \"packet_loss\"\nvehicle = 0\nstart = 5.0\nduration = 5.0\nprobability = 0.5\n"
            ),
        );
        let vehicle = write(
            &dir,
            "vehicle.toml",
            &format!(
                "vehicle = 0\nmission = {:?}\nkey_file = {:?}\n[network]\nlisten = \"0.0.0.0:14600\"\nvehicles = [{THREE}]\n",
                mission.to_string_lossy(),
                dir.join("swarm.key").to_string_lossy()
            ),
        );
        let e = VehicleConfig::load(&vehicle).unwrap_err().to_string();
        assert!(e.contains("`mission`") && e.contains("faults"), "{e}");
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn bad_configurations_are_refused_naming_the_key() {
        let dir = fixture("bad");
        let refused = |path: PathBuf| VehicleConfig::load(&path).unwrap_err().to_string();
        let e = refused(config(&dir, 3, THREE, ""));
        assert!(e.contains("`vehicle`") && e.contains("3 vehicles"), "{e}");
        let e = refused(config(&dir, 0, "\"127.0.0.1:14600\"", ""));
        assert!(e.contains("network.vehicles"), "{e}");
        let e = refused(config(&dir, 0, THREE, "duration = -1.0"));
        assert!(e.contains("`duration`"), "{e}");
        let e = refused(config(&dir, 0, THREE, "log_segment_s = 0.1"));
        assert!(e.contains("`log_segment_s`"), "{e}");
        let e = refused(config(
            &dir,
            0,
            "\"nowhere\", \"127.0.0.1:1\", \"127.0.0.1:2\"",
            "",
        ));
        assert!(e.contains("`network`") && e.contains("nowhere"), "{e}");
        write(&dir, "swarm.key", "not a key");
        let e = refused(config(&dir, 0, THREE, ""));
        assert!(e.contains("`key_file`"), "{e}");
        write(&dir, "swarm.key", &"ab".repeat(32));
        let e = refused(config(&dir, 0, THREE, "[hardware]\nimu_address = 200"));
        assert!(e.contains("`hardware`") && e.contains("imu_address"), "{e}");
        let e = refused(config(&dir, 0, THREE, "colour = \"red\""));
        assert!(e.contains("colour"), "{e}");
        let _ = std::fs::remove_dir_all(&dir);
    }
}
