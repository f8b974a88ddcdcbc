//! The 4×4 moment matrix Σ fᵢ qᵢ qᵢᵀ, accumulated in f32 lanes, and its dominant eigenvector.

use nalgebra::{Matrix4, Quaternion, SymmetricEigen, UnitQuaternion};
use wide::{CmpGe, CmpGt, f32x4};

use crate::sample::{DenseSample, canonical};

/// Samples per lane group, one SSE register of f32; the ten partial sums, the four components and the
/// factor then fit in the sixteen vector registers of x86-64 without spilling.
pub(crate) const LANES: usize = 4;

/// Samples summed in f32 before the partial sums move to f64. Each lane then adds at most
/// `FLUSH_EVERY / LANES` terms, which keeps the f32 rounding error below about 1e-5 relative.
pub(crate) const FLUSH_EVERY: usize = 1024;

/// One lane group of quaternion components, w, x, y, z.
pub(crate) type Lanes4 = [f32x4; 4];

/// The ten distinct entries of the symmetric 4×4 matrix Σ fᵢ qᵢ qᵢᵀ, in the order
/// ww, wx, wy, wz, xx, xy, xz, yy, yz, zz.
#[derive(Clone, Copy, Debug, Default)]
pub(crate) struct Moments {
    pub(crate) sum: [f64; 10],
}

/// The factor fᵢ of a raw sample qᵢ in Σ fᵢ qᵢ qᵢᵀ; with q̂ = q / ‖q‖, a weight w becomes f = w / ‖q‖².
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) enum DenseFactor {
    /// Unit weights: f = 1 / ‖q‖².
    Unit,
    /// Norm weights: f = 1 / ‖q‖.
    Norm,
    /// Segmentation weights: f = c / ‖q‖².
    Segmentation,
    /// Norm weights for samples with ‖q‖² at least this value, zero for the rest (pruning).
    NormAtLeast(f32),
}

/// Per-lane f32 partial sums of the ten entries.
struct LaneSums([f32x4; 10]);

impl LaneSums {
    const ZERO: Self = Self([f32x4::ZERO; 10]);

    /// Adds fₗ qₗ qₗᵀ for every lane; a lane with f = 0 and q = 0 adds nothing.
    #[inline(always)]
    fn add(&mut self, q: &Lanes4, factor: f32x4) {
        let [w, x, y, z] = *q;
        let (fw, fx, fy, fz) = (factor * w, factor * x, factor * y, factor * z);
        let s = &mut self.0;
        s[0] += fw * w;
        s[1] += fw * x;
        s[2] += fw * y;
        s[3] += fw * z;
        s[4] += fx * x;
        s[5] += fx * y;
        s[6] += fx * z;
        s[7] += fy * y;
        s[8] += fy * z;
        s[9] += fz * z;
    }

    /// Moves the partial sums into f64 and clears them.
    fn flush_into(&mut self, moments: &mut Moments) {
        for (total, lanes) in moments.sum.iter_mut().zip(&self.0) {
            *total += lanes.to_array().iter().map(|&v| f64::from(v)).sum::<f64>();
        }
        *self = Self::ZERO;
    }
}

/// Loads four samples as component vectors with one load and a 4×4 transpose, plus their confidences.
#[inline(always)]
pub(crate) fn load_group(group: &[DenseSample; LANES]) -> (Lanes4, f32x4) {
    let rows = group.each_ref().map(|s| f32x4::new(s.wxyz));
    let q = f32x4::transpose(rows);
    let confidence = f32x4::new(group.each_ref().map(|s| s.seg_confidence));
    (q, confidence)
}

/// Pads fewer than `LANES` samples with zero samples, which are unusable and so add nothing.
#[inline]
pub(crate) fn padded_group(tail: &[DenseSample]) -> [DenseSample; LANES] {
    let mut group = [DenseSample::default(); LANES];
    for (slot, sample) in group.iter_mut().zip(tail) {
        *slot = *sample;
    }
    group
}

/// The squared norm of every lane.
#[inline(always)]
pub(crate) fn norms_squared(q: &Lanes4) -> f32x4 {
    let [w, x, y, z] = *q;
    w * w + x * x + y * y + z * z
}

/// Σ fᵢ qᵢ qᵢᵀ over raw samples with the factors of `factor`. Unusable samples, and samples whose
/// factor is not finite and positive, contribute nothing. Runs the AVX2 and FMA kernel when the CPU has them.
pub(crate) fn accumulate_dense(samples: &[DenseSample], factor: DenseFactor) -> Moments {
    #[cfg(target_arch = "x86_64")]
    if crate::avx2::available() {
        // SAFETY: the CPU has AVX2 and FMA, checked just above.
        return unsafe { crate::avx2::dense_moments(samples, factor) };
    }
    accumulate_dense_portable(samples, factor)
}

