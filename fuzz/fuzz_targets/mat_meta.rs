//! Fuzz target: the MAT v5 `-meta.mat` parser must never panic, whatever the bytes.
#![no_main]

use libfuzzer_sys::fuzz_target;
use std::path::Path;

fuzz_target!(|data: &[u8]| {
    let path = Path::new("fuzz-meta.mat");
    let _ = ycb_data::mat::parse_meta(data, path);
    let _ = ycb_data::mat::parse_arrays(data, path);
});
