//! The Visible Surface Discrepancy (Hodaň, Matas and Obdržálek, ECCVW 2016; the step cost of the
//! SIXD and BOP challenges), as bop_toolkit's `pose_error.vsd` computes it with the `bop19`
//! visibility rule of `visibility.py`.
//!
//! The caller renders the model's depth in the estimated and in the ground-truth pose (as
//! bop_toolkit does, both from `models_eval/` at the test image's size and K, with OpenGL's
//! sampling: `mesh_raster::render_depth`) and passes them with the test depth image, all in
//! millimetres with 0 for "no depth". Per pixel, the three depths become distances from the
//! camera centre (`misc.depth_im_to_dist_im_fast`: pixel (u, v) back-projects through the image
//! point (u, v)); the visibility masks, their intersection and union, and the share of the union
//! where the surfaces disagree by τ or more (or only one is visible) give one error per τ.
//!
//! `eval_calc_errors.py` skips the rendering when the bounding-sphere projections of the two
//! poses do not overlap ([`sphere_projections_overlap`]) and stores 1.0 for every τ.

use nalgebra::{Matrix3, Vector3};

/// BOP19's visibility tolerance δ for every dataset but ITODD, in millimetres.
pub const VSD_DELTA_MM: f64 = 15.0;
/// BOP19's visibility tolerance δ for ITODD, in millimetres.
pub const VSD_DELTA_ITODD_MM: f64 = 5.0;

/// `eval_calc_errors.py`'s `vsd_deltas` for a BOP dataset name (`"lmo"`, `"itodd"`, …).
pub fn vsd_delta_mm(dataset: &str) -> f64 {
    if dataset == "itodd" {
        VSD_DELTA_ITODD_MM
    } else {
        VSD_DELTA_MM
    }
}

/// Where the object counts as visible (`visibility._estimate_visib_mask`).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Visibility {
    /// Visible where the model is rendered and either the scene's depth is missing (0) or the
    /// model lies no more than δ behind the scene. BOP19 onwards.
    Bop19,
    /// Visible only where both depths exist and the model lies no more than δ behind the scene.
    Bop18,
}

/// How pixel-wise distance differences are compared with τ (`normalized_by_diameter`).
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Misalignment {
    /// Differences divided by the object diameter (millimetres), τ a fraction of it. BOP19.
    RelativeToDiameter(f64),
    /// Differences in millimetres, τ in millimetres.
    Millimetres,
}

/// The settings of one VSD evaluation. BOP19: δ from [`vsd_delta_mm`], τ from
/// [`vsd_taus`](super::vsd_taus), misalignment relative to the diameter, visibility `bop19`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct VsdConfig<'a> {
    /// Visibility tolerance δ in millimetres.
    pub delta_mm: f64,
    /// Misalignment tolerances τ, one error each.
    pub taus: &'a [f64],
    /// Units of τ.
    pub misalignment: Misalignment,
    /// Visibility rule.
    pub visibility: Visibility,
}

/// The three depth images of one VSD evaluation, row-major (`v·width + u`), millimetres,
/// 0 where there is no depth.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct VsdDepths<'a> {
    /// The model rendered in the estimated pose.
    pub estimate: &'a [f32],
    /// The model rendered in the ground-truth pose.
    pub ground_truth: &'a [f32],
    /// The test image's depth (sensor units times `depth_scale`).
    pub test: &'a [f32],
    /// Width in pixels.
    pub width: usize,
    /// Height in pixels.
    pub height: usize,
}

