//! Fuzz target: a `.pth` (PyTorch zip + pickle) file as `--vgg16` reads it: the guard
//! `convposecnn::vgg16_file::check_pth` first, then candle's pickle reader only on files the guard
//! accepts. Neither may panic or allocate beyond `-malloc_limit_mb`, and on an accepted file
//! candle must find exactly the tensors the guard checked and load them all.
#![no_main]

use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    // The readers take a path; each fuzzing process writes its own file.
    let path = std::env::temp_dir().join(format!("fuzz-vgg16-{}.pth", std::process::id()));
    if std::fs::write(&path, data).is_err() {
        return;
    }
    let Ok(checked) = convposecnn::vgg16_file::check_pth(&path) else {
        return;
    };
    let infos = candle_core::pickle::read_pth_tensor_info(&path, false, None)
        .expect("candle reads the tensor records of a file the guard accepts");
    for info in &infos {
        let size = info.dtype.size_in_bytes();
        assert!(
            checked.iter().any(|t| t.name == info.name
                && t.dtype == info.dtype
                && t.dims == info.layout.dims()
                && t.stride == info.layout.stride()
                && t.offset * size == info.layout.start_offset()
                && t.entry == info.path),
            "candle reads a tensor the guard did not check: {info:?}, checked {checked:?}"
        );
    }
    let tensors =
        candle_core::pickle::read_all(&path).expect("candle loads a file the guard accepts");
    for (name, tensor) in &tensors {
        assert!(
            checked
                .iter()
                .any(|t| &t.name == name && t.dims == tensor.dims()),
            "candle loaded `{name}` {:?}, which the guard did not check",
            tensor.dims()
        );
    }
});
