//! Behaviour of the averaging methods: optimality, weights, hemispheres, pruning and degenerate input.

use nalgebra::{UnitQuaternion, Vector3};
use proptest::prelude::*;
use quat_agg::{
    AggSpec, DenseSample, DropFraction, Hemisphere, Weighting, aggregate, markley_average,
    most_confident, most_confident_index, naive_average, pruned, unit_quat_from_wxyz,
};
use rand::SeedableRng;
use rand::rngs::StdRng;

use crate::strategies::{angle, cluster, raw};

/// Σ wᵢ ‖R(q) − R(qᵢ)‖²_F, the cost that Markley's average minimises, in f64.
fn markley_cost(q: &UnitQuaternion<f32>, samples: &[DenseSample], weighting: Weighting) -> f64 {
    let r = q.to_rotation_matrix().matrix().cast::<f64>();
    samples
        .iter()
        .map(|s| {
            let qi = unit_quat_from_wxyz(s.wxyz).unwrap();
            let ri = qi.to_rotation_matrix().matrix().cast::<f64>();
            f64::from(weighting.weight_of(s)) * (r - ri).norm_squared()
        })
        .sum()
}

proptest! {
    #[test]
    fn markley_minimises_its_cost(samples in cluster(), probe in prop::array::uniform3(-1.0_f32..1.0)) {
        for weighting in [Weighting::Unit, Weighting::Norm, Weighting::Segmentation] {
            let mean = markley_average(&samples, weighting).unwrap();
            let best = markley_cost(&mean, &samples, weighting);
            // A perturbation of 0.01 rad raises the cost by a multiple of 1e-4 · Σw; rounding is far smaller.
            let nearby = mean * UnitQuaternion::new(Vector3::from(probe).normalize() * 0.01);
            prop_assert!(best <= markley_cost(&nearby, &samples, weighting) + 1e-6);
            for s in &samples {
                let candidate = unit_quat_from_wxyz(s.wxyz).unwrap();
                prop_assert!(best <= markley_cost(&candidate, &samples, weighting) + 1e-6);
            }
        }
    }
}

#[test]
fn weights_pull_the_average_towards_heavy_samples() {
    let light = UnitQuaternion::from_euler_angles(0.0, 0.0, 0.0);
    let heavy = UnitQuaternion::from_euler_angles(0.0, 0.0, 1.0);
    // Norm 1 against norm 3, and confidence 0.9 against 0.1, so norm and segm. weights pull opposite ways.
    let samples = [raw(&light, 1.0, false, 0.9), raw(&heavy, 3.0, true, 0.1)];
    let unit = markley_average(&samples, Weighting::Unit).unwrap();
    let norm = markley_average(&samples, Weighting::Norm).unwrap();
    let segm = markley_average(&samples, Weighting::Segmentation).unwrap();
    assert!((angle(&unit, &light) - 0.5).abs() < 1e-4);
    assert!(angle(&norm, &heavy) < 0.3, "{}", angle(&norm, &heavy));
    assert!(angle(&segm, &light) < 0.1, "{}", angle(&segm, &light));
}

#[test]
fn naive_alignment_undoes_sign_flips_that_the_raw_sum_suffers_from() {
    let a = UnitQuaternion::from_euler_angles(0.2, 0.0, 0.0);
    let b = UnitQuaternion::from_euler_angles(0.4, 0.0, 0.0);
    let samples = [
        raw(&a, 1.0, false, 1.0),
        raw(&b, 1.0, false, 1.0),
        raw(&b, 1.0, true, 1.0),
    ];
    let aligned = naive_average(&samples, Hemisphere::AlignedTo(a)).unwrap();
    let expected = naive_average(&samples[..2], Hemisphere::AsPredicted).unwrap();
    assert!(
        angle(
            &aligned,
            &UnitQuaternion::from_euler_angles(1.0 / 3.0, 0.0, 0.0)
        ) < 1e-2
    );
    assert!(
        angle(
            &naive_average(
                &[samples[0], samples[1], samples[1]],
                Hemisphere::AsPredicted
            )
            .unwrap(),
            &aligned
        ) < 1e-5
    );
    // Without alignment the flipped copy cancels the other one and only `a` remains.
    let as_predicted = naive_average(&samples, Hemisphere::AsPredicted).unwrap();
    assert!(angle(&as_predicted, &a) < 1e-5);
    assert!(angle(&expected, &UnitQuaternion::from_euler_angles(0.3, 0.0, 0.0)) < 1e-5);
}

