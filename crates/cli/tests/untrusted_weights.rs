//! `--vgg16` `.pth` files that claim more than they hold: refused, naming the file, before
//! candle's pickle reader allocates for the claim; well-formed files still load.

use crate::common::{
    Safetensors, arg, assert_clean_failure, small_dataset, strs, train_small, train_small_args,
};
use convposecnn::vgg16_file::testing::{Record, pth, pth_f32, stored_zip};
use std::path::Path;

/// The input the `vgg16_pth` fuzzer kept: its `data.pkl` holds a BINUNICODE whose u32 length
/// claims 796,156,777 bytes, which candle 0.11 allocated before reading.
fn known_input() -> &'static Path {
    Path::new(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../fuzz/known/vgg16_pth-oom-binunicode.pth"
    ))
}

/// `convposecnn args` with at most 2 GiB of address space and one worker thread (so that the
/// allocator's per-thread arenas stay few), through `sh -c 'ulimit -v …'`.
fn run_with_2_gib(args: &[&str]) -> std::process::Output {
    std::process::Command::new("sh")
        .arg("-c")
        .arg("ulimit -v 2097152; exec \"$@\"")
        .arg("sh")
        .arg(env!("CARGO_BIN_EXE_convposecnn"))
        .args(args)
        .env("RAYON_NUM_THREADS", "1")
        .env("MALLOC_ARENA_MAX", "1")
        .output()
        .expect("sh starts")
}

#[test]
fn a_pth_that_claims_more_than_it_holds_is_refused_before_candle_allocates_the_claim() {
    let tmp = tempfile::tempdir().unwrap();
    let run = tmp.path().join("run");
    let train =
        |weights: &Path| train_small_args(small_dataset(), &run, "1", &["--vgg16", arg(weights)]);

    // The fuzzer's input, as it was found.
    let known = tmp.path().join("vgg16.pth");
    std::fs::copy(known_input(), &known).unwrap();
    let started = std::time::Instant::now();
    assert_clean_failure(
        &strs(&train(&known)),
        &[
            &format!("reading VGG16 weights {}", known.display()),
            "`seed-state-dict/data.pkl` claims a 796156777-byte string (BINUNICODE) at byte 34, \
             but 218 bytes remain",
        ],
    );
    assert!(started.elapsed().as_secs() < 60, "{:?}", started.elapsed());
    assert!(!run.exists(), "a refused backbone leaves no run folder");

    // A 4 GiB string claimed in 8 bytes of pickle, with 2 GiB of address space: candle's
    // reader would abort the process for want of memory; the guard refuses it first.
    let four_gib = tmp.path().join("four-gib.pth");
    let mut pickle = b"\x80\x02X\xff\xff\xff\xff".to_vec();
    pickle.resize(4096, b'.');
    std::fs::write(&four_gib, stored_zip(&[("four-gib/data.pkl", &pickle)])).unwrap();
    let args = train(&four_gib);
    let out = run_with_2_gib(&strs(&args));
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{stderr}");
    let errors: Vec<&str> = stderr.lines().filter(|l| l.starts_with("error:")).collect();
    assert_eq!(errors.len(), 1, "{stderr}");
    assert!(
        errors[0].contains(&format!(
            "reading VGG16 weights {}: `four-gib/data.pkl` claims a 4294967295-byte string \
             (BINUNICODE) at byte 2, but 4089 bytes remain",
            four_gib.display()
        )),
        "{stderr}"
    );
    assert!(!run.exists());

    // A tensor record of three arguments where `_rebuild_tensor_v2` takes six: candle's
    // `Vec::remove(3)` panicked on it.
    let short = tmp.path().join("short-record.pth");
    let pickle =
        b"\x80\x02}X\x01\x00\x00\x00wctorch._utils\n_rebuild_tensor_v2\n(K\x00K\x00K\x00tRs.";
    std::fs::write(&short, stored_zip(&[("short-record/data.pkl", pickle)])).unwrap();
    assert_clean_failure(
        &strs(&train(&short)),
        &[
            arg(&short),
            "`short-record/data.pkl` gives tensor `w` a record candle cannot read: \
             _rebuild_tensor_v2 takes fewer than 4 arguments",
        ],
    );
    assert!(!run.exists());

    // A well-formed file whose one tensor claims a shape far larger than its 24-byte storage.
    let huge = tmp.path().join("huge-shape.pth");
    let record = Record {
        name: "features.0.weight",
        class: "FloatStorage",
        key: "0",
        numel: 6,
        offset: 0,
        dims: &[16, 3, 10_000, 10_000],
        stride: &[300_000_000, 100_000_000, 10_000, 1],
    };
    std::fs::write(&huge, pth("huge-shape", &[record], &[("0", &[0u8; 24])])).unwrap();
    assert_clean_failure(
        &strs(&train(&huge)),
        &[
            arg(&huge),
            "`huge-shape/data.pkl` gives tensor `features.0.weight` the shape [16, 3, 10000, \
             10000] of F32 from element 0 of `huge-shape/data/0`, 19200000000 bytes, but \
             `huge-shape/data/0` holds 24 bytes",
        ],
    );
    assert!(!run.exists());
}

/// The small preset's VGG16 convolutions: torchvision index, input and output channels.
const SMALL_VGG16: [(usize, usize, usize); 13] = [
    (0, 3, 16),
    (2, 16, 16),
    (5, 16, 32),
    (7, 32, 32),
    (10, 32, 64),
    (12, 64, 64),
    (14, 64, 64),
    (17, 64, 128),
    (19, 128, 128),
    (21, 128, 128),
    (24, 128, 128),
    (26, 128, 128),
    (28, 128, 128),
];

#[test]
fn a_well_formed_pth_passes_the_guard_and_its_weights_reach_the_checkpoint() {
    let tmp = tempfile::tempdir().unwrap();
    let mut tensors: Vec<(String, Vec<u64>, Vec<f32>)> = Vec::new();
    for (index, cin, cout) in SMALL_VGG16 {
        let n = cout * cin * 9;
        let weight = (0..n).map(|i| ((i % 13) as f32 - 6.0) * 1e-3).collect();
        tensors.push((
            format!("features.{index}.weight"),
            vec![cout as u64, cin as u64, 3, 3],
            weight,
        ));
        tensors.push((
            format!("features.{index}.bias"),
            vec![cout as u64],
            vec![0.01; cout],
        ));
    }
    // A classifier tensor the backbone has no use for, as torchvision's file holds.
    tensors.push(("classifier.6.bias".into(), vec![10], vec![0.0; 10]));
    let views: Vec<(&str, &[u64], &[f32])> = tensors
        .iter()
        .map(|(n, d, v)| (n.as_str(), d.as_slice(), v.as_slice()))
        .collect();
    let weights = tmp.path().join("vgg16-small.pth");
    std::fs::write(&weights, pth_f32("vgg16-small", &views)).unwrap();

    let run = tmp.path().join("run");
    train_small(small_dataset(), &run, "0", &["--vgg16", arg(&weights)]);
    let checkpoint = Safetensors::read(&run.join("checkpoint.safetensors"));
    let entry = &checkpoint.header["features.0.weight"];
    assert_eq!(entry["shape"], serde_json::json!([16, 3, 3, 3]));
    let start = entry["data_offsets"][0].as_u64().unwrap() as usize;
    let stored: Vec<f32> = checkpoint.data[start..start + 16 * 27 * 4]
        .chunks_exact(4)
        .map(|c| f32::from_le_bytes(c.try_into().unwrap()))
        .collect();
    assert_eq!(stored, tensors[0].2);
}
