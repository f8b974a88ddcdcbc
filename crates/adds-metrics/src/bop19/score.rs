//! Recalls and average recalls, as bop_toolkit's `score.calc_localization_scores` and
//! `eval_bop19_pose.py` compute them, with numpy's arithmetic.
//!
//! - Recall at one threshold: true positives (matched valid ground truths, pooled over the
//!   dataset) over the number of valid ground truths ([`recall`]); 0 when there is none.
//! - `AR_mssd`: the mean of the recalls at the [`mssd_thresholds`] (fractions of the diameter);
//!   `AR_mspd`: at the [`mspd_thresholds`] (pixels at a width of 640); `AR_vsd`: the mean of the
//!   100 recalls over [`vsd_taus`] (outer) × [`vsd_thresholds`] (inner), each τ with its own
//!   matching; `AR` ([`bop19_average_recall`]): the mean of the three.
//! - Means are `np.mean`: numpy's pairwise sum ([`numpy_sum`]) divided by the count.
//! - Thresholds are `np.arange(0.05, 0.51, 0.05)` and `np.arange(5, 51, 5)` ([`numpy_arange`]);
//!   the scripts pass them through `str` and `float`, which gives the same doubles back.

/// numpy's pairwise-summation block (`PW_BLOCKSIZE` in `loops_utils.h.src`).
const PW_BLOCKSIZE: usize = 128;

/// `np.add.reduce` of a contiguous float64 array: numpy's pairwise summation.
///
/// Below 8 values a plain left-to-right loop from 0.0; up to 128 values eight interleaved
/// accumulators `r[j] = a[j] + a[j+8] + …`, combined as `((r0+r1)+(r2+r3))+((r4+r5)+(r6+r7))`,
/// then the remainder added in order; above 128 the halves (the first rounded down to a multiple
/// of 8) summed recursively. The reduction starts from the identity 0.0, which changes nothing
/// but the sign of an all-negative-zero sum.
pub fn numpy_sum(values: &[f64]) -> f64 {
    0.0 + pairwise_sum(values)
}

fn pairwise_sum(a: &[f64]) -> f64 {
    let n = a.len();
    if n < 8 {
        let mut res = 0.0;
        for v in a {
            res += v;
        }
        res
    } else if n <= PW_BLOCKSIZE {
        let mut r = [a[0], a[1], a[2], a[3], a[4], a[5], a[6], a[7]];
        let whole = n - n % 8;
        let mut i = 8;
        while i < whole {
            for (j, acc) in r.iter_mut().enumerate() {
                *acc += a[i + j];
            }
            i += 8;
        }
        let mut res = ((r[0] + r[1]) + (r[2] + r[3])) + ((r[4] + r[5]) + (r[6] + r[7]));
        for v in &a[i..] {
            res += v;
        }
        res
    } else {
        let mut n2 = n / 2;
        n2 -= n2 % 8;
        pairwise_sum(&a[..n2]) + pairwise_sum(&a[n2..])
    }
}

/// `np.mean` of a float64 array: [`numpy_sum`] over the count; NaN for an empty slice (numpy
/// warns and returns NaN).
pub fn numpy_mean(values: &[f64]) -> f64 {
    #[allow(clippy::cast_precision_loss, reason = "lengths below 2^53")]
    let n = values.len() as f64;
    numpy_sum(values) / n
}

/// `np.arange(start, stop, step)` for floats: `ceil((stop − start) / step)` values
/// `start + i·δ`, where numpy's fill uses `δ = (start + step) − start`, not `step` itself.
/// Empty when the count is not positive or not finite.
pub fn numpy_arange(start: f64, stop: f64, step: f64) -> Vec<f64> {
    let len = ((stop - start) / step).ceil();
    if !(len.is_finite() && len > 0.0) {
        return Vec::new();
    }
    #[allow(
        clippy::cast_possible_truncation,
        clippy::cast_sign_loss,
        reason = "a positive finite count"
    )]
    let len = len as usize;
    let mut out = Vec::with_capacity(len);
    out.push(start);
    if len > 1 {
        let second = start + step;
        out.push(second);
        let delta = second - start;
        for i in 2..len {
            #[allow(clippy::cast_precision_loss, reason = "small counts")]
            out.push(start + i as f64 * delta);
        }
    }
    out
}

/// MSSD thresholds of BOP19, fractions of the diameter: `np.arange(0.05, 0.51, 0.05)`
/// (0.05, 0.1, 0.15000000000000002, 0.2, 0.25, 0.3, 0.35000000000000003, 0.4, 0.45, 0.5).
pub fn mssd_thresholds() -> Vec<f64> {
    numpy_arange(0.05, 0.51, 0.05)
}

/// MSPD thresholds of BOP19 in pixels (at an image width of 640): `np.arange(5, 51, 5)`,
/// 5, 10, …, 50.
pub fn mspd_thresholds() -> Vec<f64> {
    (1..=10).map(|i| f64::from(5 * i)).collect()
}

/// VSD misalignment tolerances τ of BOP19 (`vsd_taus`, fractions of the diameter): the same
/// values as [`mssd_thresholds`].
pub fn vsd_taus() -> Vec<f64> {
    mssd_thresholds()
}

/// VSD correctness thresholds of BOP19: the same values as [`mssd_thresholds`].
pub fn vsd_thresholds() -> Vec<f64> {
    mssd_thresholds()
}

/// `score.calc_recall`: `tp / targets` in f64, 0.0 when there are no targets.
pub fn recall(true_positives: usize, targets: usize) -> f64 {
    if targets == 0 {
        0.0
    } else {
        #[allow(clippy::cast_precision_loss, reason = "counts below 2^53")]
        let r = true_positives as f64 / targets as f64;
        r
    }
}

/// The recall at each threshold from its true positives (same targets for all).
pub fn recalls(true_positives: &[usize], targets: usize) -> Vec<f64> {
    true_positives
        .iter()
        .map(|&tp| recall(tp, targets))
        .collect()
}

/// `eval_bop19_pose.py`'s average recall of one error type: `np.mean(recalls)`, the recalls
/// in the script's order (for VSD: τ-major, thresholds inner, 100 values).
pub fn average_recall(recalls: &[f64]) -> f64 {
    numpy_mean(recalls)
}

/// The BOP19 score: `np.mean([AR_vsd, AR_mssd, AR_mspd])`, in that order.
pub fn bop19_average_recall(ar_vsd: f64, ar_mssd: f64, ar_mspd: f64) -> f64 {
    numpy_mean(&[ar_vsd, ar_mssd, ar_mspd])
}
