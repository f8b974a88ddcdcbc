//! Dense quaternion diagnostics: Spearman with tie ranks, the boundary mask and the accumulator, by hand and by law.

use adds_metrics::{
    DENSE_BOUNDARY_RADIUS_PX, DensePixel, DenseQuaternionStats, Error, average_ranks,
    boundary_mask, quaternion_angle_deg, quaternion_norm, spearman,
};
use proptest::prelude::*;

const IDENTITY: [f32; 4] = [1.0, 0.0, 0.0, 0.0];

#[test]
fn ties_share_the_mean_of_their_ranks() {
    assert_eq!(
        average_ranks(&[3.0, 1.0, 2.0, 2.0, 5.0, 2.0]),
        [5.0, 1.0, 3.0, 3.0, 6.0, 3.0]
    );
    assert_eq!(average_ranks(&[7.0, 7.0]), [1.5, 1.5]);
    assert!(average_ranks(&[]).is_empty());
}

#[test]
fn spearman_of_monotone_and_reversed_pairs() {
    let x = [1.0, 2.0, 3.0, 4.0, 5.0];
    // Any increasing function of x has coefficient 1, any decreasing one −1.
    let up = [0.1, 4.0, 9.0, 100.0, 1e6];
    let down = [5.0, 4.0, 0.0, -3.0, -1e9];
    assert_eq!(spearman(&x, &up), Some(1.0));
    assert_eq!(spearman(&x, &down), Some(-1.0));
}

#[test]
fn spearman_with_ties_by_hand() {
    // Ranks of x: 1, 2.5, 2.5, 4; of y: 1, 3, 2, 4; both means 2.5.
    // Deviations: x −1.5, 0, 0, 1.5; y −1.5, 0.5, −0.5, 1.5.
    // cov = 2.25 + 2.25 = 4.5, var_x = 4.5, var_y = 5, so ρ = 4.5 / √22.5 = 3/√10.
    let rho = spearman(&[1.0, 2.0, 2.0, 3.0], &[10.0, 30.0, 20.0, 40.0]).unwrap();
    assert!((rho - 3.0 / 10f64.sqrt()).abs() < 1e-12, "{rho}");
    // Ranks 1.5, 1.5, 3.5, 3.5 against 1.5, 3.5, 1.5, 3.5: the deviations cancel, ρ = 0.
    assert_eq!(
        spearman(&[1.0, 1.0, 2.0, 2.0], &[1.0, 2.0, 1.0, 2.0]),
        Some(0.0)
    );
}

#[test]
fn spearman_is_undefined_on_degenerate_input() {
    assert_eq!(spearman(&[], &[]), None);
    assert_eq!(spearman(&[1.0], &[2.0]), None);
    assert_eq!(spearman(&[1.0, 2.0], &[2.0]), None);
    // A constant side has rank variance 0.
    assert_eq!(spearman(&[1.0, 1.0, 1.0], &[1.0, 2.0, 3.0]), None);
    assert_eq!(spearman(&[1.0, 2.0, 3.0], &[0.0, 0.0, 0.0]), None);
    assert_eq!(spearman(&[1.0, f64::NAN, 3.0], &[1.0, 2.0, 3.0]), None);
}

/// A 6-row, 8-column map: class 1 fills rows 1–4 × columns 1–4, class 2 rows 2–3 × columns 6–7.
const MAP: [u8; 48] = [
    0, 0, 0, 0, 0, 0, 0, 0, //
    0, 1, 1, 1, 1, 0, 0, 0, //
    0, 1, 1, 1, 1, 0, 2, 2, //
    0, 1, 1, 1, 1, 0, 2, 2, //
    0, 1, 1, 1, 1, 0, 0, 0, //
    0, 0, 0, 0, 0, 0, 0, 0, //
];

