//! The VSD renderer and arithmetic on the real LM-O sample (image 3 of test scene 2) against
//! bop_toolkit's own outputs, one layer below `convposecnn bop-eval` (whose recalls `bop19.rs`
//! checks).
//!
//! - Silhouettes: `mesh_raster::render_depth` of each ground truth (`models/`, as
//!   `calc_gt_masks.py` renders them) against the sample's `mask/` and, through
//!   `adds_metrics::bop19::vsd::visible_surface`, `mask_visib/`, both written by bop_toolkit's
//!   vispy renderer on Mesa llvmpipe: equal pixel for pixel.
//! - VSD per estimate–ground-truth pair (`models_eval/`, δ = 15 mm, τ = 0.05…0.5, normalised by
//!   the diameter, `bop19` visibility) against `golden/errors/pertim3/vsd_tau*.json`, written by
//!   `eval_calc_errors.py` with the same renderer:
//!
//! ```text
//! python scripts/eval_bop19_pose.py --renderer_type=vispy \
//!     --result_filenames=pertim3_lmo-test.csv --targets_filename=test_targets_im3.json
//! ```

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use adds_metrics::bop19::vsd::{
    Misalignment, Visibility, VsdConfig, VsdDepths, sphere_projections_overlap, visible_surface,
    vsd, vsd_delta_mm,
};
use adds_metrics::bop19::vsd_taus;
use bop_data::{
    BopDataset, GtPose, read_depth_mm, read_mask, read_models_info, read_ply, read_results_csv,
    read_scene_camera, read_scene_gt,
};
use mesh_raster::{DepthMap, Mesh, Pinhole, render_depth};
use nalgebra::{Matrix3, Point3};

const SCENE: u32 = 2;
const IMAGE: u32 = 3;
/// Largest allowed difference from bop_toolkit's VSD of a pair (its renderers differ from one
/// another by about 1e-3; ours differs by one pixel of the union at most on this sample).
const ERROR_TOLERANCE: f64 = 1e-2;

/// Image 3: its camera, depth and ground truths.
struct Image3 {
    data: BopDataset,
    scene_dir: PathBuf,
    k: Matrix3<f64>,
    width: usize,
    height: usize,
    depth_mm: Vec<f32>,
    gts: Vec<GtPose>,
}

fn load(dir: &Path) -> Image3 {
    let data = BopDataset::open(dir).expect("the sample is a BOP dataset");
    let scene = data.scene("test", SCENE);
    let camera =
        read_scene_camera(&scene.scene_camera_path()).expect("scene_camera.json")[&IMAGE].clone();
    let gts = read_scene_gt(&scene.scene_gt_path()).expect("scene_gt.json")[&IMAGE].clone();
    let depth = read_depth_mm(
        &scene.dir.join(format!("depth/{IMAGE:06}.png")),
        camera.depth_scale,
    )
    .expect("the depth image");
    Image3 {
        data,
        scene_dir: scene.dir.clone(),
        k: camera.k,
        width: depth.width as usize,
        height: depth.height as usize,
        depth_mm: depth.mm,
        gts,
    }
}

fn mesh(path: &Path) -> Mesh {
    let ply = read_ply(path).expect("a mesh");
    let vertices = ply
        .vertices_mm
        .iter()
        .map(|p| Point3::new(p[0] as f32, p[1] as f32, p[2] as f32))
        .collect();
    Mesh::new(vertices, ply.faces).expect("a valid mesh")
}

#[test]
fn ground_truth_silhouettes_and_visible_masks_match_bop_toolkit_pixel_for_pixel() {
    let Some(dir) = convposecnn_e2e::bop_lmo_sample("silhouettes against bop_toolkit's masks")
    else {
        return;
    };
    let image = load(&dir);
    let camera = Pinhole::from_matrix(&image.k);
    let mut depth = DepthMap::new(image.width, image.height);
    for (gt_id, gt) in image.gts.iter().enumerate() {
        render_depth(
            &mesh(&image.data.model_path(gt.obj_id)),
            &gt.r,
            &gt.t_mm,
            &camera,
            &mut depth,
        );
        let name = format!("{IMAGE:06}_{gt_id:06}.png");
        let (_, _, mask) = read_mask(&image.scene_dir.join("mask").join(&name)).expect("a mask");
        let (_, _, mask_visib) =
            read_mask(&image.scene_dir.join("mask_visib").join(&name)).expect("a visible mask");
        let silhouette: Vec<bool> = depth.depth().iter().map(|&d| d > 0.0).collect();
        let visible = visible_surface(
            depth.depth(),
            &image.depth_mm,
            image.width,
            image.height,
            &image.k,
            vsd_delta_mm("lmo"),
            Visibility::Bop19,
        )
        .expect("images of one size");
        let differ = |a: &[bool], b: &[bool]| a.iter().zip(b).filter(|(x, y)| x != y).count();
        assert!(
            mask.iter().filter(|&&m| m).count() > 1000,
            "object {}",
            gt.obj_id
        );
        assert_eq!(
            differ(&silhouette, &mask),
            0,
            "object {}: pixels off bop_toolkit's mask",
            gt.obj_id
        );
        assert_eq!(
            differ(&visible, &mask_visib),
            0,
            "object {}: pixels off bop_toolkit's visible mask",
            gt.obj_id
        );
    }
}

