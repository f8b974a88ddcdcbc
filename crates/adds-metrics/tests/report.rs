//! The multi-method report: pooled and class-wise figures, errors, and the JSON schema.

use crate::common::{box_model, pose};
use adds_metrics::{
    AUC_MAX_DISTANCE_M, Error, EvalReport, InstanceErrors, InstanceJob, MethodInstances,
    SegmentationCounts, build_report, instance_errors_batch, vocap_auc,
};
use serde_json::Value;

const NAMES: [&str; 4] = [
    "__background__",
    "002_master_chef_can",
    "003_cracker_box",
    "024_bowl",
];
/// Class 3 plays the symmetric bowl in these fixtures.
const SYMMETRIC: [u8; 1] = [3];

/// An instance whose every distance is `d_m` (rotation error 1°, translation `d_m`).
fn instance(class_id: u8, d_m: f64) -> InstanceErrors {
    InstanceErrors {
        class_id,
        add_m: Some(d_m),
        add_s_m: Some(d_m / 2.0),
        rot_add_m: Some(d_m / 4.0),
        rot_add_s_m: Some(d_m / 8.0),
        rotation_error_deg: Some(1.0),
        translation_error_m: Some(d_m),
    }
}

fn fixture() -> Vec<InstanceErrors> {
    vec![
        instance(1, 0.02),
        instance(1, 0.04),
        instance(1, 0.08),
        InstanceErrors::missed(1),
        instance(2, 0.15),
        instance(3, 0.06),
    ]
}

fn segmentation() -> SegmentationCounts {
    let mut counts = SegmentationCounts::new();
    counts.add_frame(&[0, 1, 1, 2], &[0, 1, 2, 2]).unwrap();
    counts
}

fn auc(values: &[f64]) -> f64 {
    vocap_auc(values, AUC_MAX_DISTANCE_M)
}

#[test]
fn totals_pool_instances_and_class_means_follow_the_paper() {
    let instances = fixture();
    let perfect: Vec<InstanceErrors> = instances
        .iter()
        .map(|i| instance(i.class_id, 0.0))
        .collect();
    let methods = [
        MethodInstances {
            name: "markley-norm",
            instances: &instances,
        },
        MethodInstances {
            name: "perfect",
            instances: &perfect,
        },
    ];
    let report = build_report(2, &segmentation(), &NAMES, &SYMMETRIC, &methods).unwrap();
    assert_eq!(report.frames, 2);
    assert_eq!(report.instances, 6);
    assert_eq!(report.symmetric_class_ids, vec![3]);
    // Classes 1 and 2 each: intersection 1, union 2.
    assert!((report.segmentation_iou - 0.5).abs() < 1e-12);

    let m = &report.methods[0];
    let inf = f64::INFINITY;
    let pooled_add = auc(&[0.02, 0.04, 0.08, inf, 0.15, 0.06]);
    assert!((m.auc_add - pooled_add).abs() < 1e-9);
    assert!((m.auc_adds - auc(&[0.01, 0.02, 0.04, inf, 0.075, 0.03])).abs() < 1e-9);
    assert!((m.rot_auc_add - auc(&[0.005, 0.01, 0.02, inf, 0.0375, 0.015])).abs() < 1e-9);
    assert!((m.rot_auc_adds - auc(&[0.0025, 0.005, 0.01, inf, 0.01875, 0.0075])).abs() < 1e-9);

    let class1_add = auc(&[0.02, 0.04, 0.08, inf]);
    let class2_add = auc(&[0.15]);
    let class3_adds = auc(&[0.03]);
    assert_eq!(
        m.per_class.iter().map(|c| c.class_id).collect::<Vec<_>>(),
        vec![1, 2, 3]
    );
    assert_eq!(m.per_class[0].name, "002_master_chef_can");
    assert_eq!(m.per_class[0].instances, 4);
    assert_eq!(m.per_class[0].detected, 3);
    assert!((m.per_class[0].auc_add - class1_add).abs() < 1e-9);
    assert!((m.nonsym_auc_add.unwrap() - (class1_add + class2_add) / 2.0).abs() < 1e-9);
    assert!((m.sym_auc_adds.unwrap() - class3_adds).abs() < 1e-9);
    // The pooled total differs from the class-wise mean: four instances of class 1 weigh more.
    let classwise = (class1_add + class2_add + auc(&[0.06])) / 3.0;
    assert!((m.classwise_auc_add - classwise).abs() < 1e-9);
    assert!((m.auc_add - m.classwise_auc_add).abs() > 1.0);
    assert!((m.mean_translation_error_m - (0.02 + 0.04 + 0.08 + 0.15 + 0.06) / 5.0).abs() < 1e-12);
    assert_eq!(m.detected, 5);

    let p = &report.methods[1];
    assert_eq!(p.name, "perfect");
    for value in [
        p.auc_add,
        p.auc_adds,
        p.rot_auc_add,
        p.rot_auc_adds,
        p.nonsym_auc_add.unwrap(),
        p.sym_auc_adds.unwrap(),
    ] {
        assert!((value - 100.0).abs() < 1e-9, "{value}");
    }
}

