//! The area under the accuracy–threshold curve exactly as the YCB-Video toolbox's `VOCap` computes it.

use serde::{Deserialize, Serialize};

/// The toolbox's cap on ADD and ADD-S errors: `max_distance = 0.1` m in `plot_accuracy_keyframe.m`.
pub const AUC_MAX_DISTANCE_M: f64 = 0.1;

/// The AUC of the accuracy–threshold curve over `[0, max_m]`, in percent (0..=100), as the
/// YCB-Video toolbox (`plot_accuracy_keyframe.m` and `VOCap`) and the PoseCNN and ConvPoseCNN
/// papers report it.
///
/// Every error above `max_m` counts as infinite, and so do NaN and infinity, which is how missed
/// detections enter: they stay in the denominator. With the n errors sorted into d₁ ≤ … ≤ dₘ
/// (the finite ones), the toolbox integrates a right-endpoint step function: the interval
/// (dᵢ₋₁, dᵢ] gets height i/n with d₀ = 0, using the first i of a run of tied values, and
/// (dₘ, max_m] gets height m/n. The area is divided by `max_m` and multiplied by 100.
///
/// Errors are non-negative distances. An empty slice, a slice with no error within the cap, or a
/// `max_m` that is not positive and finite gives 0, as PoseCNN-PyTorch's port does.
pub fn vocap_auc(errors: &[f64], max_m: f64) -> f64 {
    if errors.is_empty() || !(max_m.is_finite() && max_m > 0.0) {
        return 0.0;
    }
    let n = errors.len() as f64;
    let within = sorted_within_cap(errors, max_m);
    let mut area = 0.0;
    let mut previous = 0.0;
    for (i, &d) in within.iter().enumerate() {
        // Only the first entry of a run of equal values adds area (the toolbox's `mrec` change points).
        if d != previous {
            area += (d - previous) * ((i + 1) as f64 / n);
            previous = d;
        }
    }
    if max_m != previous {
        area += (max_m - previous) * (within.len() as f64 / n);
    }
    area * (1.0 / max_m) * 100.0
}

/// One corner of the accuracy–threshold step curve.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct CurvePoint {
    /// Error threshold, in the unit of the errors (metres for ADD and ADD-S, degrees for rotation).
    pub threshold: f64,
    /// Fraction of all instances, misses included, in [0, 1].
    pub accuracy: f64,
}

/// The accuracy–threshold curve whose area [`vocap_auc`] measures, for plotting.
///
/// Starts at (0, 0); then, for each distinct error dᵢ within `max`, the point (dᵢ, i/n) with i the
/// first index of its run in sorted order, as the toolbox's step function uses it; ends at
/// (`max`, m/n) with m the number of errors within `max`. Errors above `max`, NaN and infinity
/// count as misses. Empty input or a `max` that is not positive and finite gives an empty curve.
/// The unit of `max` is that of the errors, so the same function plots rotation errors in degrees.
pub fn accuracy_curve(errors: &[f64], max: f64) -> Vec<CurvePoint> {
    if errors.is_empty() || !(max.is_finite() && max > 0.0) {
        return Vec::new();
    }
    let n = errors.len() as f64;
    let within = sorted_within_cap(errors, max);
    let mut curve = vec![CurvePoint {
        threshold: 0.0,
        accuracy: 0.0,
    }];
    let mut previous = 0.0;
    for (i, &d) in within.iter().enumerate() {
        if d != previous {
            curve.push(CurvePoint {
                threshold: d,
                accuracy: (i + 1) as f64 / n,
            });
            previous = d;
        }
    }
    if max != previous {
        curve.push(CurvePoint {
            threshold: max,
            accuracy: within.len() as f64 / n,
        });
    }
    curve
}

/// The errors not above `max`, sorted ascending; NaN fails the comparison and is dropped.
fn sorted_within_cap(errors: &[f64], max: f64) -> Vec<f64> {
    let mut within: Vec<f64> = errors.iter().copied().filter(|&e| e <= max).collect();
    within.sort_by(f64::total_cmp);
    within
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn curve_area_equals_the_auc() {
        let errors = [0.02, 0.5, 0.07, 0.03, f64::INFINITY, 0.03];
        let curve = accuracy_curve(&errors, AUC_MAX_DISTANCE_M);
        // Right-endpoint rule: each segment takes the height of its right corner.
        let area: f64 = curve
            .windows(2)
            .map(|w| (w[1].threshold - w[0].threshold) * w[1].accuracy)
            .sum();
        let auc = vocap_auc(&errors, AUC_MAX_DISTANCE_M);
        assert!((area / AUC_MAX_DISTANCE_M * 100.0 - auc).abs() < 1e-9);
    }
}
