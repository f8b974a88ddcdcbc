//! `convposecnn bop-masks` on image 3 of the real LM-O sample, whose `mask/` and `mask_visib/`
//! bop_toolkit's `calc_gt_masks.py` computed from the real depth.
//!
//! A copy of the sample with image 3's annotations, depth and models, but no masks, gets its
//! masks from the command: with the depth image, equal to bop_toolkit's pixel for pixel; without
//! it (visibility among the annotated objects only), the silhouettes are the same and each
//! visible mask covers bop_toolkit's, larger where the unannotated benchvise hides the object.

use std::collections::BTreeMap;
use std::path::Path;

use bop_data::{read_mask, read_scene_gt, read_scene_gt_info};
use convposecnn::bop_masks::{BopMasksOptions, MaskSummary, SceneDepth, bop_masks};
use convposecnn::progress::Silent;

const SCENE: &str = "test/000002";
const IMAGE: u32 = 3;

/// Image 3 alone, with or without its depth image, and no masks.
fn image3_without_masks(sample: &Path, out: &Path, with_depth: bool) {
    let scene = out.join(SCENE);
    for dir in ["models", "test/000002/rgb", "test/000002/depth"] {
        std::fs::create_dir_all(out.join(dir)).expect("a folder");
    }
    std::fs::copy(sample.join("camera.json"), out.join("camera.json")).expect("camera.json");
    for entry in std::fs::read_dir(sample.join("models")).expect("models/") {
        let path = entry.expect("an entry").path();
        std::fs::copy(
            &path,
            out.join("models").join(path.file_name().expect("a name")),
        )
        .expect("a model");
    }
    let src = sample.join(SCENE);
    let key = IMAGE.to_string();
    for file in ["scene_gt.json", "scene_camera.json", "scene_gt_info.json"] {
        let all: BTreeMap<String, serde_json::Value> =
            serde_json::from_slice(&std::fs::read(src.join(file)).expect("a scene file"))
                .expect("JSON");
        let one: BTreeMap<&String, &serde_json::Value> =
            all.iter().filter(|(k, _)| **k == key).collect();
        std::fs::write(scene.join(file), serde_json::to_vec(&one).expect("JSON")).expect("write");
    }
    let name = format!("{IMAGE:06}.png");
    std::fs::copy(src.join("rgb").join(&name), scene.join("rgb").join(&name)).expect("rgb");
    if with_depth {
        std::fs::copy(
            src.join("depth").join(&name),
            scene.join("depth").join(&name),
        )
        .expect("depth");
    }
}

fn run(root: &Path, overwrite: bool) -> Result<MaskSummary, Box<convposecnn::Error>> {
    let opts = BopMasksOptions {
        dataset: root.to_path_buf(),
        split: "test".to_string(),
        overwrite,
        report: None,
    };
    bop_masks(&opts, &mut Silent).map_err(Box::new)
}

/// Intersection over union of two masks.
fn iou(a: &[bool], b: &[bool]) -> f64 {
    let inter = a.iter().zip(b).filter(|(x, y)| **x && **y).count();
    let union = a.iter().zip(b).filter(|(x, y)| **x || **y).count();
    inter as f64 / union.max(1) as f64
}

/// Per instance: (obj_id, IoU of mask/, IoU of mask_visib/, the share of bop_toolkit's visible
/// mask that ours covers).
fn compare(sample: &Path, root: &Path) -> Vec<(u32, f64, f64, f64)> {
    let gts = read_scene_gt(&root.join(SCENE).join("scene_gt.json")).expect("scene_gt");
    gts[&IMAGE]
        .iter()
        .enumerate()
        .map(|(k, gt)| {
            let name = format!("{IMAGE:06}_{k:06}.png");
            let read = |base: &Path, dir: &str| {
                read_mask(&base.join(SCENE).join(dir).join(&name))
                    .expect("a mask")
                    .2
            };
            let (ours_all, ours_visib) = (read(root, "mask"), read(root, "mask_visib"));
            let (theirs_all, theirs_visib) = (read(sample, "mask"), read(sample, "mask_visib"));
            let theirs = theirs_visib.iter().filter(|&&t| t).count();
            let covered = theirs_visib
                .iter()
                .zip(&ours_visib)
                .filter(|(t, o)| **t && **o)
                .count();
            let inside = covered as f64 / theirs.max(1) as f64;
            (
                gt.obj_id,
                iou(&ours_all, &theirs_all),
                iou(&ours_visib, &theirs_visib),
                inside,
            )
        })
        .collect()
}