#[test]
fn boundary_mask_of_a_small_map_by_hand() {
    // Radius 1: a pixel is interior only when its 3×3 square lies in the image and holds one
    // label. That leaves the 2×2 core of class 1; every background pixel touches an object or the
    // image edge, and class 2 touches the right edge.
    let mask = boundary_mask(&MAP, 8, 6, 1).unwrap();
    let interior: Vec<usize> = (0..48).filter(|&p| !mask[p]).collect();
    assert_eq!(interior, [2 * 8 + 2, 2 * 8 + 3, 3 * 8 + 2, 3 * 8 + 3]);
    // Radius 2: class 1's 4×4 block has no pixel 2 away from all its edges.
    assert!(boundary_mask(&MAP, 8, 6, 2).unwrap().iter().all(|&b| b));
    // Radius 0 looks at the pixel alone.
    assert!(boundary_mask(&MAP, 8, 6, 0).unwrap().iter().all(|&b| !b));
    // One label everywhere: only the image edge makes boundaries.
    let uniform = boundary_mask(&[4; 25], 5, 5, 1).unwrap();
    let interior: Vec<usize> = (0..25).filter(|&p| !uniform[p]).collect();
    assert_eq!(interior, [6, 7, 8, 11, 12, 13, 16, 17, 18]);
    assert_eq!(
        boundary_mask(&MAP, 8, 5, 1),
        Err(Error::LabelMapSize {
            len: 48,
            width: 8,
            height: 5
        })
    );
}

#[test]
fn angles_are_on_the_rotation_group() {
    let s = std::f32::consts::FRAC_1_SQRT_2;
    let quarter_turn_z = [s, 0.0, 0.0, s];
    let a = quaternion_angle_deg(quarter_turn_z, IDENTITY).unwrap();
    assert!((a - 90.0).abs() < 1e-5, "{a}");
    // q and −q are one rotation; the norm of the raw quaternion does not matter.
    assert_eq!(
        quaternion_angle_deg([-1.0, 0.0, 0.0, 0.0], IDENTITY),
        Some(0.0)
    );
    assert_eq!(
        quaternion_angle_deg([2.5, 0.0, 0.0, 0.0], IDENTITY),
        Some(0.0)
    );
    let half_turn_x = quaternion_angle_deg([0.0, 0.3, 0.0, 0.0], IDENTITY).unwrap();
    assert!((half_turn_x - 180.0).abs() < 1e-9, "{half_turn_x}");
    assert_eq!(quaternion_angle_deg([0.0; 4], IDENTITY), None);
    assert_eq!(
        quaternion_angle_deg([f32::NAN, 0.0, 0.0, 0.0], IDENTITY),
        None
    );
    assert_eq!(quaternion_norm([0.0, 3.0, 0.0, 4.0]), 5.0);
}

fn pixel(p: usize, predicted_wxyz: [f32; 4]) -> DensePixel {
    DensePixel {
        pixel: p,
        predicted_wxyz,
        gt_wxyz: IDENTITY,
    }
}

#[test]
fn the_accumulator_pools_frames_by_hand() {
    // Frame 1: a 5×5 image filled by one object; radius 1 makes the 16 edge pixels boundary and
    // the 9 inner ones interior. Interior pixels predict norm 2 at 0°, boundary ones norm 0.5 at 180°.
    let labels = [1u8; 25];
    let uniform = boundary_mask(&labels, 5, 5, 1).unwrap();
    let pixels: Vec<DensePixel> = (0..25)
        .map(|p| {
            if uniform[p] {
                pixel(p, [0.0, 0.5, 0.0, 0.0])
            } else {
                pixel(p, [2.0, 0.0, 0.0, 0.0])
            }
        })
        .collect();
    let mut stats = DenseQuaternionStats::new(1);
    stats.add_frame(&labels, 5, 5, &pixels).unwrap();
    let s = stats.summary();
    assert_eq!(
        (
            s.pixels,
            s.boundary_pixels,
            s.interior_pixels,
            s.spearman_pixels
        ),
        (25, 16, 9, 25)
    );
    assert_eq!(s.norm_boundary, Some(0.5));
    assert_eq!(s.norm_interior, Some(2.0));
    // Two tied groups, perfectly opposed: the low norms are the high errors.
    assert_eq!(s.norm_error_spearman, Some(-1.0));
    assert_eq!(s.boundary_radius_px, 1);

    // Frame 2: three pixels in a row, all on the image edge. A NaN norm counts in `pixels` only; a
    // zero norm counts towards the boundary mean but has no angle; background is not measured.
    let mut other = DenseQuaternionStats::new(1);
    other
        .add_frame(
            &[1, 1, 0],
            3,
            1,
            &[pixel(0, [f32::NAN, 0.0, 0.0, 0.0]), pixel(1, [0.0; 4])],
        )
        .unwrap();
    stats.merge(&other);
    let s = stats.summary();
    assert_eq!(stats.frames(), 2);
    assert_eq!(
        (
            s.pixels,
            s.boundary_pixels,
            s.interior_pixels,
            s.spearman_pixels
        ),
        (27, 17, 9, 25)
    );
    assert!((s.norm_boundary.unwrap() - 8.0 / 17.0).abs() < 1e-12);
    assert_eq!(s.norm_error_spearman, Some(-1.0));
}