/// `pose_error.vsd` with the step cost: one error in [0, 1] per τ of `config`, in order.
///
/// `k` is the test image's intrinsic matrix (its fx, fy, cx, cy back-project the pixels). The
/// error is 1 for every τ when neither pose leaves a visible pixel. `None` when an image does not
/// hold `width·height` values.
///
/// Arithmetic follows numpy's: distances in f64, their differences against the scene in f32
/// (`astype(np.float32)`) and compared with δ in f32, misalignments in f64.
pub fn vsd(depths: &VsdDepths<'_>, k: &Matrix3<f64>, config: &VsdConfig<'_>) -> Option<Vec<f64>> {
    let (width, height) = (depths.width, depths.height);
    let n = width.checked_mul(height)?;
    if [depths.estimate, depths.ground_truth, depths.test]
        .iter()
        .any(|d| d.len() != n)
    {
        return None;
    }
    let rays = Rays::new(k, width, height);
    let delta = f32_delta(config.delta_mm);
    let visible = |model: f64, test: f64| visible(model, test, delta, config.visibility);
    let scale = match config.misalignment {
        Misalignment::RelativeToDiameter(diameter_mm) => Some(diameter_mm),
        Misalignment::Millimetres => None,
    };

    let mut union = 0usize;
    let mut inter = 0usize;
    let mut misaligned = vec![0usize; config.taus.len()];
    let mut pixel = |e: f32, g: f32, t: f32, px: f64, py: f64| {
        let dist_test = distance(t, px, py);
        let dist_gt = distance(g, px, py);
        let dist_est = distance(e, px, py);
        let visib_gt = visible(dist_gt, dist_test);
        let visib_est = visible(dist_est, dist_test) || (visib_gt && dist_est > 0.0);
        if !(visib_gt || visib_est) {
            return;
        }
        union += 1;
        if !(visib_gt && visib_est) {
            return;
        }
        inter += 1;
        let mut d = (dist_gt - dist_est).abs();
        if let Some(diameter) = scale {
            d /= diameter;
        }
        for (count, &tau) in misaligned.iter_mut().zip(config.taus) {
            if d >= tau {
                *count += 1;
            }
        }
    };
    // Both masks need a rendered model pixel: runs of pixels where neither render has depth
    // are skipped a block at a time.
    const BLOCK: usize = 16;
    let empty = |d: &[f32]| d.iter().fold(0u32, |acc, x| acc | x.to_bits()) & 0x7fff_ffff == 0;
    for (v, &py) in rays.y.iter().enumerate() {
        let row = v * width..(v + 1) * width;
        let (est_row, gt_row, test_row) = (
            &depths.estimate[row.clone()],
            &depths.ground_truth[row.clone()],
            &depths.test[row],
        );
        let mut u0 = 0;
        while u0 < width {
            let u1 = (u0 + BLOCK).min(width);
            if empty(&est_row[u0..u1]) && empty(&gt_row[u0..u1]) {
                u0 = u1;
                continue;
            }
            for u in u0..u1 {
                let (e, g) = (est_row[u], gt_row[u]);
                if e != 0.0 || g != 0.0 {
                    pixel(e, g, test_row[u], rays.x[u], py);
                }
            }
            u0 = u1;
        }
    }
    if union == 0 {
        return Some(vec![1.0; config.taus.len()]);
    }
    let complement = union - inter;
    #[allow(clippy::cast_precision_loss, reason = "pixel counts below 2^53")]
    let errors = misaligned
        .iter()
        .map(|&m| (m + complement) as f64 / union as f64)
        .collect();
    Some(errors)
}

/// `visibility.estimate_visib_mask_gt`: where a model rendered at `model_depth` is visible in the
/// scene of `test_depth` (both row-major millimetres, 0 for no depth; `k` the scene's
/// intrinsics), as `calc_gt_masks.py` writes `mask_visib`. `None` when an image does not hold
/// `width·height` values.
pub fn visible_surface(
    model_depth: &[f32],
    test_depth: &[f32],
    width: usize,
    height: usize,
    k: &Matrix3<f64>,
    delta_mm: f64,
    visibility: Visibility,
) -> Option<Vec<bool>> {
    let n = width.checked_mul(height)?;
    if model_depth.len() != n || test_depth.len() != n {
        return None;
    }
    let rays = Rays::new(k, width, height);
    let delta = f32_delta(delta_mm);
    let mask = (0..n)
        .map(|i| {
            let (px, py) = (rays.x[i % width], rays.y[i / width]);
            model_depth[i] != 0.0
                && visible(
                    distance(model_depth[i], px, py),
                    distance(test_depth[i], px, py),
                    delta,
                    visibility,
                )
        })
        .collect();
    Some(mask)
}

