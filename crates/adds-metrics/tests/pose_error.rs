//! ADD, ADD-S, rotation and translation errors: known values and laws.

use crate::common::{box_model, pose, ring};
use adds_metrics::{
    Error, ModelPoints, add, add_rotation_only, add_s, add_s_brute_force, add_s_rotation_only,
    rotation_error_deg, translation_error_m,
};
use nalgebra::{Isometry3, Point3, Translation3, UnitQuaternion, Vector3};
use proptest::prelude::*;
use std::f32::consts::{PI, TAU};

/// Metre-level tolerance for f32 pose arithmetic on models of about 10 cm at about 1 m.
const TOL_M: f32 = 2e-6;

fn arb_pose() -> impl Strategy<Value = Isometry3<f32>> {
    (
        prop::array::uniform3(-PI..PI),
        prop::array::uniform3(-0.3f32..0.3),
        0.4f32..1.5,
    )
        .prop_map(|(aa, t, z)| pose(aa, [t[0], t[1], z]))
}

/// A pose near `base`: up to about 0.3 rad and 5 cm away.
fn arb_nearby(base: Isometry3<f32>) -> impl Strategy<Value = Isometry3<f32>> {
    (
        prop::array::uniform3(-0.2f32..0.2),
        prop::array::uniform3(-0.03f32..0.03),
    )
        .prop_map(move |(aa, t)| pose(aa, t) * base)
}

/// Three rings at different heights: invariant under rotations by 2π/12 about z.
fn symmetric_model() -> (ModelPoints, usize) {
    let folds = 12;
    let mut points = ring(folds * 10, 0.05, -0.03);
    points.extend(ring(folds * 10, 0.04, 0.0));
    points.extend(ring(folds * 5, 0.02, 0.04));
    (ModelPoints::new(&points).expect("finite"), folds)
}

#[test]
fn pure_translation_offset_gives_its_length() {
    let model = box_model([0.1, 0.06, 0.2], 12);
    let gt = pose([0.3, -0.2, 0.1], [0.0, 0.05, 0.9]);
    let est = Isometry3::translation(0.0, 0.0, 0.01) * gt;
    assert!((add(&model, &est, &gt) - 0.01).abs() < TOL_M);
    assert!((translation_error_m(&est, &gt) - 0.01).abs() < 1e-7);
    assert!(rotation_error_deg(&est, &gt) < 0.01);
    assert!(add_rotation_only(&model, &est, &gt) < TOL_M);
    assert!(add_s_rotation_only(&model, &est, &gt) < TOL_M);
}

#[test]
fn rotation_error_of_a_known_angle() {
    let gt = pose([0.1, 0.2, -0.4], [0.0, 0.0, 1.0]);
    let delta = UnitQuaternion::from_axis_angle(&Vector3::y_axis(), 30f32.to_radians());
    let est = Isometry3::from_parts(gt.translation, delta * gt.rotation);
    assert!((rotation_error_deg(&est, &gt) - 30.0).abs() < 1e-3);
    assert!((rotation_error_deg(&gt, &est) - 30.0).abs() < 1e-3);
    let flipped = Isometry3::from_parts(
        gt.translation,
        UnitQuaternion::from_axis_angle(&Vector3::x_axis(), PI) * gt.rotation,
    );
    assert!((rotation_error_deg(&flipped, &gt) - 180.0).abs() < 1e-2);
}

#[test]
fn rotation_only_ignores_translation() {
    let model = box_model([0.1, 0.06, 0.2], 8);
    let rotation = [0.4, 0.1, -0.7];
    let est = pose(rotation, [0.2, -0.1, 1.3]);
    let gt = pose(rotation, [0.0, 0.0, 0.7]);
    assert!(add(&model, &est, &gt) > 0.5);
    assert!(add_rotation_only(&model, &est, &gt) < TOL_M);
    assert!(add_s_rotation_only(&model, &est, &gt) < TOL_M);
}

#[test]
fn adds_is_blind_to_the_symmetry_but_add_is_not() {
    let (model, folds) = symmetric_model();
    let gt = pose([0.5, -0.3, 0.2], [0.05, 0.0, 0.8]);
    let turn = pose([0.0, 0.0, TAU / folds as f32], [0.0; 3]);
    let est = gt * turn;
    assert!(add(&model, &est, &gt) > 0.01);
    assert!(add_s(&model, &est, &gt) < 1e-5);
}

