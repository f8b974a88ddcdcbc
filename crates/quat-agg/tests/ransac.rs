//! RANSAC and weighted RANSAC: recovery under outliers, determinism, refinement and invariances.

use nalgebra::{UnitQuaternion, Vector3};
use proptest::prelude::*;
use quat_agg::{
    AggSpec, DenseSample, InlierThreshold, RansacConfig, RansacVariant, Weighting, aggregate,
    angle_between, markley_average, ransac,
};
use rand::SeedableRng;
use rand::rngs::StdRng;

use crate::strategies::{angle, raw, rotation};

/// 60 % exact copies of `truth` with random norms and signs, and 40 % outliers at 0.5 rad or more.
fn contaminated() -> impl Strategy<Value = (UnitQuaternion<f32>, Vec<DenseSample>)> {
    let inlier = (0.2_f32..2.0, any::<bool>());
    let outlier = (
        prop::array::uniform3(-1.0_f32..1.0),
        0.5_f32..3.1,
        0.2_f32..2.0,
        any::<bool>(),
    );
    (
        rotation(),
        prop::collection::vec(inlier, 6..60),
        prop::collection::vec(outlier, 4..40),
    )
        .prop_map(|(truth, inliers, outliers)| {
            let n_inliers = inliers.len();
            // 40 % of the total: n_outliers = 2/3 · n_inliers, from the generated pool.
            let n_outliers = (n_inliers * 2 / 3).min(outliers.len());
            let mut samples: Vec<DenseSample> = inliers
                .iter()
                .map(|&(norm, flip)| raw(&truth, norm, flip, 1.0))
                .collect();
            for &(axis, angle_rad, norm, flip) in outliers.iter().take(n_outliers) {
                let axis = Vector3::from(axis) + Vector3::new(1e-3, 0.0, 0.0);
                let q = truth * UnitQuaternion::new(axis.normalize() * angle_rad);
                samples.push(raw(&q, norm, flip, 1.0));
            }
            // Interleave so that inliers are not all at the front.
            samples.sort_by(|a, b| a.wxyz[3].total_cmp(&b.wxyz[3]));
            (truth, samples)
        })
}

fn threshold(t: f32) -> InlierThreshold {
    InlierThreshold::from_rad(t).unwrap()
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(64))]

    #[test]
    fn ransac_recovers_exact_samples_among_forty_percent_outliers((truth, samples) in contaminated(), seed in any::<u64>()) {
        for spec in [AggSpec::Ransac(threshold(0.2)), AggSpec::WeightedRansac(threshold(0.2))] {
            let mut rng = StdRng::seed_from_u64(seed);
            let result = aggregate(&spec, &samples, &mut rng).unwrap();
            prop_assert!(angle(&result, &truth) < 1e-6, "{spec}: {}", angle(&result, &truth));
        }
    }

    #[test]
    fn the_same_seed_gives_the_same_outcome((_, samples) in contaminated(), seed in any::<u64>()) {
        for variant in [RansacVariant::Uniform, RansacVariant::Weighted(Weighting::Norm)] {
            let config = RansacConfig { refine: true, ..RansacConfig::convposecnn(variant, threshold(0.3)) };
            let a = ransac(&samples, &config, &mut StdRng::seed_from_u64(seed)).unwrap();
            let b = ransac(&samples, &config, &mut StdRng::seed_from_u64(seed)).unwrap();
            prop_assert_eq!(a.hypothesis_index, b.hypothesis_index);
            prop_assert_eq!(a.inlier_count, b.inlier_count);
            prop_assert_eq!(a.rotation.coords, b.rotation.coords);
            prop_assert_eq!(a.refined.map(|q| q.coords), b.refined.map(|q| q.coords));
        }
    }

    #[test]
    fn rotating_every_sample_rotates_the_ransac_result((_, samples) in contaminated(), r in rotation(), seed in any::<u64>()) {
        let rotated: Vec<DenseSample> = samples
            .iter()
            .map(|s| {
                let q = nalgebra::Quaternion::new(s.wxyz[0], s.wxyz[1], s.wxyz[2], s.wxyz[3]);
                let rq = r.into_inner() * q;
                DenseSample::new([rq.w, rq.i, rq.j, rq.k], s.seg_confidence)
            })
            .collect();
        // Uniform draws depend only on the number of usable samples, so both runs draw the same indices.
        let spec = AggSpec::Ransac(threshold(0.2));
        let a = r * aggregate(&spec, &samples, &mut StdRng::seed_from_u64(seed)).unwrap();
        let b = aggregate(&spec, &rotated, &mut StdRng::seed_from_u64(seed)).unwrap();
        prop_assert!(angle(&a, &b) < 1e-4, "{}", angle(&a, &b));
    }
}