/// The VSD per τ of the first estimate of each object in `results` against each gt of its
/// object, keyed by (object, gt id), as `eval_calc_errors.py` computes it (with the
/// bounding-sphere shortcut).
fn pair_errors(image: &Image3, results: &Path, taus: &[f64]) -> BTreeMap<(u32, usize), Vec<f64>> {
    let rows = read_results_csv(results).expect("a results file");
    let info = read_models_info(&image.data.models_eval_info_path()).expect("models_info.json");
    let camera = Pinhole::from_matrix(&image.k);
    let (mut est_depth, mut gt_depth) = (
        DepthMap::new(image.width, image.height),
        DepthMap::new(image.width, image.height),
    );
    let mut out = BTreeMap::new();
    for row in rows
        .iter()
        .filter(|r| r.scene_id == SCENE && r.im_id == IMAGE)
    {
        let model = mesh(&image.data.model_eval_path(row.obj_id));
        let diameter = info[&row.obj_id].diameter_mm;
        let config = VsdConfig {
            delta_mm: vsd_delta_mm("lmo"),
            taus,
            misalignment: Misalignment::RelativeToDiameter(diameter),
            visibility: Visibility::Bop19,
        };
        for (gt_id, gt) in image.gts.iter().enumerate() {
            if gt.obj_id != row.obj_id {
                continue;
            }
            let errors = if sphere_projections_overlap(0.5 * diameter, &row.t_mm, &gt.t_mm) {
                render_depth(&model, &row.r, &row.t_mm, &camera, &mut est_depth);
                render_depth(&model, &gt.r, &gt.t_mm, &camera, &mut gt_depth);
                let depths = VsdDepths {
                    estimate: est_depth.depth(),
                    ground_truth: gt_depth.depth(),
                    test: &image.depth_mm,
                    width: image.width,
                    height: image.height,
                };
                vsd(&depths, &image.k, &config).expect("images of one size")
            } else {
                vec![1.0; taus.len()]
            };
            out.insert((row.obj_id, gt_id), errors);
        }
    }
    out
}

/// bop_toolkit's VSD of (object, gt id) at `tau`.
fn golden_error(dir: &Path, tau: f64, obj_id: u32, gt_id: usize) -> f64 {
    let path = dir.join(format!(
        "golden/errors/pertim3/vsd_tau{tau:.3}_{SCENE:06}.json"
    ));
    let text = std::fs::read_to_string(&path).expect("a golden errors file");
    let entries: serde_json::Value = serde_json::from_str(&text).expect("golden JSON");
    let entry = entries
        .as_array()
        .expect("a list of estimates")
        .iter()
        .find(|e| e["obj_id"] == obj_id && e["im_id"] == IMAGE)
        .expect("the estimate of the object");
    entry["errors"][gt_id.to_string()][0]
        .as_f64()
        .expect("one error")
}

#[test]
fn vsd_of_each_pair_matches_bop_toolkit() {
    let Some(dir) = convposecnn_e2e::bop_lmo_sample("VSD against bop_toolkit") else {
        return;
    };
    let image = load(&dir);
    let taus = vsd_taus();
    let perturbed = pair_errors(&image, &dir.join("golden/pertim3_lmo-test.csv"), &taus);
    assert_eq!(perturbed.len(), 8, "one estimate per object, one gt each");
    let mut worst = (0.0f64, 0u32, 0.0f64);
    for (&(obj_id, gt_id), errors) in &perturbed {
        for (&tau, &ours) in taus.iter().zip(errors) {
            let d = (ours - golden_error(&dir, tau, obj_id, gt_id)).abs();
            if d > worst.0 {
                worst = (d, obj_id, tau);
            }
        }
    }
    assert!(
        worst.0 <= ERROR_TOLERANCE,
        "largest |Δ| {:.2e} (object {}, τ {:.2})",
        worst.0,
        worst.1,
        worst.2
    );

    // The ground truth itself: both renders equal, every error 0.
    let exact = pair_errors(&image, &dir.join("golden/gtim3_lmo-test.csv"), &taus);
    assert_eq!(exact.len(), 8);
    for (key, errors) in &exact {
        assert!(errors.iter().all(|&e| e == 0.0), "{key:?}: {errors:?}");
    }
}