/// `misc.Precomputer`: (x − cx)/fx per column and (y − cy)/fy per row, at the integer pixel
/// coordinates.
struct Rays {
    x: Vec<f64>,
    y: Vec<f64>,
}

impl Rays {
    fn new(k: &Matrix3<f64>, width: usize, height: usize) -> Rays {
        let (fx, fy, cx, cy) = (k[(0, 0)], k[(1, 1)], k[(0, 2)], k[(1, 2)]);
        #[allow(clippy::cast_precision_loss, reason = "pixel coordinates below 2^53")]
        Rays {
            x: (0..width).map(|u| (u as f64 - cx) / fx).collect(),
            y: (0..height).map(|v| (v as f64 - cy) / fy).collect(),
        }
    }
}

/// `misc.depth_im_to_dist_im_fast` at one pixel: √((x̄·d)² + (ȳ·d)² + d²) in f64.
fn distance(depth: f32, px: f64, py: f64) -> f64 {
    let d = f64::from(depth);
    ((px * d).powi(2) + (py * d).powi(2) + d * d).sqrt()
}

/// δ as numpy compares it with a float32 array: in float32.
fn f32_delta(delta_mm: f64) -> f32 {
    #[allow(
        clippy::cast_possible_truncation,
        reason = "numpy's float32 comparison"
    )]
    let delta = delta_mm as f32;
    delta
}

/// `visibility._estimate_visib_mask` at one pixel, from the model's and the scene's distances:
/// their difference in float32 (`astype(np.float32)`) against δ.
fn visible(model: f64, test: f64, delta: f32, visibility: Visibility) -> bool {
    #[allow(
        clippy::cast_possible_truncation,
        reason = "numpy's astype(np.float32)"
    )]
    let diff = model as f32 - test as f32;
    let close = diff <= delta;
    match visibility {
        Visibility::Bop19 => (close || test == 0.0) && model > 0.0,
        Visibility::Bop18 => close && test > 0.0 && model > 0.0,
    }
}

