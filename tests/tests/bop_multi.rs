//! Two instances of one object in one image (as in IC-BIN and T-LESS), end to end through the
//! BOP reader, the oracle's fields, the Hough layer's multi-instance mode and the matching of
//! estimates to instances by the nearest translation.

use bop_data::{
    DatasetCamera, GtPose, ModelInfo, PlyMesh, SceneCamera, Target, read_results_csv, write_camera,
    write_mask, write_models_info, write_ply, write_scene_camera, write_scene_gt, write_targets,
};
use convposecnn::estimate::QuaternionSelection;
use convposecnn::options::{AggSpec, DeviceKind, EvalOptions, EvalSource, SubpixelRefinement};
use convposecnn::progress::Silent;
use nalgebra::{Matrix3, Rotation3, Vector3};
use std::collections::BTreeMap;
use std::path::Path;

const W: u32 = 128;
const H: u32 = 96;
const OBJ: u32 = 3;
/// The two instances' translations in millimetres and rotations about z in radians.
const INSTANCES: [([f64; 3], f64); 2] =
    [([-200.0, 0.0, 1000.0], 0.0), ([250.0, 50.0, 1200.0], 1.2)];

fn k() -> Matrix3<f64> {
    Matrix3::new(100.0, 0.0, 64.0, 0.0, 100.0, 48.0, 0.0, 0.0, 1.0)
}

/// A BOP dataset of one 128×96 test image showing the two instances as disks of 12 px.
fn write_dataset(root: &Path) {
    std::fs::create_dir_all(root.join("models")).unwrap();
    let info = ModelInfo {
        diameter_mm: 70.0,
        min_mm: [-30.0, -30.0, -20.0],
        size_mm: [60.0, 60.0, 40.0],
        symmetries_discrete: Vec::new(),
        symmetries_continuous: Vec::new(),
    };
    write_models_info(
        &root.join("models/models_info.json"),
        &BTreeMap::from([(OBJ, info)]),
    )
    .unwrap();
    let mesh = PlyMesh {
        vertices_mm: vec![
            [-30.0, -30.0, -20.0],
            [30.0, -30.0, -20.0],
            [0.0, 30.0, -20.0],
            [0.0, 0.0, 20.0],
        ],
        faces: vec![[0, 1, 2], [0, 1, 3], [1, 2, 3], [2, 0, 3]],
        colors: Vec::new(),
    };
    write_ply(&root.join(format!("models/obj_{OBJ:06}.ply")), &mesh).unwrap();
    write_camera(
        &root.join("camera.json"),
        &DatasetCamera {
            width: W,
            height: H,
            fx_fy_cx_cy: [100.0, 100.0, 64.0, 48.0],
            depth_scale: 1.0,
        },
    )
    .unwrap();
    let scene = root.join("test/000001");
    for sub in ["rgb", "mask_visib"] {
        std::fs::create_dir_all(scene.join(sub)).unwrap();
    }
    let gt: Vec<GtPose> = INSTANCES
        .iter()
        .map(|(t, angle)| GtPose {
            obj_id: OBJ,
            r: *Rotation3::from_axis_angle(&Vector3::z_axis(), *angle).matrix(),
            t_mm: Vector3::from(*t),
        })
        .collect();
    write_scene_gt(&scene.join("scene_gt.json"), &BTreeMap::from([(0, gt)])).unwrap();
    let camera = SceneCamera {
        k: k(),
        depth_scale: 1.0,
    };
    write_scene_camera(
        &scene.join("scene_camera.json"),
        &BTreeMap::from([(0, camera)]),
    )
    .unwrap();
    frames::files::write_rgb8_png(
        &scene.join("rgb/000000.png"),
        &vec![120u8; (W * H * 3) as usize],
        W,
        H,
    )
    .unwrap();
    for (i, (t, _)) in INSTANCES.iter().enumerate() {
        let c = k() * Vector3::from(*t);
        let (cu, cv) = (c.x / c.z, c.y / c.z);
        let mask: Vec<bool> = (0..W * H)
            .map(|p| {
                let (u, v) = (f64::from(p % W), f64::from(p / W));
                (u - cu).hypot(v - cv) <= 12.0
            })
            .collect();
        write_mask(
            &scene.join(format!("mask_visib/000000_{i:06}.png")),
            W,
            H,
            &mask,
        )
        .unwrap();
    }
    write_targets(
        &root.join("test_targets_bop19.json"),
        &[Target {
            scene_id: 1,
            im_id: 0,
            obj_id: OBJ,
            inst_count: 2,
        }],
    )
    .unwrap();
}

fn options(root: &Path, out: &Path, multi_instance: bool) -> EvalOptions {
    EvalOptions {
        data: root.to_path_buf(),
        format: None,
        split: "test".into(),
        targets: None,
        multi_instance,
        min_pixels: Some(8),
        refine_centre: Some(SubpixelRefinement::RayIntersection),
        bop_errors: Vec::new(),
        source: EvalSource::oracle(0.0).expect("oracle"),
        aggs: AggSpec::parse_list("markley").expect("aggs"),
        gt_seg: false,
        selection: QuaternionSelection::Segmentation,
        out: out.to_path_buf(),
        max_frames: None,
        device: DeviceKind::Cpu,
        seed: 0,
        timings: false,
    }
}

#[test]
fn two_instances_of_one_object_are_both_found_and_matched() {
    let dir = tempfile::tempdir().expect("tempdir");
    let root = dir.path().join("twins");
    write_dataset(&root);

    let multi = convposecnn::evaluate(
        &options(&root, &dir.path().join("multi"), true),
        &mut Silent,
    )
    .expect("eval --multi-instance");
    assert_eq!(multi.report.instances, 2);
    let rows = read_results_csv(&multi.files.bop_csv).expect("CSV");
    assert_eq!(rows.len(), 2, "one estimate per instance");
    for (t, _) in INSTANCES {
        let nearest = rows
            .iter()
            .map(|r| (r.t_mm - Vector3::from(t)).norm())
            .fold(f64::INFINITY, f64::min);
        assert!(
            nearest < 1.0,
            "instance at {t:?}: nearest estimate {nearest} mm away"
        );
    }
    let m = &multi.report.methods[0];
    assert!(m.auc_add >= 99.0, "ADD AUC {}", m.auc_add);

    // One estimate per class, as PoseCNN and the YCB-Video evaluation: the second is missed.
    let single = convposecnn::evaluate(
        &options(&root, &dir.path().join("single"), false),
        &mut Silent,
    )
    .expect("eval");
    let rows = read_results_csv(&single.files.bop_csv).expect("CSV");
    assert_eq!(rows.len(), 1);
    assert!(single.report.methods[0].auc_add < 60.0);
}