#[test]
fn outcome_reports_inliers_and_refines_them() {
    let truth = UnitQuaternion::from_euler_angles(0.5, -0.2, 1.0);
    let mut samples = Vec::new();
    // 30 inliers within 0.05 rad of the truth, 20 outliers at least 1 rad away.
    for i in 0..30 {
        let noise = Vector3::new(
            (i % 3) as f32 - 1.0,
            (i % 5) as f32 - 2.0,
            (i % 7) as f32 - 3.0,
        ) * 0.008;
        samples.push(raw(
            &(truth * UnitQuaternion::new(noise)),
            1.0 + (i % 4) as f32 * 0.1,
            i % 2 == 0,
            1.0,
        ));
    }
    for i in 0..20 {
        let q = truth * UnitQuaternion::new(Vector3::new(1.0 + 0.1 * i as f32, 0.3, -0.2));
        samples.push(raw(&q, 0.5, false, 1.0));
    }
    let config = RansacConfig {
        refine: true,
        ..RansacConfig::convposecnn(RansacVariant::Uniform, threshold(0.2))
    };
    let outcome = ransac(&samples, &config, &mut StdRng::seed_from_u64(11)).unwrap();
    assert!(outcome.hypothesis_index < 30);
    assert_eq!(outcome.inlier_count, 30);
    assert_eq!(outcome.inlier_weight, 30.0);
    assert!(angle(&outcome.rotation, &truth) < 0.1);
    let refined = outcome.refined.unwrap();
    let inlier_mean = markley_average(&samples[..30], Weighting::Unit).unwrap();
    assert!(angle_between(&refined, &inlier_mean) < 1e-5);

    let weighted = RansacConfig {
        refine: true,
        ..RansacConfig::convposecnn(RansacVariant::Weighted(Weighting::Norm), threshold(0.2))
    };
    let outcome = ransac(&samples, &weighted, &mut StdRng::seed_from_u64(11)).unwrap();
    let expected_weight: f64 = samples[..30]
        .iter()
        .map(|s| f64::from(s.norm_weight()))
        .sum();
    assert_eq!(outcome.inlier_count, 30);
    assert!((outcome.inlier_weight - expected_weight).abs() < 1e-4);
    let norm_mean = markley_average(&samples[..30], Weighting::Norm).unwrap();
    assert!(angle_between(&outcome.refined.unwrap(), &norm_mean) < 1e-5);
}

#[test]
fn weighted_ransac_prefers_heavy_clusters_and_plain_ransac_large_ones() {
    let big = UnitQuaternion::from_euler_angles(0.0, 0.0, 0.0);
    let heavy = UnitQuaternion::from_euler_angles(0.0, 0.0, 2.0);
    // Ten light samples against five samples with ten times the norm.
    let mut samples: Vec<DenseSample> = (0..10).map(|_| raw(&big, 0.1, false, 1.0)).collect();
    samples.extend((0..5).map(|_| raw(&heavy, 1.0, false, 1.0)));
    let mut rng = StdRng::seed_from_u64(9);
    let plain = aggregate(&AggSpec::Ransac(threshold(0.2)), &samples, &mut rng).unwrap();
    let weighted = aggregate(&AggSpec::WeightedRansac(threshold(0.2)), &samples, &mut rng).unwrap();
    assert!(angle(&plain, &big) < 1e-6);
    assert!(angle(&weighted, &heavy) < 1e-6);
}

#[test]
fn the_threshold_is_strict_and_pi_accepts_all_but_orthogonal_samples() {
    let id = UnitQuaternion::identity();
    let samples = [
        raw(&id, 1.0, false, 1.0),
        raw(
            &UnitQuaternion::from_euler_angles(0.0, 0.0, 3.0),
            1.0,
            false,
            1.0,
        ),
    ];
    let config = RansacConfig::convposecnn(
        RansacVariant::Uniform,
        InlierThreshold::from_rad(std::f32::consts::PI).unwrap(),
    );
    let outcome = ransac(&samples, &config, &mut StdRng::seed_from_u64(0)).unwrap();
    assert_eq!(outcome.inlier_count, 2);
    // A rotation by π about z is orthogonal to the identity as a quaternion: distance π, never below π.
    let orthogonal = [
        raw(&id, 1.0, false, 1.0),
        DenseSample::new([0.0, 0.0, 0.0, 1.0], 1.0),
    ];
    let outcome = ransac(&orthogonal, &config, &mut StdRng::seed_from_u64(0)).unwrap();
    assert_eq!(outcome.inlier_count, 1);
}