/// The portable kernel of [`accumulate_dense`], 4 lanes wide.
///
/// Every factor is a correctly rounded IEEE division and square root, never `wide`'s `recip`, which
/// on x86-64 is the `rcpps` estimate: only 12 bits good, and different between Intel and AMD CPUs.
pub(crate) fn accumulate_dense_portable(samples: &[DenseSample], factor: DenseFactor) -> Moments {
    match factor {
        DenseFactor::Unit => accumulate_dense_with(samples, |n2, _| f32x4::ONE / n2),
        DenseFactor::Norm => accumulate_dense_with(samples, |n2, _| f32x4::ONE / n2.sqrt()),
        DenseFactor::Segmentation => {
            accumulate_dense_with(samples, |n2, confidence| confidence / n2)
        }
        DenseFactor::NormAtLeast(threshold) => {
            let threshold = f32x4::splat(threshold);
            accumulate_dense_with(samples, |n2, _| {
                n2.cmp_ge(threshold)
                    .blend(f32x4::ONE / n2.sqrt(), f32x4::ZERO)
            })
        }
    }
}

/// The portable kernel for one factor function `factor(n2, confidence)` of the lanes' squared norms and
/// segmentation confidences; the factor sees every lane, unusable ones included.
#[inline(always)]
fn accumulate_dense_with(
    samples: &[DenseSample],
    factor: impl Fn(f32x4, f32x4) -> f32x4,
) -> Moments {
    let mut moments = Moments::default();
    let mut lanes = LaneSums::ZERO;
    for block in samples.chunks(FLUSH_EVERY) {
        let (groups, tail) = block.as_chunks::<LANES>();
        for group in groups {
            add_dense_group(&mut lanes, group, &factor);
        }
        add_dense_group(&mut lanes, &padded_group(tail), &factor);
        lanes.flush_into(&mut moments);
    }
    moments
}

#[inline(always)]
fn add_dense_group(
    lanes: &mut LaneSums,
    group: &[DenseSample; LANES],
    factor: &impl Fn(f32x4, f32x4) -> f32x4,
) {
    let (q, confidence) = load_group(group);
    let n2 = norms_squared(&q);
    let f = factor(n2, confidence);
    // Comparisons with NaN are false, so NaN samples and NaN factors fail this mask.
    let infinity = f32x4::splat(f32::INFINITY);
    let keep =
        n2.cmp_gt(f32x4::ZERO) & infinity.cmp_gt(n2) & f.cmp_gt(f32x4::ZERO) & infinity.cmp_gt(f);
    let q = q.map(|c| keep.blend(c, f32x4::ZERO));
    lanes.add(&q, keep.blend(f, f32x4::ZERO));
}

/// Σ fᵢ qᵢ qᵢᵀ over samples already split into component slices of equal length, with fᵢ = `factor(i)`;
/// the caller guarantees finite components, and a zero factor removes a sample.
pub(crate) fn accumulate_components(
    components: [&[f32]; 4],
    factor: impl Fn(usize) -> f32,
) -> Moments {
    let n = components.iter().map(|c| c.len()).min().unwrap_or(0);
    let mut moments = Moments::default();
    let mut lanes = LaneSums::ZERO;
    for block_start in (0..n).step_by(FLUSH_EVERY) {
        let block_end = (block_start + FLUSH_EVERY).min(n);
        for start in (block_start..block_end).step_by(LANES) {
            let lane = |c: &[f32]| {
                f32x4::new(std::array::from_fn(|l| {
                    c.get(start + l).copied().unwrap_or(0.0)
                }))
            };
            let f = f32x4::new(std::array::from_fn(|l| {
                if start + l < block_end {
                    factor(start + l)
                } else {
                    0.0
                }
            }));
            lanes.add(&components.map(lane), f);
        }
        lanes.flush_into(&mut moments);
    }
    moments
}

impl Moments {
    /// The unit eigenvector of the largest eigenvalue, in the hemisphere w ≥ 0.
    ///
    /// `None` when the matrix is zero (no sample contributed) or not finite (a weight overflowed).
    /// When the largest eigenvalue is repeated the average is not unique and any of its eigenvectors
    /// is returned.
    pub(crate) fn dominant_rotation(&self) -> Option<UnitQuaternion<f32>> {
        let [ww, wx, wy, wz, xx, xy, xz, yy, yz, zz] = self.sum;
        let trace = ww + xx + yy + zz;
        if !(trace > 0.0 && self.sum.iter().all(|v| v.is_finite())) {
            return None;
        }
        // Scaling by the trace keeps the eigen solver away from overflow and underflow.
        let m = Matrix4::new(
            ww, wx, wy, wz, //
            wx, xx, xy, xz, //
            wy, xy, yy, yz, //
            wz, xz, yz, zz,
        ) / trace;
        let eigen = SymmetricEigen::new(m);
        let best = eigen.eigenvalues.imax();
        let v = eigen.eigenvectors.column(best);
        let q = Quaternion::new(v[0] as f32, v[1] as f32, v[2] as f32, v[3] as f32);
        let norm = q.norm();
        if !(norm > 0.0 && norm.is_finite()) {
            return None;
        }
        Some(canonical(UnitQuaternion::new_unchecked(q / norm)))
    }
}