#[test]
fn pruning_drops_the_least_confident_fraction() {
    let good = UnitQuaternion::from_euler_angles(0.1, 0.2, 0.3);
    let bad = UnitQuaternion::from_euler_angles(2.0, -1.0, 0.5);
    // Four confident samples of `good` and twelve weak ones of `bad`: λ = 0.75 keeps exactly the four.
    let mut samples: Vec<DenseSample> = (0..4)
        .map(|i| raw(&good, 2.0 + i as f32 * 0.1, i % 2 == 0, 1.0))
        .collect();
    samples.extend((0..12).map(|i| raw(&bad, 0.5 + i as f32 * 0.01, false, 1.0)));
    let kept = pruned(&samples, DropFraction::new(0.75).unwrap()).unwrap();
    assert!(angle(&kept, &good) < 1e-5);
    // λ = 0.5 keeps the eight largest norms: the four good samples and the last four bad ones.
    let half = pruned(&samples, DropFraction::new(0.5).unwrap()).unwrap();
    let top_eight = markley_average(
        &samples[..4]
            .iter()
            .chain(&samples[12..])
            .copied()
            .collect::<Vec<_>>(),
        Weighting::Norm,
    )
    .unwrap();
    assert!(angle(&half, &top_eight) < 1e-5);
    assert!(angle(&half, &good) > 1e-2);
    // λ = 0 is the norm-weighted Markley average of everything.
    let all = pruned(&samples, DropFraction::new(0.0).unwrap()).unwrap();
    let markley = markley_average(&samples, Weighting::Norm).unwrap();
    assert!(angle(&all, &markley) < 1e-5);
}

#[test]
fn single_is_the_largest_norm() {
    let q = |z: f32| UnitQuaternion::from_euler_angles(0.0, 0.0, z);
    let samples = [
        raw(&q(0.1), 1.0, false, 1.0),
        raw(&q(0.2), 1.5, true, 0.1),
        raw(&q(0.3), 1.2, false, 1.0),
    ];
    assert_eq!(most_confident_index(&samples), Some(1));
    assert!(angle(&most_confident(&samples).unwrap(), &q(0.2)) < 1e-6);
}

#[test]
fn degenerate_input_gives_none() {
    let mut rng = StdRng::seed_from_u64(3);
    let zero = DenseSample::new([0.0; 4], 1.0);
    let nan = DenseSample::new([f32::NAN, 1.0, 0.0, 0.0], 1.0);
    let inf = DenseSample::new([f32::INFINITY, 0.0, 0.0, 0.0], 1.0);
    for spec in AggSpec::paper_set() {
        assert!(
            aggregate(&spec, &[], &mut rng).is_none(),
            "{spec} on empty input"
        );
        assert!(
            aggregate(&spec, &[zero, nan, inf], &mut rng).is_none(),
            "{spec} on unusable input"
        );
    }
    let q = raw(
        &UnitQuaternion::from_euler_angles(0.1, 0.2, 0.3),
        1.0,
        false,
        0.0,
    );
    let negative = DenseSample {
        seg_confidence: -1.0,
        ..q
    };
    assert!(markley_average(&[q, negative], Weighting::Segmentation).is_none());
    assert!(markley_average(&[q, negative], Weighting::Unit).is_some());
}

proptest! {
    #[test]
    fn unusable_samples_are_skipped(
        samples in cluster(),
        positions in prop::collection::vec(0_usize..40, 1..6),
        kind in 0_usize..4,
    ) {
        let bad = [
            DenseSample::new([f32::NAN, 0.0, 0.0, 1.0], 1.0),
            DenseSample::new([0.0, f32::NEG_INFINITY, 0.0, 1.0], 1.0),
            DenseSample::new([0.0; 4], 1.0),
            DenseSample::new([1.0, 0.0, 0.0, 0.0], f32::NAN),
        ][kind];
        let mut mixed = samples.clone();
        for &p in &positions {
            mixed.insert(p.min(mixed.len()), bad);
        }
        let segm = AggSpec::Markley(Weighting::Segmentation);
        let mut rng = StdRng::seed_from_u64(5);
        for spec in AggSpec::paper_set() {
            if matches!(spec, AggSpec::Ransac(_) | AggSpec::WeightedRansac(_)) {
                continue;
            }
            // A NaN confidence only makes the sample unusable for segm. weights.
            if kind == 3 && spec != segm {
                continue;
            }
            let clean = aggregate(&spec, &samples, &mut rng).unwrap();
            let with_bad = aggregate(&spec, &mixed, &mut rng).unwrap();
            prop_assert!(angle(&clean, &with_bad) < 1e-3, "{spec}: {}", angle(&clean, &with_bad));
        }
    }
}
