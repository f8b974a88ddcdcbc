//! RANSAC and weighted RANSAC over dense quaternion samples ("Aggregation of Dense Orientation Predictions").

use std::num::NonZeroUsize;

use nalgebra::{Quaternion, UnitQuaternion};
use rand::Rng;
use wide::{CmpGt, f32x8};

use crate::moments::accumulate_components;
use crate::sample::{DenseSample, Weighting, canonical, is_usable_norm_squared, is_usable_weight};
use crate::spec::InlierThreshold;

/// How hypotheses are drawn and scored.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum RansacVariant {
    /// RANSAC: hypotheses are drawn uniformly and scored by their inlier count.
    Uniform,
    /// W-RANSAC: hypotheses are drawn with probability proportional to their weight and scored by the
    /// weight sum of their inliers. The paper weights by the quaternion norm (Table 3 note).
    Weighted(Weighting),
}

/// The knobs of [`ransac`]. The paper's settings are [`RansacConfig::convposecnn`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RansacConfig {
    /// Uniform or weighted hypotheses and scores.
    pub variant: RansacVariant,
    /// A sample is an inlier of a hypothesis q̂ when 2·acos(|q·q̂|) < this angle.
    pub inlier_threshold: InlierThreshold,
    /// How many hypotheses are drawn; each draw may repeat an earlier sample.
    pub iterations: NonZeroUsize,
    /// Whether to also compute the Markley average of the winner's inliers, weighted as the variant weights.
    pub refine: bool,
}

impl RansacConfig {
    /// The paper's iteration count ("Prediction Clustering": 50 RANSAC iterations).
    // 50 is not zero, and a failing `unwrap` in a const would stop the build, not a run.
    pub const PAPER_ITERATIONS: NonZeroUsize = NonZeroUsize::new(50).unwrap();

    /// The paper's setting: 50 iterations, returning the winning hypothesis itself, without refinement.
    pub fn convposecnn(variant: RansacVariant, inlier_threshold: InlierThreshold) -> Self {
        Self {
            variant,
            inlier_threshold,
            iterations: Self::PAPER_ITERATIONS,
            refine: false,
        }
    }
}

/// What [`ransac`] found.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RansacOutcome {
    /// The winning hypothesis, normalised, in the hemisphere w ≥ 0; this is the paper's result.
    pub rotation: UnitQuaternion<f32>,
    /// The index of the winning hypothesis in the input slice.
    pub hypothesis_index: usize,
    /// How many samples are inliers of the winner, the winner included.
    pub inlier_count: usize,
    /// The weight sum of the winner's inliers; equal to the count for [`RansacVariant::Uniform`].
    pub inlier_weight: f64,
    /// The Markley average of the winner's inliers when [`RansacConfig::refine`] is set, else `None`.
    pub refined: Option<UnitQuaternion<f32>>,
}

/// The normalised usable samples split into components, with their sampling weights.
///
/// An unusable sample (or one with an unusable weight) is stored as the zero quaternion with weight 0:
/// it is never drawn, and |0·q̂| = 0 is never above the inlier bound, which is at least 0. The slices are
/// padded with such zero samples to a multiple of [`PADDING`], so that kernels need no tail.
struct UnitComponents {
    w: Vec<f32>,
    x: Vec<f32>,
    y: Vec<f32>,
    z: Vec<f32>,
    weight: Vec<f32>,
}

/// The component slices' length is a multiple of this, the widest kernel's lane count.
const PADDING: usize = 8;

impl UnitComponents {
    fn new(samples: &[DenseSample], variant: RansacVariant) -> Self {
        #[cfg(target_arch = "x86_64")]
        if crate::avx2::available() {
            // SAFETY: the CPU has AVX2 and FMA, checked just above.
            return unsafe { Self::fill_avx2(samples, variant) };
        }
        Self::fill(samples, variant)
    }

    /// [`Self::fill`] compiled for AVX2 and FMA, which lets the compiler vectorise it.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,fma")]
    fn fill_avx2(samples: &[DenseSample], variant: RansacVariant) -> Self {
        Self::fill(samples, variant)
    }

