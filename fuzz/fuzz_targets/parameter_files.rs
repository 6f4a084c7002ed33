//! The vehicle's parameter file and a controller profile (TOML): never a panic; what loads is
//! valid (finite, positive where it must be).
#![no_main]

use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let Ok(text) = std::str::from_utf8(data) else {
        return;
    };
    if let Ok(params) = model::Params::from_toml_str(text) {
        assert!(params.mass > 0.0 && params.mass.is_finite());
        assert!(params.validate().is_ok());
    }
    let _ = flight::config::parse_profile(text, std::path::Path::new("fuzz.toml"));
});