#[test]
fn model_construction_rejects_bad_points() {
    assert_eq!(ModelPoints::new(&[]).unwrap_err(), Error::EmptyModel);
    let points = [Point3::new(0.0, 0.0, 0.0), Point3::new(f32::NAN, 0.0, 1.0)];
    assert!(matches!(
        ModelPoints::new(&points),
        Err(Error::NonFinitePoint { index: 1, .. })
    ));
    let model = ModelPoints::new(&points[..1]).expect("one finite point");
    assert_eq!(model.len(), 1);
    assert!(!model.is_empty());
    assert_eq!(model.points(), &points[..1]);
}

#[test]
fn tree_search_equals_brute_force_on_a_ycb_sized_model() {
    // 2,646 points give the tree as many levels as a YCB-Video model's 2,621.
    let model = box_model([0.1, 0.07, 0.2], 21);
    assert!(model.len() > 2600);
    let gt = pose([0.4, -1.1, 2.0], [0.05, -0.1, 0.9]);
    for (rot, trans) in [
        ([0.0, 0.0, 0.0], [0.0, 0.0, 0.0]),
        ([0.01, -0.02, 0.005], [0.003, 0.0, -0.002]),
        ([0.12, 0.08, -0.15], [0.02, -0.025, 0.01]),
        ([0.5, -0.4, 0.3], [0.1, 0.05, -0.08]),
        ([2.5, 1.0, -0.5], [0.3, 0.2, 0.4]),
    ] {
        let est = gt * pose(rot, trans);
        assert_eq!(
            add_s(&model, &est, &gt),
            add_s_brute_force(&model, &est, &gt)
        );
        let rotation_only =
            |p: &Isometry3<f32>| Isometry3::from_parts(Translation3::identity(), p.rotation);
        assert_eq!(
            add_s_rotation_only(&model, &est, &gt),
            add_s_brute_force(&model, &rotation_only(&est), &rotation_only(&gt))
        );
    }
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(48))]

    #[test]
    fn add_of_identical_poses_is_zero(p in arb_pose()) {
        let model = box_model([0.08, 0.12, 0.05], 6);
        prop_assert_eq!(add(&model, &p, &p), 0.0);
        prop_assert!(add_s(&model, &p, &p) < TOL_M);
        prop_assert!(rotation_error_deg(&p, &p) < 0.05);
        prop_assert_eq!(translation_error_m(&p, &p), 0.0);
    }

    #[test]
    fn adds_never_exceeds_add(
        (gt, est) in arb_pose().prop_flat_map(|gt| (Just(gt), arb_nearby(gt)))
    ) {
        let model = box_model([0.1, 0.16, 0.22], 7);
        let add_m = add(&model, &est, &gt);
        let adds_m = add_s(&model, &est, &gt);
        prop_assert!(adds_m <= add_m + TOL_M, "ADD-S {adds_m} > ADD {add_m}");
        prop_assert!(
            add_s_rotation_only(&model, &est, &gt) <= add_rotation_only(&model, &est, &gt) + TOL_M
        );
    }

    #[test]
    fn tree_search_equals_brute_force(
        gt in arb_pose(),
        est in arb_pose(),
        extents in prop::array::uniform3(0.01f32..0.3),
    ) {
        let model = box_model(extents, 9);
        prop_assert_eq!(add_s(&model, &est, &gt), add_s_brute_force(&model, &est, &gt));
    }

    #[test]
    fn adds_is_invariant_under_the_model_symmetry(
        (gt, est) in arb_pose().prop_flat_map(|gt| (Just(gt), arb_nearby(gt))),
        k in 1usize..12,
    ) {
        let (model, folds) = symmetric_model();
        let turn = pose([0.0, 0.0, TAU * k as f32 / folds as f32], [0.0; 3]);
        let plain = add_s(&model, &est, &gt);
        let turned = add_s(&model, &(est * turn), &gt);
        prop_assert!((plain - turned).abs() < 1e-5, "{plain} vs {turned}");
    }
}
