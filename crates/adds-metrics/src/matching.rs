//! Matching a method's estimates to the ground-truth instances of a frame, by class, as YCB-Video scores them.
//!
//! The YCB-Video toolbox (`evaluate_poses_keyframe.m`) scores every ground-truth instance against
//! the estimate of its class (`find(rois(:, 2) == cls_index)`), and an instance whose class has no
//! estimate is a miss, which every AUC counts as an infinite error. PoseCNN gives at most one
//! estimate per class and frame; where a method gives more, the first one counts. No geometry takes
//! part, unlike BOP's `pose_matching.py`, which assigns estimates to instances by their error.

/// For each ground-truth instance, given by its class id, the index into `estimate_classes` of the
/// estimate it is scored against: the first estimate of its class; `None` when its class has no
/// estimate (a miss).
///
/// `estimate_classes[i]` is the class id of estimate i, in the method's order. Several instances
/// of one class all take that class's first estimate, and an estimate of a class with no instance
/// is never used. The result has one entry per entry of `gt_classes`, in the same order.
///
/// ```
/// use adds_metrics::match_by_class;
///
/// // Estimates of classes 5 and 2; instances of classes 2, 7 and 2.
/// assert_eq!(match_by_class(&[5, 2], &[2, 7, 2]), [Some(1), None, Some(1)]);
/// ```
pub fn match_by_class(estimate_classes: &[u8], gt_classes: &[u8]) -> Vec<Option<usize>> {
    gt_classes
        .iter()
        .map(|gt| estimate_classes.iter().position(|c| c == gt))
        .collect()
}
