//! Fuzz target: the PLY reader must never panic, and allocate only what the file's bytes justify.
#![no_main]

use libfuzzer_sys::fuzz_target;
use std::path::Path;

fuzz_target!(|data: &[u8]| {
    let _ = bop_data::parse_ply(data, Path::new("fuzz.ply"));
});
