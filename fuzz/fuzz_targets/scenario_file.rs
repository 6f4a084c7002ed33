//! A scenario file (TOML), with an override: parsing and validation never panic; a scenario
//! that validates has finite initial states and references.
#![no_main]

use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let Ok(text) = std::str::from_utf8(data) else {
        return;
    };
    // The last line, if it looks like one, is a `--set` override.
    let (body, overrides) = match text.rsplit_once('\n') {
        Some((body, last)) if last.contains('=') && !last.contains('[') => {
            let (k, v) = last.split_once('=').unwrap_or((last, ""));
            (body, vec![(k.trim(), v.trim())])
        }
        _ => (text, Vec::new()),
    };
    if let Ok(scenario) = sim::Scenario::from_toml_str_with_overrides(body, &overrides) {
        for vehicle in 0..scenario.vehicles.len() {
            assert!(scenario.initial_state(vehicle).iter().all(|v| v.is_finite()));
            let r = scenario.reference_at(vehicle, 1.0);
            assert!(r.position.iter().all(|v| v.is_finite()) && r.yaw.is_finite());
        }
    }
});
