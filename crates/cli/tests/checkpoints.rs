//! Damaged, diverged and mismatched weights: NaN in a checkpoint, network outputs that overflow, a
//! segmentation with no object, a checkpoint of another preset or with a wrong tensor, and VGG16
//! files that are not VGG16 weights.

use crate::common::{
    Safetensors, arg, assert_clean_failure, assert_no_results, first_frame, frame_file, json, run,
    small_dataset, train_small,
};
use serde_json::Value;
use std::path::{Path, PathBuf};

/// An untrained small-preset run folder in `dir` (`train --iters 0`).
fn untrained_run(dir: &Path) -> PathBuf {
    let run = dir.join("run");
    train_small(small_dataset(), &run, "0", &[]);
    run
}

/// Rewrites the run's checkpoint with `edit` applied.
fn edit_checkpoint(run: &Path, edit: impl FnOnce(&mut Safetensors)) -> PathBuf {
    let path = run.join("checkpoint.safetensors");
    let mut file = Safetensors::read(&path);
    edit(&mut file);
    file.write(&path);
    path
}

fn eval_args<'a>(run: &'a Path, out: &'a Path) -> Vec<&'a str> {
    vec![
        "eval",
        "--data",
        arg(small_dataset()),
        "--checkpoint",
        arg(run),
        "--agg",
        "markley,wransac(0.2)",
        "--no-timings",
        "--out",
        arg(out),
    ]
}

/// The first keyframe's colour image.
fn keyframe_image() -> PathBuf {
    let data = small_dataset();
    frame_file(data, &first_frame(data, "keyframe"), "-color.png")
}

fn infer_args<'a>(run: &'a Path, image: &'a Path, out: &'a Path) -> Vec<&'a str> {
    vec![
        "infer",
        "--checkpoint",
        arg(run),
        "--image",
        arg(image),
        "--out",
        arg(out),
    ]
}

/// Runs `args`, which must succeed; returns its stderr.
fn succeeds(args: &[&str]) -> String {
    let out = run(args);
    let stderr = String::from_utf8_lossy(&out.stderr).into_owned();
    assert!(out.status.success(), "convposecnn {args:?}: {stderr}");
    assert!(!stderr.contains("panicked"), "{stderr}");
    stderr
}

/// The `report.json` fields that are null, as documented, when nothing is detected (the mean
/// translation error) or a dense figure's pixel set is empty (no finite quaternion, or a small
/// object that is all boundary).
const NULLABLE_WITHOUT_POSES: [&str; 4] = [
    "mean_translation_error_m",
    "norm_error_spearman",
    "norm_boundary",
    "norm_interior",
];

/// Fails if the JSON holds a null anywhere but under the keys in `nullable` (serde writes NaN and
/// infinities as null, so this is also the check that no value is NaN).
fn assert_no_null(v: &Value, nullable: &[&str], at: &str) {
    match v {
        Value::Null => assert!(
            nullable.iter().any(|k| at.ends_with(k)),
            "null (a NaN?) at {at}"
        ),
        Value::Array(items) => {
            for (i, item) in items.iter().enumerate() {
                assert_no_null(item, nullable, &format!("{at}[{i}]"));
            }
        }
        Value::Object(map) => {
            for (k, item) in map {
                assert_no_null(item, nullable, &format!("{at}.{k}"));
            }
        }
        Value::Number(n) => assert!(n.as_f64().is_some_and(f64::is_finite), "{at} = {n}"),
        Value::Bool(_) | Value::String(_) => {}
    }
}

