//! The on-board runtime's dependency tree: `onboard` (what the vehicle runs) must not link the
//! simulator or its physics engine. Checked by `cargo xtask test` and by this module's test.

use crate::{cargo, output};

/// Packages that must never be in the vehicle's binary.
const FORBIDDEN: [&str; 3] = ["sim", "rapier3d", "rapier3d-f64"];

/// The names of the packages `onboard` depends on (normal and build dependencies, default
/// features: what its binary links), from `cargo tree`.
pub fn onboard_dependencies() -> Result<Vec<String>, String> {
    let tree = output(cargo().args([
        "tree",
        "-p",
        "onboard",
        "-e",
        "normal,build",
        "--prefix",
        "none",
        "--format",
        "{p}",
    ]))
    .ok_or("cargo tree -p onboard failed")?;
    Ok(tree
        .lines()
        .filter_map(|line| line.split_whitespace().next())
        .map(str::to_owned)
        .collect())
}

/// `Err` naming every forbidden package in `onboard`'s tree.
pub fn check_onboard() -> Result<(), String> {
    let packages = onboard_dependencies()?;
    if !packages.iter().any(|p| p == "onboard") {
        return Err("cargo tree -p onboard listed no onboard package".into());
    }
    let found: Vec<&str> = FORBIDDEN
        .iter()
        .copied()
        .filter(|f| packages.iter().any(|p| p == f))
        .collect();
    if found.is_empty() {
        Ok(())
    } else {
        Err(format!(
            "the on-board runtime depends on {}: the vehicle's binary must not link the simulator",
            found.join(", ")
        ))
    }
}

#[cfg(test)]
mod tests {
    #[test]
    fn the_onboard_runtime_links_neither_the_simulator_nor_rapier() {
        let packages = super::onboard_dependencies().unwrap();
        // The tree is real: it holds what the tasks need.
        for needed in ["vehicle", "mission", "iceoryx2", "link"] {
            assert!(
                packages.iter().any(|p| p == needed),
                "{needed}: {packages:?}"
            );
        }
        super::check_onboard().unwrap();
    }
}
