//! Fuzz target: every BOP text reader (the six JSON files and the BOP19 result CSV) must
//! never panic, whatever the bytes.
#![no_main]

use libfuzzer_sys::fuzz_target;
use std::path::Path;

fuzz_target!(|data: &[u8]| {
    let path = Path::new("fuzz.json");
    let _ = bop_data::parse_scene_gt(data, path);
    let _ = bop_data::parse_scene_camera(data, path);
    let _ = bop_data::parse_scene_gt_info(data, path);
    let _ = bop_data::parse_models_info(data, path);
    let _ = bop_data::parse_targets(data, path);
    let _ = bop_data::parse_camera(data, path);
    let _ = bop_data::parse_results_csv(data, path);
});
