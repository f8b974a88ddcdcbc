//! Fuzz target: a `.pth` (PyTorch zip + pickle) file as `--vgg16` reads it, through candle's
//! pickle reader, must never panic, whatever the bytes.
#![no_main]

use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    // The reader takes a path; each fuzzing process writes its own file.
    let path = std::env::temp_dir().join(format!("fuzz-vgg16-{}.pth", std::process::id()));
    if std::fs::write(&path, data).is_ok() {
        let _ = candle_core::pickle::read_all(&path);
    }
});