    /// Writes the normalised samples and their weights; branch-free per sample, so that it vectorises.
    #[inline(always)]
    fn fill(samples: &[DenseSample], variant: RansacVariant) -> Self {
        match variant {
            RansacVariant::Uniform | RansacVariant::Weighted(Weighting::Unit) => {
                Self::fill_with(samples, |_, _| 1.0)
            }
            RansacVariant::Weighted(Weighting::Norm) => Self::fill_with(samples, |_, norm| norm),
            RansacVariant::Weighted(Weighting::Segmentation) => {
                Self::fill_with(samples, |sample, _| sample.seg_confidence)
            }
        }
    }

    #[inline(always)]
    fn fill_with(samples: &[DenseSample], weight_of: impl Fn(&DenseSample, f32) -> f32) -> Self {
        let n = samples.len().div_ceil(PADDING) * PADDING;
        let padding = std::iter::repeat_n(DenseSample::default(), n - samples.len());
        // Collecting writes every slot once, without zeroing the vectors first.
        let (w, x, y, z, weight) = samples
            .iter()
            .copied()
            .chain(padding)
            .map(|sample| {
                let n2 = sample.norm_squared();
                let norm = n2.sqrt();
                let raw_weight = weight_of(&sample, norm);
                let usable = is_usable_norm_squared(n2) & is_usable_weight(raw_weight);
                let inverse = 1.0 / norm;
                let [qw, qx, qy, qz] = sample.wxyz.map(|c| if usable { c * inverse } else { 0.0 });
                (qw, qx, qy, qz, if usable { raw_weight } else { 0.0 })
            })
            .collect();
        Self { w, x, y, z, weight }
    }

    /// The inlier count and inlier weight sum of every hypothesis; weights are summed only if `weighted`.
    fn scores(
        &self,
        hypotheses: &[usize],
        abs_dot_bound: f32,
        weighted: bool,
    ) -> Vec<(usize, f64)> {
        #[cfg(target_arch = "x86_64")]
        if crate::avx2::available() {
            use crate::avx2::{HYPOTHESES_PER_PASS, score_hypotheses};
            let components = [&self.w[..], &self.x, &self.y, &self.z];
            let mut scores = Vec::with_capacity(hypotheses.len());
            for pass in hypotheses.chunks(HYPOTHESES_PER_PASS) {
                // A short last pass repeats its first hypothesis; the extra scores are dropped.
                let rotations =
                    std::array::from_fn(|k| self.rotation(*pass.get(k).unwrap_or(&pass[0])));
                // SAFETY: the CPU has AVX2 and FMA, checked above; the slices have one length, a
                // multiple of the kernel's lane count (`PADDING`).
                let pass_scores = unsafe {
                    if weighted {
                        score_hypotheses::<true>(
                            components,
                            &self.weight,
                            &rotations,
                            abs_dot_bound,
                        )
                    } else {
                        score_hypotheses::<false>(
                            components,
                            &self.weight,
                            &rotations,
                            abs_dot_bound,
                        )
                    }
                };
                scores.extend_from_slice(&pass_scores[..pass.len()]);
            }
            return scores;
        }
        hypotheses
            .iter()
            .map(|&index| {
                let h = self.rotation(index);
                if weighted {
                    self.score::<true>(h, abs_dot_bound)
                } else {
                    self.score::<false>(h, abs_dot_bound)
                }
            })
            .collect()
    }

    fn rotation(&self, i: usize) -> [f32; 4] {
        [self.w[i], self.x[i], self.y[i], self.z[i]]
    }

