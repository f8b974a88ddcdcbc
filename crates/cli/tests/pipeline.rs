//! Every subcommand on tiny data: synth, train (untrained, resumed), eval (network and oracle), infer and bench.

use crate::common::{arg, full_resolution_dataset, json, run_ok, small_dataset, train_losses};
use serde_json::Value;
use std::path::Path;

fn keys(v: &Value) -> Vec<String> {
    let mut k: Vec<String> = v.as_object().expect("an object").keys().cloned().collect();
    k.sort();
    k
}

fn sorted(names: &[&str]) -> Vec<String> {
    let mut k: Vec<String> = names.iter().map(|s| s.to_string()).collect();
    k.sort();
    k
}

/// `report.json` has exactly the documented schema, with AUCs in percent.
fn check_report_schema(report: &Value) {
    assert_eq!(
        keys(report),
        sorted(&[
            "frames",
            "instances",
            "segmentation_iou",
            "methods",
            "dense"
        ])
    );
    check_dense_schema(&report["dense"]);
    assert!(report["frames"].as_u64().unwrap() > 0);
    assert!(report["instances"].as_u64().unwrap() > 0);
    assert!(report["segmentation_iou"].as_f64().is_some());
    for m in report["methods"].as_array().unwrap() {
        assert_eq!(
            keys(m),
            sorted(&[
                "name",
                "auc_add",
                "auc_adds",
                "rot_auc_add",
                "rot_auc_adds",
                "nonsym_auc_add",
                "sym_auc_adds",
                "mean_translation_error_m",
                "per_class"
            ])
        );
        for key in ["auc_add", "auc_adds", "rot_auc_add", "rot_auc_adds"] {
            let v = m[key].as_f64().unwrap();
            assert!((0.0..=100.0).contains(&v), "{key} = {v}");
        }
        // NonSymC and SymC are null when no class of their group is in the split.
        for key in ["nonsym_auc_add", "sym_auc_adds"] {
            let v = &m[key];
            assert!(
                v.is_null() || v.as_f64().is_some_and(|v| (0.0..=100.0).contains(&v)),
                "{key} = {v}"
            );
        }
        for c in m["per_class"].as_array().unwrap() {
            assert_eq!(
                keys(c),
                sorted(&["class_id", "name", "instances", "auc_add", "auc_adds"])
            );
            assert!((1..=21).contains(&c["class_id"].as_u64().unwrap()));
        }
    }
}

/// `report.json`'s `dense` object: pixel counts that add up, a correlation in [−1, 1] or `null`,
/// mean norms that are non-negative numbers or `null` exactly when their pixel set is empty.
fn check_dense_schema(dense: &Value) {
    assert_eq!(
        keys(dense),
        sorted(&[
            "pixels",
            "norm_error_spearman",
            "spearman_pixels",
            "norm_boundary",
            "boundary_pixels",
            "norm_interior",
            "interior_pixels",
            "boundary_radius_px",
            "per_class"
        ]),
        "{dense}"
    );
    let per_class = dense["per_class"].as_array().expect("per_class is a list");
    let class_pixels: u64 = per_class
        .iter()
        .map(|c| {
            assert_eq!(
                keys(c),
                sorted(&[
                    "class_id",
                    "name",
                    "pixels",
                    "norm_error_spearman",
                    "norm_boundary",
                    "norm_interior"
                ]),
                "{c}"
            );
            let rho = &c["norm_error_spearman"];
            assert!(
                rho.is_null() || rho.as_f64().is_some_and(|r| (-1.0..=1.0).contains(&r)),
                "{c}"
            );
            c["pixels"].as_u64().expect("a pixel count")
        })
        .sum();
    assert_eq!(class_pixels, dense["pixels"].as_u64().unwrap(), "{dense}");
    let count = |key: &str| {
        dense[key]
            .as_u64()
            .unwrap_or_else(|| panic!("{key}: {dense}"))
    };
    assert_eq!(dense["boundary_radius_px"], 3);
    assert!(count("boundary_pixels") + count("interior_pixels") <= count("pixels"));
    assert!(count("spearman_pixels") <= count("pixels"));
    let rho = &dense["norm_error_spearman"];
    assert!(
        rho.is_null() || rho.as_f64().is_some_and(|r| (-1.0..=1.0).contains(&r)),
        "{dense}"
    );
    for (norm, pixels) in [
        ("norm_boundary", "boundary_pixels"),
        ("norm_interior", "interior_pixels"),
    ] {
        match dense[norm].as_f64() {
            Some(v) => assert!(v >= 0.0 && count(pixels) > 0, "{dense}"),
            None => assert!(dense[norm].is_null() && count(pixels) == 0, "{dense}"),
        }
    }
}

