//! Matching estimates to ground-truth instances by class, YCB-Video's rule.

use adds_metrics::match_by_class;

#[test]
fn an_instance_takes_the_estimate_of_its_class() {
    assert_eq!(
        match_by_class(&[3, 1, 4], &[4, 1, 3]),
        [Some(2), Some(1), Some(0)]
    );
}

#[test]
fn a_class_without_an_estimate_is_missed() {
    assert_eq!(match_by_class(&[1], &[1, 2]), [Some(0), None]);
    assert_eq!(match_by_class(&[], &[6, 6]), [None, None]);
    assert!(match_by_class(&[1, 2], &[]).is_empty());
}

#[test]
fn instances_of_one_class_share_its_first_estimate() {
    // Two instances of class 5 and two estimates of it: both instances take the first.
    assert_eq!(
        match_by_class(&[5, 2, 5], &[5, 5, 2]),
        [Some(0), Some(0), Some(1)]
    );
}
