//! The shipped real-image model `models/lmo-small` on a real LM-O photograph (image 3 of the
//! sample, one of the model's training images; `docs/real-images.md` has its figures on views
//! it never saw): `eval` and `infer` run with nothing but the paths, and find the objects.

use crate::common::{arg, copy_dir, json, lmo_sample, run_ok};
use std::path::{Path, PathBuf};

const IMAGE: u64 = 3;
/// LM-O's camera (`camera.json`): fx, fy, cx, cy.
const LMO_INTRINSICS: &str = "572.4114,573.57043,325.2611,242.04899";
/// Bounds well below what the shipped model reaches on image 3 (docs/real-images.md), so that a
/// model that no longer finds the objects fails: the segmentation IoU,…
const MIN_IOU: f64 = 0.3;
/// …the ADD-S AUC of the first aggregation,…
const MIN_ADDS: f64 = 20.0;
/// …and the objects `infer` reports, of the 8 in the image.
const MIN_FOUND: usize = 5;

fn shipped_model() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../models/lmo-small")
}

/// Image 3 of the sample as a BOP dataset without depth or masks, then its masks.
fn image3(sample: &Path, root: &Path) {
    let scene = root.join("test/000002");
    std::fs::create_dir_all(scene.join("rgb")).unwrap();
    std::fs::copy(sample.join("camera.json"), root.join("camera.json")).unwrap();
    copy_dir(&sample.join("models"), &root.join("models"));
    copy_dir(&sample.join("models_eval"), &root.join("models_eval"));
    let key = IMAGE.to_string();
    for file in ["scene_gt.json", "scene_camera.json", "scene_gt_info.json"] {
        let all = json(&sample.join("test/000002").join(file));
        let one: serde_json::Map<String, serde_json::Value> = all
            .as_object()
            .unwrap()
            .iter()
            .filter(|(k, _)| **k == key)
            .map(|(k, v)| (k.clone(), v.clone()))
            .collect();
        std::fs::write(scene.join(file), serde_json::to_vec(&one).unwrap()).unwrap();
    }
    let targets: Vec<serde_json::Value> = json(&sample.join("test_targets_bop19.json"))
        .as_array()
        .unwrap()
        .iter()
        .filter(|t| t["im_id"].as_u64() == Some(IMAGE))
        .cloned()
        .collect();
    std::fs::write(
        root.join("test_targets_bop19.json"),
        serde_json::to_vec(&targets).unwrap(),
    )
    .unwrap();
    let name = format!("{IMAGE:06}.png");
    std::fs::copy(
        sample.join("test/000002/rgb").join(&name),
        scene.join("rgb").join(&name),
    )
    .unwrap();
    run_ok(&["bop-masks", "--dataset", arg(root)]);
}

#[test]
fn eval_of_the_shipped_model_finds_the_objects_of_a_real_photograph() {
    let Some(sample) = lmo_sample("eval of models/lmo-small") else {
        return;
    };
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("lmo");
    image3(&sample, &data);
    let out = dir.path().join("eval");
    let model = shipped_model();
    run_ok(&[
        "eval",
        "--data",
        arg(&data),
        "--split",
        "test",
        "--checkpoint",
        arg(&model),
        "--out",
        arg(&out),
    ]);
    let report = json(&out.join("report.json"));
    let iou = report["segmentation_iou"].as_f64().unwrap();
    assert!(iou > MIN_IOU, "segmentation IoU {iou}");
    let adds = report["methods"][0]["auc_adds"].as_f64().unwrap();
    assert!(adds > MIN_ADDS, "ADD-S AUC {adds}");
    // No depth image: MSSD and MSPD are scored, VSD and the BOP19 average (which needs it) not.
    let bop = &report["bop19"];
    assert!(bop["average_recall_mspd"].as_f64().unwrap() > 0.0, "{bop}");
    assert!(bop["average_recall_mssd"].is_number(), "{bop}");
    assert!(
        bop["average_recall_vsd"].is_null() && bop["average_recall"].is_null(),
        "{bop}"
    );
}

#[test]
fn infer_with_the_shipped_model_finds_the_objects_of_a_real_photograph() {
    let Some(sample) = lmo_sample("infer with models/lmo-small") else {
        return;
    };
    let out = tempfile::tempdir().unwrap();
    let image = sample.join(format!("test/000002/rgb/{IMAGE:06}.png"));
    // No --intrinsics: the image's scene_camera.json gives LM-O's camera.
    run_ok(&[
        "infer",
        "--checkpoint",
        arg(&shipped_model()),
        "--image",
        arg(&image),
        "--out",
        arg(out.path()),
    ]);
    let poses = json(&out.path().join("poses.json"));
    let found = poses["poses"].as_array().map_or(0, Vec::len);
    assert!(found >= MIN_FOUND, "{found} objects found: {poses}");
    assert!(out.path().join("boxes.png").is_file());
    assert!(
        poses["intrinsics_from"]
            .as_str()
            .is_some_and(|s| s.ends_with("scene_camera.json")),
        "{}",
        poses["intrinsics_from"]
    );
    let lmo: Vec<f64> = LMO_INTRINSICS
        .split(',')
        .map(|v| v.parse().expect("a number"))
        .collect();
    assert_eq!(poses["image_intrinsics"], serde_json::json!(lmo));

    // The same photograph outside its scene: the camera the model's run folder keeps, the same
    // intrinsics, so the same poses.
    let alone = tempfile::tempdir().unwrap();
    let copy = alone.path().join("photo.png");
    std::fs::copy(&image, &copy).expect("a copy");
    let out2 = alone.path().join("out");
    run_ok(&[
        "infer",
        "--checkpoint",
        arg(&shipped_model()),
        "--image",
        arg(&copy),
        "--out",
        arg(&out2),
    ]);
    let again = json(&out2.join("poses.json"));
    assert_eq!(again["intrinsics_from"], "the run's camera.json");
    assert_eq!(again["image_intrinsics"], poses["image_intrinsics"]);
    assert_eq!(again["poses"], poses["poses"]);
}