fn train(data: &Path, out: &Path, iters: &str, extra: &[&str]) -> String {
    let mut args = vec![
        "train",
        "--data",
        arg(data),
        "--out",
        arg(out),
        "--iters",
        iters,
        "--val-every",
        "2",
        "--val-frames",
        "2",
        "--checkpoint-every",
        "2",
        "--seed",
        "5",
    ];
    args.extend_from_slice(extra);
    run_ok(&args)
}

#[test]
fn train_resume_eval_infer_and_bench_work_end_to_end() {
    if !crate::common::run_slow_tests("train_resume_eval_infer_and_bench_work_end_to_end") {
        return;
    }
    let data = small_dataset();
    assert!(data.join("image_sets/keyframe.txt").is_file());
    let tmp = tempfile::tempdir().unwrap();

    // --iters 0 writes the untrained network.
    let untrained = tmp.path().join("untrained");
    train(data, &untrained, "0", &[]);
    assert!(untrained.join("checkpoint.safetensors").is_file());
    assert_eq!(json(&untrained.join("run.json"))["preset"], "small");
    assert!(train_losses(&untrained).is_empty());

    // An uninterrupted run of 4 steps, and one of 2 steps resumed to 4, log the same losses.
    let straight = tmp.path().join("straight");
    train(data, &straight, "4", &[]);
    let resumed = tmp.path().join("resumed");
    train(data, &resumed, "2", &[]);
    let stdout = train(data, &resumed, "4", &["--resume"]);
    assert!(stdout.contains("trained steps 2..4"), "{stdout}");
    let a = train_losses(&straight);
    let b = train_losses(&resumed);
    assert_eq!(a.len(), 4);
    assert_eq!(a, b, "a resumed run continues the loss sequence exactly");
    assert!(straight.join("best.safetensors").is_file());

    // Evaluation writes every report file.
    let report_dir = tmp.path().join("report");
    run_ok(&[
        "eval",
        "--data",
        arg(data),
        "--split",
        "keyframe",
        "--checkpoint",
        arg(&straight),
        "--agg",
        "markley,pruned(0.75),wransac(0.2)",
        "--max-frames",
        "2",
        "--out",
        arg(&report_dir),
    ]);
    let report = json(&report_dir.join("report.json"));
    check_report_schema(&report);
    assert_eq!(report["frames"], 2);
    assert_eq!(report["methods"].as_array().unwrap().len(), 3);
    let md = std::fs::read_to_string(report_dir.join("report.md")).unwrap();
    assert!(
        md.contains("dense quaternions: Spearman(norm, error) = "),
        "{md}"
    );
    for section in [
        "## Weighting strategies",
        "## Pruning",
        "## Clustering",
        "## Summary",
        "## Class-wise AUC",
    ] {
        assert!(md.contains(section), "report.md lacks {section}");
    }
    for metric in ["add", "adds", "rotation", "translation"] {
        let png = image::open(report_dir.join(format!("curve_{metric}.png"))).unwrap();
        assert!(png.width() > 500 && png.height() > 400);
    }
    let csv = std::fs::read_to_string(report_dir.join("curves.csv")).unwrap();
    assert!(csv.starts_with("metric,method,threshold,accuracy\n"));
    assert!(csv.lines().any(|l| l.starts_with("adds,wransac(0.2),")));
    let bop = std::fs::read_to_string(report_dir.join("convposecnn_data-keyframe.csv")).unwrap();
    assert!(bop.starts_with("scene_id,im_id,obj_id,score,R,t,time"));

    // The dense diagnostics use ground-truth pixels only, so --gt-seg leaves them as they are.
    let gt_seg_dir = tmp.path().join("report-gt-seg");
    run_ok(&[
        "eval",
        "--data",
        arg(data),
        "--checkpoint",
        arg(&straight),
        "--agg",
        "markley",
        "--max-frames",
        "2",
        "--gt-seg",
        "--out",
        arg(&gt_seg_dir),
    ]);
    let gt_seg = json(&gt_seg_dir.join("report.json"));
    assert_eq!(gt_seg["dense"], report["dense"]);
    assert!(report["dense"]["pixels"].as_u64().unwrap() > 0);

    // Inference on a keyframe writes the poses and the three pictures.
    let first = std::fs::read_to_string(data.join("image_sets/keyframe.txt")).unwrap();
    let image = data
        .join("data")
        .join(format!("{}-color.png", first.lines().next().unwrap()));
    let infer_dir = tmp.path().join("infer");
    run_ok(&[
        "infer",
        "--checkpoint",
        arg(&straight),
        "--image",
        arg(&image),
        "--out",
        arg(&infer_dir),
    ]);
    let poses = json(&infer_dir.join("poses.json"));
    assert_eq!(poses["aggregation"], "markley");
    assert!(poses["poses"].is_array());
    // The 160×128 pictures are enlarged ×3, with a legend or colour scale below.
    for picture in ["boxes", "angular_error", "quat_norm"] {
        let png = image::open(infer_dir.join(format!("{picture}.png"))).unwrap();
        assert_eq!(png.width(), 480, "{picture}");
        assert!(png.height() > 3 * 128, "{picture}");
    }

    // The benchmark prints its table.
    let table = run_ok(&[
        "bench",
        "--width",
        "64",
        "--height",
        "48",
        "--train-iters",
        "1",
        "--frames",
        "1",
        "--agg",
        "markley,wransac(0.2)",
    ]);
    assert!(
        table.contains("it/s") && table.contains("aggregation wransac(0.2)"),
        "{table}"
    );
}

