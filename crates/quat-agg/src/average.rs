//! Averaging aggregations: naive average, Markley's weighted average, pruning, and the single best sample.

use nalgebra::UnitQuaternion;

use wide::{CmpGt, CmpLt, f32x4};

use crate::moments::{
    DenseFactor, LANES, accumulate_dense, load_group, norms_squared, padded_group,
};
use crate::sample::{
    DenseSample, Weighting, canonical, is_usable_norm_squared, unit_quat_from_wxyz,
};
use crate::spec::DropFraction;

/// Which hemisphere each sample is put in before the naive sum.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Hemisphere {
    /// Every normalised sample is summed with its predicted sign, as inside the ShapeMatch loss,
    /// where the targets (w ≥ 0) keep the predictions in one hemisphere.
    AsPredicted,
    /// Every normalised sample is first flipped into the hemisphere of this reference (q·r ≥ 0),
    /// which makes the sum invariant to the sign of any sample; this is the form used for evaluation.
    AlignedTo(UnitQuaternion<f32>),
}

/// The naive average: the normalised sum of the normalised samples ("Loss Functions", ShapeMatch loss).
///
/// Unusable samples (zero, NaN or infinite) are skipped. `None` when no sample is usable or the sum
/// cancels to zero. The result lies in the hemisphere w ≥ 0.
pub fn naive_average(
    samples: &[DenseSample],
    hemisphere: Hemisphere,
) -> Option<UnitQuaternion<f32>> {
    let reference = match hemisphere {
        Hemisphere::AsPredicted => None,
        Hemisphere::AlignedTo(r) => Some([r.w, r.i, r.j, r.k].map(f32x4::splat)),
    };
    let mut total = [0.0_f64; 4];
    let add_group = |lanes: &mut [f32x4; 4], group: &[DenseSample; LANES]| {
        let (q, _) = load_group(group);
        let n2 = norms_squared(&q);
        let sign = match reference {
            Some(r) => {
                let dot = q[0] * r[0] + q[1] * r[1] + q[2] * r[2] + q[3] * r[3];
                dot.cmp_lt(f32x4::ZERO)
                    .blend(f32x4::splat(-1.0), f32x4::ONE)
            }
            None => f32x4::ONE,
        };
        let usable = n2.cmp_gt(f32x4::ZERO) & f32x4::splat(f32::INFINITY).cmp_gt(n2);
        // A true division: `recip` would be the 12-bit `rcpps` estimate, which differs between CPUs.
        let scale = usable.blend(sign / n2.sqrt(), f32x4::ZERO);
        for (lane, component) in lanes.iter_mut().zip(q) {
            *lane += scale * usable.blend(component, f32x4::ZERO);
        }
    };
    for block in samples.chunks(1024) {
        let mut lanes = [f32x4::ZERO; 4];
        let (groups, tail) = block.as_chunks::<LANES>();
        for group in groups {
            add_group(&mut lanes, group);
        }
        add_group(&mut lanes, &padded_group(tail));
        for (t, lane) in total.iter_mut().zip(&lanes) {
            *t += lane.to_array().iter().map(|&v| f64::from(v)).sum::<f64>();
        }
    }
    let sum = total.map(|v| v as f32);
    unit_quat_from_wxyz(sum).map(canonical)
}

/// Markley et al. 2007's weighted average: the unit eigenvector of the largest eigenvalue of
/// Σ wᵢ qᵢ qᵢᵀ over the normalised samples ("Aggregation of Dense Orientation Predictions", Table 1).
///
/// It minimises Σ wᵢ ‖R(q) − R(qᵢ)‖²_F exactly and is invariant to the sign of each sample.
/// Unusable samples and samples whose weight is not finite and positive are skipped.
/// `None` when nothing remains; when the largest eigenvalue is repeated (for example two equally
/// weighted rotations π apart) the average is not unique and one of the candidates is returned.
/// The result lies in the hemisphere w ≥ 0.
pub fn markley_average(
    samples: &[DenseSample],
    weighting: Weighting,
) -> Option<UnitQuaternion<f32>> {
    // With q the raw sample, w q̂ q̂ᵀ = (w / ‖q‖²) q qᵀ, so only the factor differs between weightings.
    let factor = match weighting {
        Weighting::Unit => DenseFactor::Unit,
        Weighting::Norm => DenseFactor::Norm,
        Weighting::Segmentation => DenseFactor::Segmentation,
    };
    accumulate_dense(samples, factor).dominant_rotation()
}