/// A complete report of an evaluation with no detection: every AUC 0, nothing NaN, no BOP row.
fn assert_empty_report(out: &Path) {
    let text = std::fs::read_to_string(out.join("report.json")).unwrap();
    assert!(!text.contains("NaN") && !text.contains("inf"), "{text}");
    let report = json(&out.join("report.json"));
    assert_no_null(&report, &NULLABLE_WITHOUT_POSES, "report");
    assert_eq!(report["frames"], 2);
    assert!(report["instances"].as_u64().unwrap() > 0);
    assert_eq!(report["segmentation_iou"].as_f64(), Some(0.0));
    for m in report["methods"].as_array().unwrap() {
        for key in ["auc_add", "auc_adds", "rot_auc_add", "rot_auc_adds"] {
            assert_eq!(m[key].as_f64(), Some(0.0), "{key}: {m}");
        }
        assert!(m["mean_translation_error_m"].is_null(), "{m}");
    }
    let bop = std::fs::read_to_string(out.join("convposecnn_data-keyframe.csv")).unwrap();
    assert_eq!(bop, "scene_id,im_id,obj_id,score,R,t,time\n");
    let curves = std::fs::read_to_string(out.join("curves.csv")).unwrap();
    assert!(!curves.contains("NaN"), "curves.csv holds NaN");
}

/// `poses.json` of an image with no detection.
fn assert_no_poses(out: &Path) {
    let poses = json(&out.join("poses.json"));
    assert_no_null(&poses, &[], "poses");
    assert_eq!(poses["poses"].as_array().map(Vec::len), Some(0), "{poses}");
}

#[test]
fn a_checkpoint_with_nan_weights_is_refused_by_name() {
    let tmp = tempfile::tempdir().unwrap();
    let run = untrained_run(tmp.path());
    let checkpoint = edit_checkpoint(&run, |f| {
        f.map_f32(
            "features.5.weight",
            |i, v| if i == 7 { f32::NAN } else { v },
        )
    });
    let needles = [
        arg(&checkpoint),
        "non-finite weights",
        "`features.5.weight`",
    ];
    let out = tmp.path().join("report");
    assert_clean_failure(&eval_args(&run, &out), &needles);
    assert_no_results(&out);
    let image = keyframe_image();
    let out = tmp.path().join("infer");
    assert_clean_failure(&infer_args(&run, &image, &out), &needles);
    assert!(!out.exists());

    // An infinity is refused the same way, and so is resuming from such a checkpoint.
    edit_checkpoint(&run, |f| {
        f.map_f32("features.5.weight", |i, v| if i == 7 { 0.5 } else { v });
        f.map_f32("conv_score.bias", |i, v| {
            if i == 3 { f32::NEG_INFINITY } else { v }
        });
    });
    let before = std::fs::read(&checkpoint).unwrap();
    assert_clean_failure(
        &[
            "train",
            "--data",
            arg(small_dataset()),
            "--out",
            arg(&run),
            "--iters",
            "1",
            "--resume",
        ],
        &[arg(&checkpoint), "non-finite weights", "`conv_score.bias`"],
    );
    assert_eq!(std::fs::read(&checkpoint).unwrap(), before);
}

#[test]
fn overflowing_network_outputs_give_no_poses_and_a_warning() {
    let tmp = tempfile::tempdir().unwrap();
    let run = untrained_run(tmp.path());
    // Finite weights whose products overflow: every pixel is class 2, and every dense
    // quaternion is infinite or NaN.
    edit_checkpoint(&run, |f| {
        f.map_f32("conv_score.bias", |i, _| if i == 2 { 1e3 } else { -1e3 });
        f.map_f32("conv_quat_score.weight", |_, _| 3e38);
    });
    let warned = |stderr: &str| {
        let warnings: Vec<&str> = stderr
            .lines()
            .filter(|l| l.starts_with("warning:"))
            .collect();
        assert!(
            !warnings.is_empty() && warnings.iter().all(|w| w.contains("NaN or infinite")),
            "{stderr}"
        );
        assert!(!stderr.lines().any(|l| l.starts_with("error")), "{stderr}");
    };
    let out = tmp.path().join("report");
    warned(&succeeds(&eval_args(&run, &out)));
    let report = json(&out.join("report.json"));
    assert!(
        report["segmentation_iou"].as_f64().unwrap() > 0.0,
        "the class-2 segmentation overlaps the ground truth: {report}"
    );
    // No dense quaternion is finite, so the dense diagnostics have nothing to average.
    assert_no_null(&report, &NULLABLE_WITHOUT_POSES, "report");
    assert_eq!(report["dense"]["spearman_pixels"], 0, "{report}");
    let bop = std::fs::read_to_string(out.join("convposecnn_data-keyframe.csv")).unwrap();
    assert_eq!(bop.lines().count(), 1, "no pose: {bop}");

    let image = keyframe_image();
    let out = tmp.path().join("infer");
    warned(&succeeds(&infer_args(&run, &image, &out)));
    assert_no_poses(&out);
}

