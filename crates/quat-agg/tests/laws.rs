//! The laws every averaging aggregation obeys: sign, order, weight scale, identity and rotation.

use nalgebra::UnitQuaternion;
use proptest::prelude::*;
use quat_agg::{AggSpec, DenseSample, aggregate};
use rand::SeedableRng;
use rand::rngs::StdRng;

use crate::strategies::{angle, cluster, raw, rotation};

/// The averaging and ranking methods, whose results do not depend on the random stream.
fn deterministic_specs() -> Vec<AggSpec> {
    AggSpec::paper_set()
        .into_iter()
        .filter(|s| !matches!(s, AggSpec::Ransac(_) | AggSpec::WeightedRansac(_)))
        .collect()
}

fn run(spec: &AggSpec, samples: &[DenseSample]) -> UnitQuaternion<f32> {
    let mut rng = StdRng::seed_from_u64(1);
    aggregate(spec, samples, &mut rng).expect("a non-empty cluster has an aggregate")
}

/// Rounding differs between summation orders; 1e-3 rad is far below any real disagreement.
const REORDER_TOLERANCE_RAD: f32 = 1e-3;

proptest! {
    #[test]
    fn flipping_signs_changes_nothing(samples in cluster(), flips in prop::collection::vec(any::<bool>(), 40)) {
        let flipped: Vec<DenseSample> = samples
            .iter()
            .zip(&flips)
            .map(|(s, &f)| DenseSample::new(s.wxyz.map(|c| if f { -c } else { c }), s.seg_confidence))
            .collect();
        for spec in AggSpec::paper_set() {
            // RANSAC scores |q·q̂|, so the same seed draws the same hypotheses and the same winner.
            let a = run(&spec, &samples);
            let b = run(&spec, &flipped);
            prop_assert!(angle(&a, &b) < 1e-5, "{spec}: {}", angle(&a, &b));
        }
    }

    #[test]
    fn permuting_changes_nothing(samples in cluster().prop_flat_map(|s| (Just(s.clone()), Just(s).prop_shuffle()))) {
        let (samples, shuffled) = samples;
        for spec in deterministic_specs() {
            let a = run(&spec, &samples);
            let b = run(&spec, &shuffled);
            prop_assert!(angle(&a, &b) < REORDER_TOLERANCE_RAD, "{spec}: {}", angle(&a, &b));
        }
    }

    #[test]
    fn scaling_every_weight_changes_nothing(samples in cluster(), scale in 0.1_f32..10.0) {
        let scaled: Vec<DenseSample> = samples
            .iter()
            .map(|s| DenseSample::new(s.wxyz.map(|c| c * scale), s.seg_confidence * scale))
            .collect();
        for spec in deterministic_specs() {
            let a = run(&spec, &samples);
            let b = run(&spec, &scaled);
            prop_assert!(angle(&a, &b) < REORDER_TOLERANCE_RAD, "{spec}: {}", angle(&a, &b));
        }
    }

    #[test]
    fn identical_samples_give_their_rotation(
        q in rotation(),
        copies in prop::collection::vec((0.2_f32..2.0, any::<bool>()), 1..30),
    ) {
        let samples: Vec<DenseSample> = copies.iter().map(|&(norm, flip)| raw(&q, 1.0, flip, norm)).collect();
        for spec in AggSpec::paper_set() {
            let result = run(&spec, &samples);
            prop_assert!(angle(&result, &q) < 1e-4, "{spec}: {}", angle(&result, &q));
            prop_assert!(result.w >= 0.0, "{spec}: result outside w ≥ 0");
        }
    }

    #[test]
    fn rotating_every_sample_rotates_the_result(samples in cluster(), r in rotation()) {
        let rotated: Vec<DenseSample> = samples
            .iter()
            .map(|s| {
                let q = nalgebra::Quaternion::new(s.wxyz[0], s.wxyz[1], s.wxyz[2], s.wxyz[3]);
                let rq = r.into_inner() * q;
                DenseSample::new([rq.w, rq.i, rq.j, rq.k], s.seg_confidence)
            })
            .collect();
        for spec in deterministic_specs() {
            let a = r * run(&spec, &samples);
            let b = run(&spec, &rotated);
            prop_assert!(angle(&a, &b) < REORDER_TOLERANCE_RAD, "{spec}: {}", angle(&a, &b));
        }
    }
}