/// The index of the usable sample with the largest norm weight; the first one on ties.
pub fn most_confident_index(samples: &[DenseSample]) -> Option<usize> {
    let mut best: Option<(usize, f32)> = None;
    for (i, sample) in samples.iter().enumerate() {
        let n2 = sample.norm_squared();
        if is_usable_norm_squared(n2) && best.is_none_or(|(_, b)| n2 > b) {
            best = Some((i, n2));
        }
    }
    best.map(|(i, _)| i)
}

/// The most confident sample, normalised: the largest norm weight ("Prediction Averaging", Table 2, "single").
///
/// `None` when no sample is usable. The result lies in the hemisphere w ≥ 0.
pub fn most_confident(samples: &[DenseSample]) -> Option<UnitQuaternion<f32>> {
    let best = most_confident_index(samples)?;
    unit_quat_from_wxyz(samples[best].wxyz).map(canonical)
}

/// Quaternion pruning ("Prediction Averaging", Table 2): drop the fraction λ of the usable samples with
/// the lowest norm weights, then take the norm-weighted Markley average of the rest.
///
/// Of n usable samples, the n − ⌊λn⌋ most confident ones are kept, and always at least one.
/// Samples tied with the last kept weight are all kept, so the result does not depend on the input order.
/// `None` when no sample is usable. The paper sorts by confidence; a selection gives the same set in O(n).
pub fn pruned(samples: &[DenseSample], drop_fraction: DropFraction) -> Option<UnitQuaternion<f32>> {
    let (keys, usable) = squared_norm_keys(samples);
    if usable == 0 {
        return None;
    }
    // λ < 1 makes ⌊λn⌋ < n, so at least one sample is kept; `max(1)` guards the f64 rounding anyway.
    let dropped = (f64::from(drop_fraction.get()) * usable as f64).floor() as usize;
    let kept = usable.saturating_sub(dropped).max(1);
    // The kept samples are those whose squared norm is at least the kept-th largest one.
    let threshold = f32::from_bits(kth_largest_key(&keys, kept));
    accumulate_dense(samples, DenseFactor::NormAtLeast(threshold)).dominant_rotation()
}

/// The bit pattern of every sample's squared norm, and how many are usable.
///
/// Positive finite f32 are ordered as their bit patterns; unusable samples get key 0, below all others.
fn squared_norm_keys(samples: &[DenseSample]) -> (Vec<u32>, usize) {
    #[cfg(target_arch = "x86_64")]
    if crate::avx2::available() {
        let mut keys = vec![0; samples.len()];
        // SAFETY: the CPU has AVX2 and FMA, checked just above.
        let usable = unsafe { crate::avx2::squared_norm_keys(samples, &mut keys) };
        return (keys, usable);
    }
    squared_norm_keys_portable(samples)
}

fn squared_norm_keys_portable(samples: &[DenseSample]) -> (Vec<u32>, usize) {
    let keys: Vec<u32> = samples
        .iter()
        .map(|sample| {
            let n2 = sample.norm_squared();
            if is_usable_norm_squared(n2) {
                n2.to_bits()
            } else {
                0
            }
        })
        .collect();
    let usable = keys.iter().map(|&key| usize::from(key != 0)).sum();
    (keys, usable)
}

/// Leading key bits that pick a histogram bucket in [`kth_largest_key`]; keys below 2³¹ use 12 of them.
const BUCKET_SHIFT: u32 = 19;
/// Buckets of keys below 2³¹.
const BUCKETS: usize = 1 << (31 - BUCKET_SHIFT);

