//! Hough voting on the real YCB-Video sample frame, fed with its ground-truth direction and depth fields.
//!
//! The label image and the meta's `center` and `poses` define the ideal network output; the layer must
//! recover every object's depth within 1 mm and its translation within 5 mm, and its centre within
//! 1 px with sub-pixel refinement (within 1.5 px with the paper's integer argmax).

use convposecnn_e2e::ycb_sample_dir;
use frames::FrameId;
use hough_vote::testing::{ObjectCentre, ground_truth_vertex};
use hough_vote::{CameraIntrinsics, HoughConfig, SubpixelRefinement, VoteField, try_vote};
use ycb_data::{Dataset, EXTENTS_M, NUM_CLASSES};

/// The largest distance from the meta `center` the paper-exact layer may land: its integer argmax
/// breaks ties on a plateau of equal votes towards the first cell in raster order.
const INTEGER_CENTRE_TOLERANCE_PX: f32 = 1.5;

#[test]
fn hough_voting_finds_every_object_of_the_real_frame() {
    check_real_frame(&HoughConfig::posecnn(), INTEGER_CENTRE_TOLERANCE_PX);
}

#[test]
fn subpixel_refinement_puts_every_centre_within_one_pixel() {
    let mut cfg = HoughConfig::posecnn();
    cfg.subpixel = Some(SubpixelRefinement::Centroid { radius_px: 2 });
    check_real_frame(&cfg, 1.0);
}

fn check_real_frame(cfg: &HoughConfig, centre_tolerance_px: f32) {
    let Some(dir) = ycb_sample_dir("hough voting on the real frame") else {
        return;
    };
    let dataset = Dataset::open(&dir).expect("the sample is a dataset root");
    let frame = dataset
        .frame(&FrameId::Video { video: 0, frame: 1 })
        .expect("frame 0000/000001 loads");
    let (w, h) = (frame.width as usize, frame.height as usize);
    let meta = &frame.meta;
    assert!(meta.num_objects() >= 3, "the sample shows three objects");

    let objects: Vec<ObjectCentre> = (0..meta.num_objects())
        .map(|k| ObjectCentre {
            class_id: meta.cls_indexes[k].0,
            center_px: [meta.center[k][0] as f32, meta.center[k][1] as f32],
            depth_m: meta.poses[k][(2, 3)] as f32,
        })
        .collect();
    let vertex = ground_truth_vertex(w, h, NUM_CLASSES, &frame.label, &objects).expect("GT field");
    let field =
        VoteField::new(w, h, NUM_CLASSES, &frame.label, &vertex).expect("field is consistent");
    let k = &meta.intrinsic_matrix;
    let camera = CameraIntrinsics {
        fx: k[(0, 0)] as f32,
        fy: k[(1, 1)] as f32,
        cx: k[(0, 2)] as f32,
        cy: k[(1, 2)] as f32,
    };
    let mut extents = vec![[0f32; 3]; NUM_CLASSES];
    for (class, e) in EXTENTS_M.iter().enumerate() {
        extents[class] = [e[0] as f32, e[1] as f32, e[2] as f32];
    }
    let detections = try_vote(&field, &extents, &camera, cfg).expect("voting runs");

    for (k, object) in objects.iter().enumerate() {
        let det = detections
            .iter()
            .find(|d| d.class_id == object.class_id)
            .unwrap_or_else(|| {
                panic!("class {} was not detected: {detections:?}", object.class_id)
            });
        let du = det.center_px[0] - object.center_px[0];
        let dv = det.center_px[1] - object.center_px[1];
        assert!(
            du.abs() <= centre_tolerance_px && dv.abs() <= centre_tolerance_px,
            "class {}: centre {:?} vs meta center {:?}",
            object.class_id,
            det.center_px,
            object.center_px
        );
        assert!(
            (det.depth_m - object.depth_m).abs() < 1e-3,
            "class {}: depth {} vs {}",
            object.class_id,
            det.depth_m,
            object.depth_m
        );
        let t = meta.poses[k].column(3);
        let err = ((det.translation_m[0] as f64 - t[0]).powi(2)
            + (det.translation_m[1] as f64 - t[1]).powi(2)
            + (det.translation_m[2] as f64 - t[2]).powi(2))
        .sqrt();
        assert!(
            err < 5e-3,
            "class {}: translation error {err} m",
            object.class_id
        );
    }
}
