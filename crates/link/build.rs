//! Generates the Rust bindings of `mavlink/quadswarm.xml` (which includes `common.xml`) with
//! mavlink-bindgen into `OUT_DIR`; `src/dialect.rs` includes them.

use std::path::Path;
use std::process::ExitCode;

fn main() -> ExitCode {
    let manifest = std::env::var("CARGO_MANIFEST_DIR").expect("cargo sets CARGO_MANIFEST_DIR");
    let out_dir = std::env::var("OUT_DIR").expect("cargo sets OUT_DIR");
    let dialect = Path::new(&manifest).join("mavlink/quadswarm.xml");
    // Unformatted output (no rustfmt run): nobody reads it, and formatting 1.7 MB costs seconds.
    if let Err(e) = mavlink_bindgen::generate(
        mavlink_bindgen::XmlDefinitions::Files(vec![dialect]),
        &out_dir,
    ) {
        eprintln!("mavlink-bindgen failed on mavlink/quadswarm.xml: {e}");
        return ExitCode::FAILURE;
    }
    // Re-run when the dialect or anything it includes changes.
    for xml in ["quadswarm.xml", "common.xml", "standard.xml", "minimal.xml"] {
        println!("cargo::rerun-if-changed=mavlink/{xml}");
    }
    println!("cargo::rerun-if-changed=build.rs");
    // Features the generated code tests for and this crate does not declare.
    println!(
        "cargo::rustc-check-cfg=cfg(feature, values(\"serde\", \"arbitrary\", \"ts-rs\", \"mav2-message-extensions\"))"
    );
    ExitCode::SUCCESS
}