#[test]
fn the_oracle_reaches_the_geometric_limit_through_the_cli() {
    let data = full_resolution_dataset();
    let out = tempfile::tempdir().unwrap();
    run_ok(&[
        "eval",
        "--data",
        arg(data),
        "--oracle",
        "--agg",
        "markley,wransac(0.2)",
        "--out",
        arg(out.path()),
    ]);
    let report = json(&out.path().join("report.json"));
    check_report_schema(&report);
    // The oracle's quaternions are the unit ground truth: every norm is 1 and every error 0, so
    // the correlation is undefined and both means are 1.
    let dense = &report["dense"];
    assert!(dense["norm_error_spearman"].is_null(), "{dense}");
    assert!(dense["spearman_pixels"].as_u64().unwrap() > 0, "{dense}");
    for key in ["norm_boundary", "norm_interior"] {
        let norm = dense[key]
            .as_f64()
            .unwrap_or_else(|| panic!("{key}: {dense}"));
        assert!((norm - 1.0).abs() < 1e-4, "{key}: {dense}");
    }
    for m in report["methods"].as_array().unwrap() {
        assert!(m["auc_adds"].as_f64().unwrap() >= 99.0, "{m}");
        assert!(
            m["mean_translation_error_m"].as_f64().unwrap() <= 0.005,
            "{m}"
        );
    }
}