#[test]
fn a_group_with_no_class_present_has_no_mean() {
    // Only non-symmetric classes: SymC is absent, not 0 (which would read as "all missed").
    let nonsym_only = [instance(1, 0.02), instance(2, 0.15)];
    let sym_only = [instance(3, 0.06)];
    let report = |instances: &[InstanceErrors]| {
        let methods = [MethodInstances {
            name: "markley",
            instances,
        }];
        build_report(1, &segmentation(), &NAMES, &SYMMETRIC, &methods).unwrap()
    };
    let m = &report(&nonsym_only).methods[0];
    assert_eq!(m.sym_auc_adds, None);
    assert!((m.nonsym_auc_add.unwrap() - (auc(&[0.02]) + auc(&[0.15])) / 2.0).abs() < 1e-9);
    let m = &report(&sym_only).methods[0];
    assert_eq!(m.nonsym_auc_add, None);
    assert!((m.sym_auc_adds.unwrap() - auc(&[0.03])).abs() < 1e-9);
}

#[test]
fn bad_inputs_are_named() {
    let instances = fixture();
    let shorter = &instances[..5];
    let methods = [
        MethodInstances {
            name: "a",
            instances: &instances,
        },
        MethodInstances {
            name: "b",
            instances: shorter,
        },
    ];
    assert_eq!(
        build_report(1, &segmentation(), &NAMES, &SYMMETRIC, &methods),
        Err(Error::InstanceCountMismatch {
            method: "b".into(),
            got: 5,
            first: "a".into(),
            expected: 6
        })
    );
    let unknown = [instance(4, 0.01)];
    let methods = [MethodInstances {
        name: "a",
        instances: &unknown,
    }];
    assert_eq!(
        build_report(1, &segmentation(), &NAMES, &SYMMETRIC, &methods),
        Err(Error::UnknownClass {
            class_id: 4,
            known: 4
        })
    );
    let methods = [MethodInstances {
        name: "a",
        instances: &instances,
    }];
    assert!(matches!(
        build_report(1, &segmentation(), &NAMES, &[0], &methods),
        Err(Error::UnknownClass { class_id: 0, .. })
    ));
    let empty = build_report(0, &SegmentationCounts::new(), &NAMES, &SYMMETRIC, &[]).unwrap();
    assert_eq!(
        (empty.instances, empty.methods.len(), empty.segmentation_iou),
        (0, 0, 0.0)
    );
}

/// The schema the orchestrator and readers of `report.json` rely on.
#[test]
fn json_has_the_contract_fields_and_round_trips() {
    let instances = fixture();
    let methods = [MethodInstances {
        name: "wransac(0.2)",
        instances: &instances,
    }];
    let report = build_report(3, &segmentation(), &NAMES, &SYMMETRIC, &methods).unwrap();
    let text = serde_json::to_string(&report).unwrap();
    let json: Value = serde_json::from_str(&text).unwrap();
    assert!(json["frames"].is_u64() && json["instances"].is_u64());
    assert!(json["segmentation_iou"].is_f64());
    let method = &json["methods"][0];
    assert_eq!(method["name"], "wransac(0.2)");
    for key in [
        "auc_add",
        "auc_adds",
        "rot_auc_add",
        "rot_auc_adds",
        "nonsym_auc_add",
        "sym_auc_adds",
        "mean_translation_error_m",
    ] {
        assert!(method[key].is_f64(), "{key} missing or not a float");
    }
    let class = &method["per_class"][0];
    assert!(class["class_id"].is_u64() && class["instances"].is_u64());
    assert!(class["name"].is_string());
    assert!(class["auc_add"].is_f64() && class["auc_adds"].is_f64());
    let back: EvalReport = serde_json::from_str(&text).unwrap();
    assert_eq!(back, report);
}

#[test]
fn instance_errors_from_poses_and_in_parallel() {
    let model = box_model([0.1, 0.1, 0.1], 6);
    let gt = pose([0.2, 0.1, 0.0], [0.0, 0.0, 0.8]);
    let est = pose([0.2, 0.1, 0.05], [0.01, 0.0, 0.8]);
    let missed = InstanceErrors::from_poses(&model, 5, None, &gt);
    assert_eq!(missed, InstanceErrors::missed(5));
    assert!(!missed.is_detected());
    let found = InstanceErrors::from_poses(&model, 5, Some(&est), &gt);
    assert!(found.is_detected());
    assert!((found.translation_error_m.unwrap() - 0.01).abs() < 1e-6);
    assert!(found.add_s_m.unwrap() <= found.add_m.unwrap() + 1e-6);
    assert!(found.rot_add_m.unwrap() < found.add_m.unwrap());
    let jobs: Vec<InstanceJob<'_>> = (0..9)
        .map(|k| InstanceJob {
            model: &model,
            class_id: 5,
            est: (k % 3 != 0).then(|| pose([0.0, 0.0, 0.01 * k as f32], [0.0, 0.0, 0.8])),
            gt,
        })
        .collect();
    let batch = instance_errors_batch(&jobs);
    for (job, got) in jobs.iter().zip(&batch) {
        assert_eq!(
            *got,
            InstanceErrors::from_poses(job.model, 5, job.est.as_ref(), &job.gt)
        );
    }
}