/// `misc.overlapping_sphere_projections`: whether the image projections of two spheres of
/// `radius_mm` centred at `t_est` and `t_gt` (camera frame, millimetres) may overlap, in
/// normalised image coordinates: ‖p̂/ẑ − p/z‖ < r·(1/ẑ + 1/z). False when a centre has z = 0.
///
/// `eval_calc_errors.py` calls it with half the model diameter and the two translations, and
/// stores a VSD of 1.0 for every τ without rendering when it is false.
pub fn sphere_projections_overlap(
    radius_mm: f64,
    t_est: &Vector3<f64>,
    t_gt: &Vector3<f64>,
) -> bool {
    if t_est.z == 0.0 || t_gt.z == 0.0 {
        return false;
    }
    let (dx, dy) = (
        t_est.x / t_est.z - t_gt.x / t_gt.z,
        t_est.y / t_est.z - t_gt.y / t_gt.z,
    );
    let dist = (dx * dx + dy * dy).sqrt();
    dist < radius_mm * (1.0 / t_est.z + 1.0 / t_gt.z)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::bop19::vsd_taus;
    use proptest::prelude::*;

    const W: usize = 32;
    const H: usize = 24;

    fn k() -> Matrix3<f64> {
        Matrix3::new(500.0, 0.0, 16.0, 0.0, 500.0, 12.0, 0.0, 0.0, 1.0)
    }

    /// A depth image holding `depth` inside the rectangle `[u0, u1) × [v0, v1)`, `outside` elsewhere.
    fn rect(u0: usize, u1: usize, v0: usize, v1: usize, depth: f32, outside: f32) -> Vec<f32> {
        (0..W * H)
            .map(|i| {
                let (u, v) = (i % W, i / W);
                if (u0..u1).contains(&u) && (v0..v1).contains(&v) {
                    depth
                } else {
                    outside
                }
            })
            .collect()
    }

    fn bop19(est: &[f32], gt: &[f32], test: &[f32], taus: &[f64]) -> Vec<f64> {
        let config = VsdConfig {
            delta_mm: VSD_DELTA_MM,
            taus,
            misalignment: Misalignment::RelativeToDiameter(100.0),
            visibility: Visibility::Bop19,
        };
        let depths = VsdDepths {
            estimate: est,
            ground_truth: gt,
            test,
            width: W,
            height: H,
        };
        vsd(&depths, &k(), &config).expect("images of the right size")
    }

    #[test]
    fn identical_depths_give_zero() {
        let gt = rect(4, 20, 3, 15, 800.0, 0.0);
        let test = rect(4, 20, 3, 15, 800.0, 1200.0);
        let taus = vsd_taus();
        assert_eq!(bop19(&gt, &gt, &test, &taus), vec![0.0; 10]);
        // Missing scene depth counts as visible in bop19.
        assert_eq!(bop19(&gt, &gt, &vec![0.0; W * H], &taus), vec![0.0; 10]);
    }

    #[test]
    fn an_estimate_hidden_behind_the_scene_misses_the_whole_visible_surface() {
        // The ground truth is visible on 16×12 pixels; the estimate lies elsewhere, 100 mm
        // behind a scene surface, so none of it is visible: the union is the ground truth's
        // visible surface and nothing of it is matched.
        let gt = rect(4, 20, 3, 15, 800.0, 0.0);
        let est = rect(22, 30, 3, 15, 900.0, 0.0);
        let mut test = rect(4, 20, 3, 15, 800.0, 1200.0);
        for (t, &e) in test.iter_mut().zip(&est) {
            if e > 0.0 {
                *t = 800.0;
            }
        }
        assert_eq!(bop19(&est, &gt, &test, &vsd_taus()), vec![1.0; 10]);
        // Both poses fully occluded: no visible pixel at all, error 1.
        let wall = vec![500.0; W * H];
        assert_eq!(bop19(&est, &gt, &wall, &[0.1, 0.3]), vec![1.0, 1.0]);
    }

    #[test]
    fn counts_follow_the_definition() {
        // Ground truth on columns 4..12, estimate on 8..16 (rows 0..10), both at 1000 mm where
        // they overlap except that the estimate is 20 mm nearer on columns 8..10. The scene has
        // no depth, so both surfaces are visible. Union 12×10, intersection 4×10, of which 2×10
        // are off by about 20 mm: 0.2 of the diameter.
        let gt = rect(4, 12, 0, 10, 1000.0, 0.0);
        let mut est = rect(8, 16, 0, 10, 1000.0, 0.0);
        for v in 0..10 {
            for u in 8..10 {
                est[v * W + u] = 980.0;
            }
        }
        let test = vec![0.0; W * H];
        let errors = bop19(&est, &gt, &test, &[0.1, 0.25]);
        assert_eq!(errors, vec![(20.0 + 80.0) / 120.0, 80.0 / 120.0]);
    }

    #[test]
    fn bop18_hides_pixels_without_scene_depth() {
        let gt = rect(4, 12, 0, 10, 1000.0, 0.0);
        let test = vec![0.0; W * H];
        let config = VsdConfig {
            delta_mm: VSD_DELTA_MM,
            taus: &[0.1],
            misalignment: Misalignment::Millimetres,
            visibility: Visibility::Bop18,
        };
        let depths = VsdDepths {
            estimate: &gt,
            ground_truth: &gt,
            test: &test,
            width: W,
            height: H,
        };
        assert_eq!(vsd(&depths, &k(), &config), Some(vec![1.0]));
        let short = VsdDepths {
            test: &test[1..],
            ..depths
        };
        assert_eq!(vsd(&short, &k(), &config), None);
    }

    #[test]
    fn distances_are_measured_from_the_camera_centre() {
        // Depths differing by 1 mm at pixel (0, 0) differ by the length of its ray through
        // z = 1 in distance, which is what τ is compared with.
        let gt = rect(0, 1, 0, 1, 1000.0, 0.0);
        let est = rect(0, 1, 0, 1, 999.0, 0.0);
        let test = vec![0.0; W * H];
        // Pixel (0, 0): ray length sqrt(1 + (16/500)² + (12/500)²).
        let ray = (1.0f64 + (16.0f64 / 500.0).powi(2) + (12.0f64 / 500.0).powi(2)).sqrt();
        let config = VsdConfig {
            delta_mm: VSD_DELTA_MM,
            taus: &[ray - 1e-9, ray + 1e-9],
            misalignment: Misalignment::Millimetres,
            visibility: Visibility::Bop19,
        };
        let depths = VsdDepths {
            estimate: &est,
            ground_truth: &gt,
            test: &test,
            width: W,
            height: H,
        };
        assert_eq!(vsd(&depths, &k(), &config), Some(vec![1.0, 0.0]));
    }

    #[test]
    fn the_visible_surface_follows_the_bop19_rule() {
        // Columns 0..4: scene missing; 4..8: model 10 mm behind the scene; 8..12: 20 mm
        // behind; 12..16: in front. The model covers columns 0..16 of row 0 only.
        let model = rect(0, 16, 0, 1, 1000.0, 0.0);
        let mut test = vec![1000.0; W * H];
        for u in 0..16 {
            test[u] = [0.0, 990.0, 980.0, 1100.0][u / 4];
        }
        let mask = |visibility| {
            visible_surface(&model, &test, W, H, &k(), VSD_DELTA_MM, visibility)
                .expect("images of the right size")
        };
        let bop19: Vec<usize> = (0..W * H).filter(|&i| mask(Visibility::Bop19)[i]).collect();
        let expected: Vec<usize> = (0..8).chain(12..16).collect();
        assert_eq!(bop19, expected);
        let bop18: Vec<usize> = (0..W * H).filter(|&i| mask(Visibility::Bop18)[i]).collect();
        assert_eq!(bop18, (4..8).chain(12..16).collect::<Vec<_>>());
        assert_eq!(
            visible_surface(&model, &test[1..], W, H, &k(), 15.0, Visibility::Bop19),
            None
        );
    }

    #[test]
    fn the_sphere_shortcut_is_bop_toolkits() {
        let a = Vector3::new(0.0, 0.0, 1000.0);
        // Centres 0.1 apart in normalised coordinates; radius 50 gives a bound of 0.1.
        let b = Vector3::new(100.0, 0.0, 1000.0);
        assert!(!sphere_projections_overlap(50.0, &a, &b));
        assert!(sphere_projections_overlap(50.001, &a, &b));
        assert!(!sphere_projections_overlap(
            50.0,
            &a,
            &Vector3::new(0.0, 0.0, 0.0)
        ));
        assert_eq!(vsd_delta_mm("itodd"), 5.0);
        assert_eq!(vsd_delta_mm("lmo"), 15.0);
    }

    proptest! {
        /// A larger τ never raises the error, and every error lies in [0, 1].
        #[test]
        fn errors_fall_with_tau(
            est in proptest::collection::vec(prop_oneof![Just(0.0f32), 900.0f32..1100.0], W * H),
            gt in proptest::collection::vec(prop_oneof![Just(0.0f32), 900.0f32..1100.0], W * H),
            test in proptest::collection::vec(prop_oneof![Just(0.0f32), 850.0f32..1150.0], W * H),
        ) {
            let taus = vsd_taus();
            let errors = bop19(&est, &gt, &test, &taus);
            prop_assert!(errors.iter().all(|e| (0.0..=1.0).contains(e)));
            prop_assert!(errors.windows(2).all(|w| w[1] <= w[0]), "{:?}", errors);
        }
    }
}
