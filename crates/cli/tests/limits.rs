//! Inputs that would take unbounded memory or time: huge images, network sizes and batches, and
//! intrinsics or poses that project a box's corners far outside the picture.

use crate::common::{
    arg, assert_clean_failure, first_frame, frame_file, json, small_dataset, train_small,
};
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

/// Longer than any of these commands takes on a loaded machine; a hang ends the test here.
const DEADLINE: Duration = Duration::from_secs(600);

/// Runs `convposecnn args`, killing it and failing the test if it runs past [`DEADLINE`]; fails
/// unless it succeeds without a panic. Returns stderr.
fn succeeds_in_time(args: &[&str]) -> String {
    let mut child = std::process::Command::new(env!("CARGO_BIN_EXE_convposecnn"))
        .args(args)
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .expect("the binary starts");
    let started = Instant::now();
    while child
        .try_wait()
        .expect("the child can be waited for")
        .is_none()
    {
        if started.elapsed() > DEADLINE {
            child.kill().expect("the child can be killed");
            child.wait().expect("the killed child is reaped");
            panic!("convposecnn {args:?} still ran after {DEADLINE:?}");
        }
        std::thread::sleep(Duration::from_millis(100));
    }
    let out = child.wait_with_output().expect("the child's output");
    let stderr = String::from_utf8_lossy(&out.stderr).into_owned();
    assert!(
        !stderr.contains("panicked"),
        "convposecnn {args:?}: {stderr}"
    );
    assert!(out.status.success(), "convposecnn {args:?}: {stderr}");
    stderr
}

/// An untrained small-preset run folder in `dir`.
fn untrained_run(dir: &Path) -> PathBuf {
    let run = dir.join("run");
    train_small(small_dataset(), &run, "0", &[]);
    run
}

/// CRC-32 (ISO-HDLC, as PNG uses) of `bytes`.
fn crc32(bytes: &[u8]) -> u32 {
    let mut crc = !0u32;
    for &b in bytes {
        crc ^= u32::from(b);
        for _ in 0..8 {
            crc = if crc & 1 == 1 {
                (crc >> 1) ^ 0xEDB8_8320
            } else {
                crc >> 1
            };
        }
    }
    !crc
}

/// A PNG file of a few dozen bytes whose header says `width`×`height` 8-bit RGB; its image data is an
/// empty zlib stream, so only a decoder that trusts the header and allocates first gets far.
fn png_header_only(width: u32, height: u32) -> Vec<u8> {
    let chunk = |kind: &[u8; 4], data: &[u8]| {
        let mut c = (data.len() as u32).to_be_bytes().to_vec();
        let mut body = kind.to_vec();
        body.extend_from_slice(data);
        c.extend_from_slice(&body);
        c.extend_from_slice(&crc32(&body).to_be_bytes());
        c
    };
    let mut ihdr = width.to_be_bytes().to_vec();
    ihdr.extend_from_slice(&height.to_be_bytes());
    ihdr.extend_from_slice(&[8, 2, 0, 0, 0]);
    let mut png = b"\x89PNG\r\n\x1a\n".to_vec();
    png.extend(chunk(b"IHDR", &ihdr));
    png.extend(chunk(
        b"IDAT",
        &[0x78, 0x9c, 0x03, 0x00, 0x00, 0x00, 0x00, 0x01],
    ));
    png.extend(chunk(b"IEND", &[]));
    png
}

fn infer_args<'a>(
    run: &'a Path,
    image: &'a Path,
    out: &'a Path,
    extra: &[&'a str],
) -> Vec<&'a str> {
    let mut args = vec![
        "infer",
        "--checkpoint",
        arg(run),
        "--image",
        arg(image),
        "--out",
        arg(out),
    ];
    args.extend_from_slice(extra);
    args
}

#[test]
fn an_image_above_100_megapixels_is_refused_from_its_header_naming_file_and_size() {
    let tmp = tempfile::tempdir().unwrap();
    let run = untrained_run(tmp.path());
    for (w, h, size) in [
        (12_000, 10_000, "12000x10000, 120.0 megapixels"),
        (100_000, 100_000, "100000x100000, 10000.0 megapixels"),
    ] {
        let image = tmp.path().join(format!("huge-{w}.png"));
        std::fs::write(&image, png_header_only(w, h)).unwrap();
        let out = tmp.path().join("out");
        assert_clean_failure(
            &infer_args(&run, &image, &out, &[]),
            &[arg(&image), size, "above 100 megapixels"],
        );
        assert!(!out.join("poses.json").exists());
    }
}

