//! VOCap golden values and laws.

use adds_metrics::{AUC_MAX_DISTANCE_M, accuracy_curve, vocap_auc};
use proptest::prelude::*;

const INF: f64 = f64::INFINITY;

/// The five vectors of the reference notes (posecnn-facts.md §5.2), computed with an exact Python
/// port of the toolbox's `VOCap`; the notes list AP in [0, 1], this crate reports percent.
#[test]
fn toolbox_golden_vectors() {
    let cases: [(&[f64], f64); 5] = [
        (&[0.05], 100.0),
        (&[0.2], 0.0),
        (&[0.01, 0.02, 0.03, 0.04], 85.0),
        (&[0.01, 0.01, 0.05, INF], 70.0),
        (&[0.02, 0.5, 0.07, 0.03, INF], 50.0),
    ];
    for (errors, expected) in cases {
        let got = vocap_auc(errors, AUC_MAX_DISTANCE_M);
        assert!(
            (got - expected).abs() < 1e-9,
            "{errors:?}: got {got}, expected {expected}"
        );
    }
}

#[test]
fn misses_and_nan_count_in_the_denominator() {
    let base = vocap_auc(&[0.01, 0.03], AUC_MAX_DISTANCE_M);
    let with_miss = vocap_auc(&[0.01, 0.03, INF], AUC_MAX_DISTANCE_M);
    let with_nan = vocap_auc(&[0.01, f64::NAN, 0.03], AUC_MAX_DISTANCE_M);
    // Adding a miss scales every step height by n/(n+1).
    assert!((with_miss - base * 2.0 / 3.0).abs() < 1e-9);
    assert!((with_nan - with_miss).abs() < 1e-9);
}

#[test]
fn an_error_exactly_at_the_cap_is_kept() {
    // (0, 0.1] at height 1/2: area 0.05, i.e. 50 %.
    let got = vocap_auc(&[0.1, 0.2], AUC_MAX_DISTANCE_M);
    assert!((got - 50.0).abs() < 1e-9, "{got}");
}

#[test]
fn degenerate_inputs_give_zero() {
    assert_eq!(vocap_auc(&[], AUC_MAX_DISTANCE_M), 0.0);
    assert_eq!(vocap_auc(&[INF, INF], AUC_MAX_DISTANCE_M), 0.0);
    assert_eq!(vocap_auc(&[0.01], 0.0), 0.0);
    assert_eq!(vocap_auc(&[0.01], f64::NAN), 0.0);
    assert!(accuracy_curve(&[], 0.1).is_empty());
}

#[test]
fn curve_corners_follow_the_toolbox_steps() {
    let curve = accuracy_curve(&[0.01, 0.01, 0.05, INF], AUC_MAX_DISTANCE_M);
    let corners: Vec<(f64, f64)> = curve.iter().map(|p| (p.threshold, p.accuracy)).collect();
    assert_eq!(
        corners,
        vec![(0.0, 0.0), (0.01, 0.25), (0.05, 0.75), (0.1, 0.75)]
    );
}

fn error_vec() -> impl Strategy<Value = Vec<f64>> {
    let one = prop_oneof![
        8 => 0.0f64..0.15,
        1 => Just(INF),
        1 => Just(0.03),
    ];
    prop::collection::vec(one, 1..40)
}

proptest! {
    #[test]
    fn auc_lies_in_0_to_100(errors in error_vec()) {
        let auc = vocap_auc(&errors, AUC_MAX_DISTANCE_M);
        prop_assert!((0.0..=100.0 + 1e-9).contains(&auc), "{auc}");
    }

    #[test]
    fn shrinking_any_error_never_lowers_the_auc(
        errors in error_vec(),
        pick in any::<prop::sample::Index>(),
        factor in 0.0f64..1.0,
    ) {
        let k = pick.index(errors.len());
        let mut shrunk = errors.clone();
        shrunk[k] = if errors[k].is_finite() { errors[k] * factor } else { 0.2 * factor };
        let before = vocap_auc(&errors, AUC_MAX_DISTANCE_M);
        let after = vocap_auc(&shrunk, AUC_MAX_DISTANCE_M);
        prop_assert!(after >= before - 1e-9, "{errors:?} -> {shrunk:?}: {before} -> {after}");
    }

    #[test]
    fn auc_does_not_depend_on_order(mut errors in error_vec(), seed in any::<u64>()) {
        let before = vocap_auc(&errors, AUC_MAX_DISTANCE_M);
        let n = errors.len();
        errors.rotate_left((seed as usize) % n);
        errors.reverse();
        prop_assert!((vocap_auc(&errors, AUC_MAX_DISTANCE_M) - before).abs() < 1e-9);
    }
}
