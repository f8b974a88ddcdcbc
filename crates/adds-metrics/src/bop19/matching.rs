//! Matching of estimates to ground-truth poses, as bop_toolkit's `pose_matching.match_poses`
//! and the scripts that prepare its inputs (`eval_calc_errors.py`, `eval_calc_scores.py`).
//!
//! For BOP19 (localisation, `n_top = -1`, `visib_gt_min = -1`), per image and object:
//!
//! 1. [`top_estimates`]: the `inst_count` estimates of the target with the highest score
//!    (Python's `sorted(…, reverse=True)`: stable, so equal scores keep the results file's order).
//!    Only these have errors computed, against every ground truth of the object in the image.
//! 2. [`valid_gts`]: in each image, the ground truths sorted by decreasing `visib_fract` (stable)
//!    and taken greedily, `inst_count` per target object; the rest are not valid (they are neither
//!    counted as targets nor matched).
//! 3. [`match_poses`]: estimates in order of decreasing score (stable) each take the valid, not
//!    yet matched ground truth with the lowest error strictly below the threshold; equal errors
//!    go to the lower ground-truth id (bop_toolkit iterates its ids in ascending order and keeps
//!    the first strict minimum).
//!
//! Errors are the normalised ones ([`normalise_mssd`](super::normalise_mssd),
//! [`normalise_mspd`](super::normalise_mspd)) and thresholds those of
//! [`score`](super::score).

use std::cmp::Ordering;
use std::collections::HashMap;

/// Python's float ordering on a sort key: -0.0 ties with 0.0; NaN (whose place in a Python sort
/// depends on the input order) ranks with −∞, so that the sort below is a total order.
fn key(v: f64) -> f64 {
    if v.is_nan() {
        f64::NEG_INFINITY
    } else if v == 0.0 {
        0.0
    } else {
        v
    }
}

/// Indices of `values` in order of decreasing value, stable (Python's
/// `sorted(range(n), key=…, reverse=True)`).
fn descending_stable(values: &[f64]) -> Vec<usize> {
    let mut order: Vec<usize> = (0..values.len()).collect();
    order.sort_by(|&a, &b| key(values[b]).total_cmp(&key(values[a])));
    order
}

/// The estimates `eval_calc_errors.py` evaluates for one target: indices into `scores` (the
/// estimates of one object in one image, in results-file order) of the `count` highest scores,
/// best first; equal scores keep the file order. `None` keeps all (bop_toolkit's `n_top = 0`).
pub fn top_estimates(scores: &[f64], count: Option<usize>) -> Vec<usize> {
    let mut order = descending_stable(scores);
    if let Some(n) = count {
        order.truncate(n);
    }
    order
}

/// One ground-truth pose of an image, for [`valid_gts`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GtInstance {
    /// The object id.
    pub obj_id: u32,
    /// `visib_fract` of `scene_gt_info.json`.
    pub visib_fract: f64,
}

/// One estimation target of an image (`test_targets_bop19.json`: an object and how many of its
/// instances are to be found).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Target {
    /// The object id.
    pub obj_id: u32,
    /// `inst_count`.
    pub inst_count: usize,
}

/// Which ground truths of one image are valid, as `eval_calc_scores.py` decides (localisation).
///
/// `gts` are the image's ground truths in `scene_gt.json` order (their index is the gt id),
/// `targets` the image's targets; when an object is listed twice, the later entry counts (the
/// script keeps targets in a dict).
///
/// - `visib_gt_min < 0` (BOP19's `-1`): the ground truths in order of decreasing `visib_fract`
///   (stable: equal fractions in gt-id order) are taken while their object still has some of its
///   `inst_count` to fill.
/// - `visib_gt_min ≥ 0`: a ground truth is valid when its object is a target and
///   `visib_fract ≥ visib_gt_min`.
pub fn valid_gts(gts: &[GtInstance], targets: &[Target], visib_gt_min: f64) -> Vec<bool> {
    let mut to_add: HashMap<u32, usize> = HashMap::with_capacity(targets.len());
    for t in targets {
        to_add.insert(t.obj_id, t.inst_count);
    }
    if visib_gt_min >= 0.0 {
        return gts
            .iter()
            .map(|g| to_add.contains_key(&g.obj_id) && g.visib_fract >= visib_gt_min)
            .collect();
    }
    let visib: Vec<f64> = gts.iter().map(|g| g.visib_fract).collect();
    let mut valid = vec![false; gts.len()];
    for gt_id in descending_stable(&visib) {
        if let Some(left) = to_add.get_mut(&gts[gt_id].obj_id)
            && *left > 0
        {
            valid[gt_id] = true;
            *left -= 1;
        }
    }
    valid
}

/// One estimate of one object in one image, for [`match_poses`].
#[derive(Debug, Clone, PartialEq)]
pub struct MatchEstimate {
    /// Confidence score of the results file.
    pub score: f64,
    /// `(gt id, normalised error)` against each ground truth of the same object in the image;
    /// gt ids index the image's ground truths (and its validity mask). Any order.
    pub errors: Vec<(usize, f64)>,
}

/// `pose_matching.match_poses` with one threshold: for each estimate, the gt id it is matched
/// to, or `None`.
///
/// Estimates are visited by decreasing score, equal scores in slice order (pass them in
/// results-file order, as [`top_estimates`] selects them). Each takes, among the valid
/// (`gt_valid[gt]`) ground truths not matched yet, the one with the lowest error, if that error
/// is strictly below `threshold`; equal lowest errors go to the lower gt id. NaN errors never
/// match.
///
/// # Panics
///
/// If a gt id is out of range of `gt_valid` (bop_toolkit raises too).
pub fn match_poses(
    estimates: &[MatchEstimate],
    gt_valid: &[bool],
    threshold: f64,
) -> Vec<Option<usize>> {
    let scores: Vec<f64> = estimates.iter().map(|e| e.score).collect();
    let mut matched_gt = vec![false; gt_valid.len()];
    let mut out = vec![None; estimates.len()];
    for est_ix in descending_stable(&scores) {
        let mut best: Option<(usize, f64)> = None;
        for &(gt, err) in &estimates[est_ix].errors {
            if !gt_valid[gt] || matched_gt[gt] {
                continue;
            }
            let best_err = best.map_or(threshold, |(_, e)| e);
            let better = match err.partial_cmp(&best_err) {
                Some(Ordering::Less) => true,
                // Same error as the current best: the lower id wins (bop_toolkit meets it first).
                Some(Ordering::Equal) => best.is_some_and(|(g, _)| gt < g),
                _ => false,
            };
            if better {
                best = Some((gt, err));
            }
        }
        if let Some((gt, _)) = best {
            matched_gt[gt] = true;
            out[est_ix] = Some(gt);
        }
    }
    out
}

/// The estimates of one object in one image and that image's gt validity, for
/// [`true_positives`].
#[derive(Debug, Clone, Copy)]
pub struct MatchGroup<'a> {
    /// The evaluated estimates ([`top_estimates`]) with their errors.
    pub estimates: &'a [MatchEstimate],
    /// The image's [`valid_gts`].
    pub gt_valid: &'a [bool],
}

/// The number of valid ground truths matched over many groups at one threshold: the numerator
/// of `score.calc_localization_scores`'s recall. Groups must not share an (image, object).
pub fn true_positives(groups: &[MatchGroup<'_>], threshold: f64) -> usize {
    groups
        .iter()
        .map(|g| {
            match_poses(g.estimates, g.gt_valid, threshold)
                .iter()
                .filter(|m| m.is_some())
                .count()
        })
        .sum()
}