/// The `rank`-th largest of `keys` (1-based), for keys below 2³¹ and 1 ≤ `rank` ≤ `keys.len()`.
///
/// A histogram of the leading bits finds the bucket that holds it, and a selection among that bucket's
/// keys finishes; both passes read 4-byte keys only. Four interleaved histograms keep runs of equal
/// buckets from waiting on each other's increments.
fn kth_largest_key(keys: &[u32], rank: usize) -> u32 {
    let bucket_of = |key: u32| (key >> BUCKET_SHIFT) as usize % BUCKETS;
    let mut histograms = vec![[0_u32; 4]; BUCKETS];
    let (quads, tail) = keys.as_chunks::<4>();
    for quad in quads {
        for (lane, &key) in quad.iter().enumerate() {
            histograms[bucket_of(key)][lane] += 1;
        }
    }
    for &key in tail {
        histograms[bucket_of(key)][0] += 1;
    }
    let mut above = 0_usize;
    let (mut chosen, mut chosen_count) = (0_usize, 0_usize);
    for (bucket, counts) in histograms.iter().enumerate().rev() {
        let count: usize = counts.iter().map(|&c| c as usize).sum();
        if above + count >= rank {
            (chosen, chosen_count) = (bucket, count);
            break;
        }
        above += count;
    }
    // The chosen bucket is a small share of the keys, so the branch is well predicted.
    let mut candidates = Vec::with_capacity(chosen_count);
    for &key in keys {
        if bucket_of(key) == chosen {
            candidates.push(key);
        }
    }
    // The chosen bucket holds at least `rank - above` keys, so the index is in range; with an empty
    // list (only when `rank` was out of range) the smallest possible key keeps every sample.
    let index = (rank - above).saturating_sub(1);
    if index >= candidates.len() {
        return 0;
    }
    *candidates.select_nth_unstable_by(index, |a, b| b.cmp(a)).1
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample(q: UnitQuaternion<f32>, norm: f32) -> DenseSample {
        DenseSample::new([q.w, q.i, q.j, q.k].map(|c| c * norm), 1.0)
    }

    #[test]
    fn markley_of_two_close_rotations_is_the_midway_rotation() {
        let a = UnitQuaternion::from_euler_angles(0.0, 0.0, 0.2);
        let b = UnitQuaternion::from_euler_angles(0.0, 0.0, 0.4);
        let mean = markley_average(&[sample(a, 1.0), sample(b, 3.0)], Weighting::Unit).unwrap();
        assert!(mean.angle_to(&UnitQuaternion::from_euler_angles(0.0, 0.0, 0.3)) < 1e-5);
    }

    #[test]
    fn kth_largest_key_matches_a_sort() {
        let keys: Vec<u32> = (0..3000_u32)
            .map(|i| (i.wrapping_mul(2_654_435_761) % 5000) * 100_000 + (i % 7))
            .chain([0, 0, 0x7f7f_ffff])
            .collect();
        let mut sorted = keys.clone();
        sorted.sort_unstable_by(|a, b| b.cmp(a));
        for rank in [1, 2, 17, 1000, 2999, 3002, 3003] {
            assert_eq!(
                kth_largest_key(&keys, rank),
                sorted[rank - 1],
                "rank {rank}"
            );
        }
    }

    #[test]
    fn pruning_keeps_samples_tied_with_the_last_kept_weight() {
        let a = sample(UnitQuaternion::from_euler_angles(0.0, 0.0, 0.2), 2.0);
        let b = sample(UnitQuaternion::from_euler_angles(0.0, 0.0, 0.4), 2.0);
        let c = sample(UnitQuaternion::from_euler_angles(2.0, 0.0, 0.0), 1.0);
        let d = sample(UnitQuaternion::from_euler_angles(0.0, 1.0, 0.0), 1.0);
        // λ = 0.75 keeps one of four, but a and b tie, so both stay whatever the order.
        let lambda = DropFraction::new(0.75).unwrap();
        let midway = UnitQuaternion::from_euler_angles(0.0, 0.0, 0.3);
        for order in [[a, b, c, d], [d, c, b, a], [b, d, a, c]] {
            assert!(pruned(&order, lambda).unwrap().angle_to(&midway) < 1e-5);
        }
    }
}