#[test]
fn a_segmentation_with_no_object_gives_zero_detections_and_a_valid_report() {
    let tmp = tempfile::tempdir().unwrap();
    let run = untrained_run(tmp.path());
    // Background wins every pixel by a wide, finite margin.
    edit_checkpoint(&run, |f| {
        f.map_f32("conv_score.bias", |i, _| if i == 0 { 1e3 } else { -1e3 })
    });
    let out = tmp.path().join("report");
    let stderr = succeeds(&eval_args(&run, &out));
    assert!(stderr.trim().is_empty(), "nothing to warn about: {stderr}");
    assert_empty_report(&out);
    let md = std::fs::read_to_string(out.join("report.md")).unwrap();
    assert!(!md.contains("NaN"), "{md}");

    let image = keyframe_image();
    let out = tmp.path().join("infer");
    succeeds(&infer_args(&run, &image, &out));
    assert_no_poses(&out);
}

#[test]
fn a_checkpoint_of_another_preset_is_refused_naming_both_presets() {
    let tmp = tempfile::tempdir().unwrap();
    let run = untrained_run(tmp.path());
    // run.json records the preset the network is built with; the checkpoint records its own.
    let run_json = run.join("run.json");
    let mut config = json(&run_json);
    assert_eq!(config["preset"], "small");
    config["preset"] = "full".into();
    std::fs::write(&run_json, serde_json::to_vec_pretty(&config).unwrap()).unwrap();
    let out = tmp.path().join("report");
    assert_clean_failure(
        &eval_args(&run, &out),
        &[
            arg(&run.join("checkpoint.safetensors")),
            "holds the `small` network",
            arg(&run_json),
            "says preset `full`",
        ],
    );
    assert_no_results(&out);
}

#[test]
fn a_checkpoint_missing_or_misshaping_a_tensor_is_refused_by_name() {
    let tmp = tempfile::tempdir().unwrap();
    let run = untrained_run(tmp.path());
    let checkpoint = edit_checkpoint(&run, |f| {
        // Renamed: the model's `conv_score.weight` is missing.
        let entry = f.header.remove("conv_score.weight").unwrap();
        f.header.insert("conv_score.w".into(), entry);
        // Transposed shape, same byte count.
        f.header["conv_vertex_score.weight"]["shape"] = serde_json::json!([32, 66, 1, 1]);
    });
    let out = tmp.path().join("report");
    assert_clean_failure(
        &eval_args(&run, &out),
        &[
            arg(&checkpoint),
            "missing [conv_score.weight]",
            "conv_vertex_score.weight: expected [66, 32, 1, 1], got [32, 66, 1, 1]",
        ],
    );
    assert_no_results(&out);
}

#[test]
fn files_that_are_not_vgg16_weights_are_refused_listing_what_is_wrong() {
    let tmp = tempfile::tempdir().unwrap();
    let mut x = 0x9e37_79b9_u32;
    let noise: Vec<u8> = (0..4096)
        .map(|_| {
            x ^= x << 13;
            x ^= x >> 17;
            x ^= x << 5;
            x as u8
        })
        .collect();
    let train = |weights: &Path, needles: &[&str]| {
        let run = tmp.path().join("run");
        assert_clean_failure(
            &[
                "train",
                "--data",
                arg(small_dataset()),
                "--out",
                arg(&run),
                "--iters",
                "1",
                "--vgg16",
                arg(weights),
            ],
            needles,
        );
        assert!(!run.exists(), "a refused backbone leaves no run folder");
    };
    for name in ["vgg16.pth", "vgg16.safetensors"] {
        let path = tmp.path().join(name);
        std::fs::write(&path, &noise).unwrap();
        train(
            &path,
            &[&format!("reading VGG16 weights {}", path.display())],
        );
    }
    // A well-formed safetensors file of the paper's VGG16 widths for conv1_1 only, and a
    // classifier tensor the backbone has no use for; the small preset is a quarter as wide.
    let path = tmp.path().join("partial.safetensors");
    Safetensors::from_f32(&[
        ("features.0.weight", &[64, 3, 3, 3], vec![0.1; 64 * 27]),
        ("classifier.0.weight", &[4, 4], vec![0.0; 16]),
    ])
    .write(&path);
    train(
        &path,
        &[
            arg(&path),
            "missing [features.0.bias, features.2.weight",
            "mis-shaped [features.0.weight: expected [16, 3, 3, 3], got [64, 3, 3, 3]]",
        ],
    );
    // Non-finite backbone weights are refused too.
    let path = tmp.path().join("nan.safetensors");
    Safetensors::from_f32(&[("features.0.weight", &[16, 3, 3, 3], vec![f32::NAN; 16 * 27])])
        .write(&path);
    train(
        &path,
        &[arg(&path), "non-finite weights", "`features.0.weight`"],
    );
}