    /// The inlier count and inlier weight sum of hypothesis `h`; the weights are summed only if `WEIGHTED`.
    #[inline(always)]
    fn score<const WEIGHTED: bool>(&self, h: [f32; 4], abs_dot_bound: f32) -> (usize, f64) {
        const LANES: usize = 8;
        // Per block each lane counts at most BLOCK / LANES = 128 inliers, exact in f32.
        const BLOCK: usize = 1024;
        let n = self.weight.len();
        let [hw, hx, hy, hz] = h.map(f32x8::splat);
        let bound = f32x8::splat(abs_dot_bound);
        let one = f32x8::ONE;
        let mut count = 0_usize;
        let mut weight_sum = 0.0_f64;
        for start in (0..n).step_by(BLOCK) {
            let end = (start + BLOCK).min(n);
            let (w, w_tail) = self.w[start..end].as_chunks::<LANES>();
            let (x, x_tail) = self.x[start..end].as_chunks::<LANES>();
            let (y, y_tail) = self.y[start..end].as_chunks::<LANES>();
            let (z, z_tail) = self.z[start..end].as_chunks::<LANES>();
            let (weight, weight_tail) = self.weight[start..end].as_chunks::<LANES>();
            let mut counts = f32x8::ZERO;
            let mut sums = f32x8::ZERO;
            let groups = w.iter().zip(x).zip(y).zip(z).zip(weight);
            for ((((&w, &x), &y), &z), &weight) in groups {
                let dot = hw * f32x8::new(w)
                    + hx * f32x8::new(x)
                    + hy * f32x8::new(y)
                    + hz * f32x8::new(z);
                let inlier = dot.abs().cmp_gt(bound);
                counts += inlier & one;
                if WEIGHTED {
                    sums += inlier & f32x8::new(weight);
                }
            }
            let tails = w_tail
                .iter()
                .zip(x_tail)
                .zip(y_tail)
                .zip(z_tail)
                .zip(weight_tail);
            for ((((w, x), y), z), weight) in tails {
                if (h[0] * w + h[1] * x + h[2] * y + h[3] * z).abs() > abs_dot_bound {
                    count += 1;
                    weight_sum += f64::from(*weight);
                }
            }
            count += counts.reduce_add() as usize;
            weight_sum += sums.to_array().iter().map(|&s| f64::from(s)).sum::<f64>();
        }
        if !WEIGHTED {
            weight_sum = count as f64;
        }
        (count, weight_sum)
    }
}

/// Draws `iterations` sample indices with probability proportional to `weight`, in draw order.
///
/// All random numbers are drawn first, one f64 per iteration, and then resolved in one pass over the
/// running weight sum, which is computed in the same order as `total`, so every draw below `total` lands.
fn draw_hypotheses(weight: &[f32], iterations: usize, rng: &mut impl Rng) -> Option<Vec<usize>> {
    let total: f64 = weight.iter().map(|&w| f64::from(w)).sum();
    if !(total > 0.0 && total.is_finite()) {
        return None;
    }
    let mut draws: Vec<(f64, usize)> = (0..iterations)
        .map(|iteration| (rng.random::<f64>() * total, iteration))
        .collect();
    draws.sort_by(|a, b| a.0.total_cmp(&b.0));
    let mut chosen = vec![usize::MAX; iterations];
    let mut next = 0;
    let mut running = 0.0_f64;
    let mut last_positive = 0;
    for (i, &w) in weight.iter().enumerate() {
        if w > 0.0 {
            running += f64::from(w);
            last_positive = i;
            while next < draws.len() && draws[next].0 < running {
                chosen[draws[next].1] = i;
                next += 1;
            }
        }
    }
    // A product that rounded up to `total` belongs to the last sample with weight.
    for &(_, iteration) in &draws[next..] {
        chosen[iteration] = last_positive;
    }
    Some(chosen)
}