#[test]
fn masks_from_the_depth_image_equal_bop_toolkits_pixel_for_pixel() {
    let Some(sample) = convposecnn_e2e::bop_lmo_sample("bop-masks against bop_toolkit's masks")
    else {
        return;
    };
    let root = tempfile::tempdir().expect("a temporary folder");
    image3_without_masks(&sample, root.path(), true);
    let summary = run(root.path(), false).expect("bop-masks");
    assert_eq!((summary.images, summary.images_with_depth), (1, 1));
    assert!(
        summary
            .instances
            .iter()
            .all(|m| m.scene_depth == SceneDepth::Measured)
    );
    for (obj_id, iou_all, iou_visib, _) in compare(&sample, root.path()) {
        assert_eq!((iou_all, iou_visib), (1.0, 1.0), "object {obj_id}");
    }
    // scene_gt_info.json's counts come from the same depth through BOP's own renderer, which
    // differs from the one that wrote the sample's masks by a few pixels along the outlines.
    let excess: Vec<(i64, u64)> = summary
        .instances
        .iter()
        .map(|m| {
            (
                m.visible_excess().expect("an excess"),
                m.reference_px_count_visib.expect("a count"),
            )
        })
        .collect();
    for (e, reference) in excess {
        assert!(e.unsigned_abs() * 100 <= reference, "{e} px of {reference}");
    }
}

#[test]
fn without_depth_visibility_among_the_annotated_objects_covers_bop_toolkits() {
    let Some(sample) = convposecnn_e2e::bop_lmo_sample("bop-masks without depth") else {
        return;
    };
    let root = tempfile::tempdir().expect("a temporary folder");
    image3_without_masks(&sample, root.path(), false);
    let summary = run(root.path(), false).expect("bop-masks");
    assert_eq!((summary.images, summary.images_with_depth), (1, 0));
    let mut visib = Vec::new();
    for (obj_id, iou_all, iou_visib, inside) in compare(&sample, root.path()) {
        assert_eq!(
            iou_all, 1.0,
            "object {obj_id}: the silhouette needs no depth"
        );
        // Where the real depth has holes, BOP19 counts a hidden surface as visible: 94 % and more
        // of bop_toolkit's visible pixels are visible here too (measured: 0.938 to 1.0).
        assert!(inside > 0.9, "object {obj_id}: covers {inside}");
        visib.push(iou_visib);
    }
    // Measured on this image (docs/real-images.md): IoU 0.96 to 0.99 for five objects, 0.51 to
    // 0.80 for the three the benchvise hides, which the summary names.
    let close = visib.iter().filter(|&&v| v > 0.9).count();
    assert!(close >= 5, "visible-mask IoUs {visib:?}");
    let info = read_scene_gt_info(&sample.join(SCENE).join("scene_gt_info.json")).expect("info");
    let over = summary.over_counted(0.2, 200);
    assert!(
        !over.is_empty(),
        "nothing hidden by the benchvise was found"
    );
    assert!(
        over.iter().any(|m| m.obj_id == 10),
        "the egg box behind the benchvise"
    );
    for m in over {
        let reference = &info[&IMAGE][m.gt_index];
        assert!(
            reference.visib_fract < 0.9,
            "instance {} is not occluded",
            m.gt_index
        );
    }
}

#[test]
fn existing_masks_are_kept_unless_overwrite_is_given() {
    let Some(sample) = convposecnn_e2e::bop_lmo_sample("bop-masks keeps existing masks") else {
        return;
    };
    let root = tempfile::tempdir().expect("a temporary folder");
    image3_without_masks(&sample, root.path(), false);
    let mask = root.path().join(SCENE).join("mask_visib/000003_000000.png");
    std::fs::create_dir_all(mask.parent().expect("a folder")).expect("mask_visib/");
    std::fs::write(&mask, b"the user's own mask").expect("write");
    let err = run(root.path(), false).expect_err("an existing mask");
    let text = err.to_string();
    assert!(
        text.contains("000003_000000.png") && text.contains("--overwrite"),
        "{text}"
    );
    assert_eq!(std::fs::read(&mask).expect("read"), b"the user's own mask");
    assert!(
        !root.path().join(SCENE).join("mask").exists(),
        "nothing is written on refusal"
    );
    run(root.path(), true).expect("bop-masks --overwrite");
    assert!(read_mask(&mask).is_ok());
}

#[test]
fn a_bop_image_without_masks_names_the_command_that_makes_them() {
    let Some(sample) = convposecnn_e2e::bop_lmo_sample("a missing mask names bop-masks") else {
        return;
    };
    let root = tempfile::tempdir().expect("a temporary folder");
    image3_without_masks(&sample, root.path(), false);
    let frames = bop_data::BopFrames::open(root.path()).expect("the dataset");
    let ids = frames.split_frames("test").expect("image 3");
    let err = frames.load(&ids[0]).expect_err("no masks");
    let text = err.to_string();
    assert!(
        text.contains("mask_visib/000003_000000.png")
            && text.contains("convposecnn bop-masks --dataset")
            && text.contains("--split test"),
        "{text}"
    );
}