/// torchvision's VGG16 convs (`features.N`) at their real widths, He-uniform from a fixed
/// sequence: a stand-in for the ImageNet file, which no test may download.
fn full_width_vgg16(path: &Path) {
    let widths = [
        64, 64, 128, 128, 256, 256, 256, 512, 512, 512, 512, 512, 512,
    ];
    let indices = [0, 2, 5, 7, 10, 12, 14, 17, 19, 21, 24, 26, 28];
    let mut x = 0x2545_f491_u32;
    let mut tensors = Vec::new();
    let mut cin = 3;
    for (index, cout) in indices.into_iter().zip(widths) {
        let bound = (6.0 / (9.0 * cin as f32)).sqrt();
        let weights: Vec<f32> = (0..cout * cin * 9)
            .map(|_| {
                x ^= x << 13;
                x ^= x >> 17;
                x ^= x << 5;
                (x as f32 / u32::MAX as f32 * 2.0 - 1.0) * bound
            })
            .collect();
        tensors.push((
            format!("features.{index}.weight"),
            vec![cout, cin, 3, 3],
            weights,
        ));
        tensors.push((
            format!("features.{index}.bias"),
            vec![cout],
            vec![0.0; cout],
        ));
        cin = cout;
    }
    let named: Vec<(&str, &[usize], Vec<f32>)> = tensors
        .iter()
        .map(|(n, s, v)| (n.as_str(), s.as_slice(), v.clone()))
        .collect();
    Safetensors::from_f32(&named).write(path);
}

#[test]
fn the_paper_recipe_trains_the_full_network_from_vgg16_and_records_its_departures() {
    if !crate::common::run_slow_tests("the paper recipe") {
        return;
    }
    let tmp = tempfile::tempdir().unwrap();
    let weights = tmp.path().join("vgg16.safetensors");
    full_width_vgg16(&weights);
    let run_dir = tmp.path().join("run");
    // The recipe fixes the length; the time limit of 0 stops it after its first step.
    let out = run(&[
        "train",
        "--data",
        arg(small_dataset()),
        "--out",
        arg(&run_dir),
        "--recipe",
        "paper",
        "--vgg16",
        arg(&weights),
        "--time-limit-min",
        "0",
    ]);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{stderr}");
    assert!(
        stderr.contains("--recipe paper departs from the paper here: synthetic frames are composited onto procedural textures"),
        "{stderr}"
    );
    let config = json(&run_dir.join("run.json"));
    assert_eq!(config["preset"], "full");
    assert_eq!(config["lr"], 0.001);
    assert_eq!(config["batch"], 2);
    assert_eq!(config["syn_ratio"], 0.8);
    assert_eq!(config["warmup_steps"], 0);
    assert_eq!(config["max_grad_norm"], Value::Null);
    assert_eq!(config["recipe"], "paper");
    assert!(
        config["recipe_departures"][0]
            .as_str()
            .is_some_and(|d| d.contains("procedural textures")),
        "{config}"
    );
    let steps = crate::common::train_losses(&run_dir);
    assert_eq!(steps.len(), 1, "{steps:?}");
    assert!(steps[0].1.is_finite());
}
