//! A log file as `flight log`, `flight replay` and `pyquad.log` read it: the reader never
//! panics on any bytes, and what it reads turns into columns and a summary.
#![no_main]

use libfuzzer_sys::fuzz_target;
use std::path::Path;

fuzz_target!(|data: &[u8]| {
    if let Ok(log) = flight::log_reader::read_bytes(Path::new("fuzz.mcap"), data) {
        let _ = log.summary();
        for topic in log.topics() {
            if let Some(table) = log.table(topic) {
                let mut csv = Vec::new();
                let _ = table.write_csv(&mut csv);
            }
        }
    }
});