#[test]
fn the_accumulator_rejects_bad_pixels_and_reports_empty_sets_as_none() {
    let mut stats = DenseQuaternionStats::new(DENSE_BOUNDARY_RADIUS_PX);
    let empty = stats.summary();
    assert_eq!(empty.pixels, 0);
    assert_eq!(
        (
            empty.norm_error_spearman,
            empty.norm_boundary,
            empty.norm_interior
        ),
        (None, None, None)
    );
    assert_eq!(empty.boundary_radius_px, 3);
    assert_eq!(
        stats.add_frame(&[0, 1], 2, 1, &[pixel(0, IDENTITY)]),
        Err(Error::NotAnObjectPixel { pixel: 0, len: 2 })
    );
    assert_eq!(
        stats.add_frame(&[0, 1], 2, 1, &[pixel(2, IDENTITY)]),
        Err(Error::NotAnObjectPixel { pixel: 2, len: 2 })
    );
    assert!(matches!(
        stats.add_frame(&[1, 1], 3, 1, &[]),
        Err(Error::LabelMapSize { .. })
    ));
    assert_eq!(stats.frames(), 0);
    // Perfect predictions: every norm 1 and every error 0, so the correlation is undefined.
    stats
        .add_frame(
            &[1; 4],
            2,
            2,
            &(0..4).map(|p| pixel(p, IDENTITY)).collect::<Vec<_>>(),
        )
        .unwrap();
    let s = stats.summary();
    assert_eq!(s.norm_error_spearman, None);
    assert_eq!(s.spearman_pixels, 4);
    assert_eq!((s.norm_boundary, s.norm_interior), (Some(1.0), None));
}

/// The definition, pixel by pixel: any label in the Chebyshev ball that differs, or a ball that
/// leaves the image.
fn boundary_brute_force(labels: &[u8], width: usize, height: usize, r: usize) -> Vec<bool> {
    let r = r as i64;
    (0..labels.len())
        .map(|p| {
            let (u, v) = ((p % width) as i64, (p / width) as i64);
            (-r..=r).any(|dv| {
                (-r..=r).any(|du| {
                    let (x, y) = (u + du, v + dv);
                    x < 0
                        || y < 0
                        || x >= width as i64
                        || y >= height as i64
                        || labels[(y as usize) * width + x as usize] != labels[p]
                })
            })
        })
        .collect()
}

fn label_map() -> impl Strategy<Value = (usize, usize, Vec<u8>)> {
    (1usize..12, 1usize..12).prop_flat_map(|(w, h)| {
        // Few labels and long runs, so that interiors exist.
        prop::collection::vec(prop_oneof![4 => Just(1u8), 1 => 0u8..3], w * h)
            .prop_map(move |labels| (w, h, labels))
    })
}

proptest! {
    #[test]
    fn boundary_mask_matches_its_definition((w, h, labels) in label_map(), r in 0usize..5) {
        prop_assert_eq!(
            boundary_mask(&labels, w, h, r).unwrap(),
            boundary_brute_force(&labels, w, h, r)
        );
    }

    #[test]
    fn spearman_is_a_symmetric_rank_statistic(
        pairs in prop::collection::vec((-20i32..20, -20i32..20), 2..60)
    ) {
        let x: Vec<f64> = pairs.iter().map(|p| f64::from(p.0)).collect();
        let y: Vec<f64> = pairs.iter().map(|p| f64::from(p.1)).collect();
        let Some(rho) = spearman(&x, &y) else {
            return Ok(());
        };
        prop_assert!((-1.0..=1.0).contains(&rho), "{}", rho);
        prop_assert_eq!(spearman(&y, &x), Some(rho));
        // A strictly increasing map of one side keeps every rank; a decreasing one flips the sign.
        let stretched: Vec<f64> = x.iter().map(|v| 3.0 * v + 7.0).collect();
        prop_assert_eq!(spearman(&stretched, &y), Some(rho));
        let flipped: Vec<f64> = y.iter().map(|v| -v).collect();
        let minus = spearman(&x, &flipped).unwrap();
        prop_assert!((minus + rho).abs() < 1e-12, "{} vs {}", minus, rho);
    }
}