#[test]
fn a_large_image_is_shrunk_to_the_network_input_with_its_intrinsics() {
    if !crate::common::run_slow_tests(
        "a_large_image_is_shrunk_to_the_network_input_with_its_intrinsics",
    ) {
        return;
    }
    let tmp = tempfile::tempdir().unwrap();
    let run = untrained_run(tmp.path());
    // 48 MB of black pixels, a few hundred kB as PNG.
    let image = tmp.path().join("large.png");
    image::GrayImage::new(8000, 6000).save(&image).unwrap();
    let out = tmp.path().join("out");
    succeeds_in_time(&infer_args(
        &run,
        &image,
        &out,
        &["--intrinsics", "8000,8000,3999.5,2999.5"],
    ));
    let poses = json(&out.join("poses.json"));
    assert_eq!(poses["image_size_px"], serde_json::json!([8000, 6000]));
    assert_eq!(poses["network_size_px"], serde_json::json!([640, 480]));
    assert_eq!(
        poses["image_intrinsics"],
        serde_json::json!([8000.0, 8000.0, 3999.5, 2999.5])
    );
    // Scaled by 640/8000 = 0.08 about pixel centres: the centre pixel stays the centre pixel.
    let k: Vec<f64> = poses["intrinsics"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_f64().unwrap())
        .collect();
    for (got, want) in k.iter().zip([640.0, 640.0, 319.5, 239.5]) {
        assert!((got - want).abs() < 1e-3, "{k:?}");
    }
    // The network-size pictures, with a legend or colour scale below.
    for picture in ["boxes", "angular_error", "quat_norm"] {
        let png = image::open(out.join(format!("{picture}.png"))).unwrap();
        assert_eq!(png.width(), 640, "{picture}");
        assert!(png.height() > 480, "{picture}");
    }

    // A smaller --max-size shrinks further; a portrait image keeps its orientation.
    let portrait = tmp.path().join("portrait.png");
    image::GrayImage::new(600, 800).save(&portrait).unwrap();
    let out = tmp.path().join("portrait");
    succeeds_in_time(&infer_args(
        &run,
        &portrait,
        &out,
        &["--max-size", "160x120"],
    ));
    let poses = json(&out.join("poses.json"));
    assert_eq!(poses["network_size_px"], serde_json::json!([120, 160]));
}

#[test]
fn network_sizes_and_batches_beyond_the_limits_are_refused_stating_the_limit() {
    assert_clean_failure(
        &["bench", "--width", "100000"],
        &["100000x480", "1 to 4096 pixels"],
    );
    assert_clean_failure(
        &[
            "bench", "--width", "64", "--height", "48", "--batch", "100000",
        ],
        &["batch `100000`", "1 to 64 images"],
    );
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("out");
    assert_clean_failure(
        &[
            "infer",
            "--checkpoint",
            "c",
            "--image",
            "i.png",
            "--max-size",
            "100000x480",
            "--out",
            arg(&out),
        ],
        &["100000x480", "4096"],
    );
}

#[test]
fn intrinsics_out_of_range_are_refused_naming_them_and_huge_ones_draw_at_once() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("out");
    let data = small_dataset();
    let image = frame_file(data, &first_frame(data, "keyframe"), "-color.png");
    // Finite in f64 but not in the f32 they are used in; a negative focal length reaches the range
    // check instead of being taken for an option.
    for (k, reason) in [
        ("1e308,1e308,80,64", "finite in single precision"),
        ("-100,100,80,64", "focal lengths must be positive"),
    ] {
        let args = [
            "infer",
            "--checkpoint",
            "c",
            "--image",
            arg(&image),
            "--intrinsics",
            k,
            "--out",
            arg(&out),
        ];
        assert_clean_failure(&args, &[k, reason]);
    }

    // Focal lengths of 10³⁰ pixels project the ground-truth boxes (the keyframe has a meta file)
    // about 10²⁸ pixels away; the drawer used to step through them pixel by pixel. A negative
    // principal point is a valid camera.
    let run = untrained_run(tmp.path());
    for k in ["1e30,1e30,80,64", "100,100,-80,64"] {
        let out = tmp.path().join(format!("infer-{k}"));
        succeeds_in_time(&infer_args(&run, &image, &out, &["--intrinsics", k]));
        let poses = json(&out.join("poses.json"));
        assert!(poses["poses"].is_array(), "{poses}");
        // The 160×128 picture enlarged ×3, with its legend below.
        let boxes = image::open(out.join("boxes.png")).unwrap();
        assert_eq!(boxes.width(), 480);
        assert!(boxes.height() > 3 * 128);
    }
}

#[test]
fn infer_refuses_to_write_a_picture_over_its_own_input() {
    let tmp = tempfile::tempdir().unwrap();
    let run = untrained_run(tmp.path());
    let data = small_dataset();
    let id = first_frame(data, "keyframe");
    let out = tmp.path().join("pictures");
    std::fs::create_dir_all(&out).unwrap();
    // The input image sits in --out under the name of an output.
    let image = out.join("boxes.png");
    std::fs::copy(frame_file(data, &id, "-color.png"), &image).unwrap();
    let before = std::fs::read(&image).unwrap();
    assert_clean_failure(
        &infer_args(&run, &image, &out, &[]),
        &[arg(&image), "is one of infer's inputs"],
    );
    assert_eq!(std::fs::read(&image).unwrap(), before);
    assert!(!out.join("poses.json").exists());
}