/// RANSAC over dense quaternions ("Aggregation of Dense Orientation Predictions", Table 3).
///
/// Each iteration takes one usable sample q̂ as the hypothesis, drawn uniformly ([`RansacVariant::Uniform`])
/// or with probability proportional to its weight ([`RansacVariant::Weighted`]). Its inliers are the samples
/// with angular distance 2·acos(|q·q̂|) below the threshold, tested as |q·q̂| > cos(t/2) without an acos.
/// The winner has the largest inlier count (uniform) or inlier weight sum (weighted); ties go to the
/// earliest iteration. All randomness comes from `rng`, so one seed gives one result.
///
/// Unusable samples and samples with unusable weights are skipped. `None` when none remains.
pub fn ransac(
    samples: &[DenseSample],
    config: &RansacConfig,
    rng: &mut impl Rng,
) -> Option<RansacOutcome> {
    let components = UnitComponents::new(samples, config.variant);
    let hypotheses = draw_hypotheses(&components.weight, config.iterations.get(), rng)?;
    let bound = config.inlier_threshold.abs_dot_bound();
    let weighted = matches!(config.variant, RansacVariant::Weighted(_));
    // A repeated draw has the score computed before; scoring is the only O(n) step of an iteration.
    let mut distinct: Vec<usize> = Vec::with_capacity(hypotheses.len());
    for &index in &hypotheses {
        if !distinct.contains(&index) {
            distinct.push(index);
        }
    }
    let scores = components.scores(&distinct, bound, weighted);
    let mut best: Option<(usize, (usize, f64))> = None;
    for &index in &hypotheses {
        let Some(position) = distinct.iter().position(|&i| i == index) else {
            continue;
        };
        let score = scores[position];
        if best.is_none_or(|(_, (_, best_weight))| score.1 > best_weight) {
            best = Some((index, score));
        }
    }
    let (index, (inlier_count, inlier_weight)) = best?;
    let h = components.rotation(index);
    let rotation = canonical(UnitQuaternion::new_unchecked(Quaternion::new(
        h[0], h[1], h[2], h[3],
    )));
    let refined = if config.refine {
        let UnitComponents { w, x, y, z, weight } = &components;
        accumulate_components([w, x, y, z], |i| {
            let dot = h[0] * w[i] + h[1] * x[i] + h[2] * y[i] + h[3] * z[i];
            if dot.abs() > bound { weight[i] } else { 0.0 }
        })
        .dominant_rotation()
    } else {
        None
    };
    Some(RansacOutcome {
        rotation,
        hypothesis_index: index,
        inlier_count,
        inlier_weight,
        refined,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand::rngs::StdRng;

    #[test]
    fn draws_follow_the_weights() {
        let weight = [0.0, 1.0, 0.0, 3.0];
        let mut rng = StdRng::seed_from_u64(7);
        let chosen = draw_hypotheses(&weight, 4000, &mut rng).unwrap();
        let threes = chosen.iter().filter(|&&i| i == 3).count();
        assert!(chosen.iter().all(|&i| i == 1 || i == 3));
        // Expected 3000 of 4000, with a standard deviation of about 27.
        assert!((2850..3150).contains(&threes), "{threes}");
    }

    #[test]
    fn pass_scores_agree_with_one_hypothesis_at_a_time() {
        let samples: Vec<DenseSample> = (0..1037_u32)
            .map(|i| {
                let t = i as f32;
                let wxyz = [
                    1.0,
                    0.1 * (t * 0.37).sin(),
                    0.1 * (t * 0.11).cos(),
                    (t * 0.53).sin(),
                ];
                DenseSample::new(wxyz.map(|c| c * (0.5 + (i % 3) as f32)), 1.0)
            })
            .collect();
        let variant = RansacVariant::Weighted(Weighting::Norm);
        let components = UnitComponents::new(&samples, variant);
        let hypotheses = [0, 5, 17, 400, 999, 1036];
        let bound = InlierThreshold::from_rad(0.3).unwrap().abs_dot_bound();
        for weighted in [false, true] {
            let scores = components.scores(&hypotheses, bound, weighted);
            for (&index, &(count, weight)) in hypotheses.iter().zip(&scores) {
                let h = components.rotation(index);
                let (one_count, one_weight) = if weighted {
                    components.score::<true>(h, bound)
                } else {
                    components.score::<false>(h, bound)
                };
                assert!(count > 1, "hypothesis {index} has only {count} inliers");
                assert_eq!(count, one_count, "hypothesis {index}");
                assert!(
                    (weight - one_weight).abs() <= 1e-6 * one_weight,
                    "hypothesis {index}"
                );
            }
        }
    }

    #[test]
    fn no_weight_draws_nothing() {
        let mut rng = StdRng::seed_from_u64(7);
        assert!(draw_hypotheses(&[0.0, 0.0], 5, &mut rng).is_none());
        assert!(draw_hypotheses(&[], 5, &mut rng).is_none());
    }
}
