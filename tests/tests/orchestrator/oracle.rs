//! The oracle (ground-truth fields instead of the network) checks the geometry end to end.

use super::fixtures::{full_resolution_dataset, tiny_dataset};
use convposecnn::estimate::QuaternionSelection;
use convposecnn::options::{AggSpec, DeviceKind, EvalOptions, EvalSource};
use convposecnn::progress::Silent;
use convposecnn_e2e::ycb_sample_dir;
use std::path::Path;

fn oracle_options(data: &Path, out: &Path, aggs: &str, noise_deg: f64) -> EvalOptions {
    EvalOptions {
        data: data.to_path_buf(),
        format: None,
        split: "keyframe".into(),
        targets: None,
        multi_instance: false,
        min_pixels: None,
        refine_centre: None,
        bop_errors: Vec::new(),
        source: EvalSource::oracle(noise_deg).expect("a valid noise level"),
        aggs: AggSpec::parse_list(aggs).expect("valid aggregations"),
        gt_seg: false,
        selection: QuaternionSelection::Segmentation,
        out: out.to_path_buf(),
        max_frames: None,
        device: DeviceKind::Cpu,
        seed: 0,
        timings: true,
    }
}

fn assert_oracle_is_exact(report: &convposecnn::report::Report) {
    assert!(report.instances > 0);
    for m in &report.methods {
        assert!(m.auc_adds >= 99.0, "{}: ADD-S AUC {}", m.name, m.auc_adds);
        let t = m
            .mean_translation_error_m
            .expect("every instance is detected");
        assert!(t <= 0.005, "{}: mean translation error {t} m", m.name);
    }
    assert!(
        (report.segmentation_iou - 1.0).abs() < 1e-9,
        "GT labels give IoU 1"
    );
}

#[test]
fn the_oracle_recovers_synthetic_poses() {
    let out = tempfile::tempdir().unwrap();
    let opts = oracle_options(
        full_resolution_dataset(),
        out.path(),
        "markley,wransac(0.2)",
        0.0,
    );
    let outcome = convposecnn::evaluate(&opts, &mut Silent).unwrap();
    assert_oracle_is_exact(&outcome.report);
    let json: convposecnn::report::Report =
        serde_json::from_slice(&std::fs::read(out.path().join("report.json")).unwrap()).unwrap();
    assert_eq!(json.instances, outcome.report.instances);
    for (a, b) in json.methods.iter().zip(&outcome.report.methods) {
        assert_eq!(a.name, b.name);
        assert!((a.auc_adds - b.auc_adds).abs() < 1e-9);
    }
}

#[test]
fn at_reduced_resolution_the_oracle_is_limited_only_by_integer_centres() {
    let out = tempfile::tempdir().unwrap();
    let opts = oracle_options(tiny_dataset(), out.path(), "markley", 0.0);
    let report = convposecnn::evaluate(&opts, &mut Silent).unwrap().report;
    let m = &report.methods[0];
    // Rotations are exact; at 160×128 a pixel spans about 4 mm at 1 m, so translations err by millimetres.
    assert!(m.rot_auc_adds > 99.9, "{}", m.rot_auc_adds);
    assert!(m.auc_adds > 95.0, "{}", m.auc_adds);
    assert!(m.mean_translation_error_m.unwrap() < 0.01);
}

#[test]
fn oracle_noise_lowers_rotation_accuracy_but_not_translation() {
    let out = tempfile::tempdir().unwrap();
    let opts = oracle_options(tiny_dataset(), out.path(), "single", 30.0);
    let noisy = convposecnn::evaluate(&opts, &mut Silent).unwrap();
    let m = &noisy.report.methods[0];
    // One sample with 30° noise is far off; the translation comes from voting and stays exact.
    assert!(
        m.rot_auc_add < 90.0,
        "rotation-only ADD AUC {}",
        m.rot_auc_add
    );
    assert!(m.mean_translation_error_m.unwrap() <= 0.005);
}

#[test]
fn the_oracle_recovers_the_real_sample_frame() {
    let Some(sample) = ycb_sample_dir("the_oracle_recovers_the_real_sample_frame") else {
        return;
    };
    let out = tempfile::tempdir().unwrap();
    let opts = oracle_options(&sample, out.path(), "markley,pruned(0.75)", 0.0);
    let outcome = convposecnn::evaluate(&opts, &mut Silent).unwrap();
    assert_oracle_is_exact(&outcome.report);
}
