//! AVX2 and FMA kernels for x86-64, used when the running CPU has both features.
//!
//! The workspace builds for baseline x86-64 (SSE2), so these functions enable the features themselves
//! and are called only after [`available`] has confirmed them at run time.

use std::arch::x86_64::{
    __m256, __m256i, _CMP_GE_OQ, _CMP_GT_OQ, _mm_loadu_ps, _mm256_add_ps, _mm256_and_ps,
    _mm256_castpd_ps, _mm256_castps_pd, _mm256_castps_si256, _mm256_cmp_ps, _mm256_div_ps,
    _mm256_fmadd_ps, _mm256_loadu_ps, _mm256_mul_ps, _mm256_set_m128, _mm256_set1_ps,
    _mm256_setr_ps, _mm256_setzero_ps, _mm256_setzero_si256, _mm256_sqrt_ps, _mm256_storeu_ps,
    _mm256_storeu_si256, _mm256_sub_epi32, _mm256_unpackhi_pd, _mm256_unpackhi_ps,
    _mm256_unpacklo_pd, _mm256_unpacklo_ps,
};

use crate::moments::{DenseFactor, FLUSH_EVERY, Moments};
use crate::sample::DenseSample;

/// Samples per lane group, one AVX register of f32.
pub(crate) const LANES: usize = 8;

/// Whether the running CPU has AVX2 and FMA; `std` caches the answer, so a call is one atomic load.
#[inline]
pub(crate) fn available() -> bool {
    is_x86_feature_detected!("avx2") && is_x86_feature_detected!("fma")
}

/// The lanes of a register as an array.
#[target_feature(enable = "avx2,fma")]
#[inline]
fn to_array(v: __m256) -> [f32; LANES] {
    let mut out = [0.0_f32; LANES];
    // SAFETY: `out` is eight writable f32; the store is unaligned.
    unsafe { _mm256_storeu_ps(out.as_mut_ptr(), v) };
    out
}

/// Eight consecutive f32 as one register.
#[target_feature(enable = "avx2,fma")]
#[inline]
fn load(values: &[f32; LANES]) -> __m256 {
    // SAFETY: `values` is eight readable f32; the load is unaligned.
    unsafe { _mm256_loadu_ps(values.as_ptr()) }
}

/// Loads eight samples as component vectors w, x, y, z: lane l holds sample l.
///
/// Samples l and l + 4 share a register row, so one in-lane 4×4 transpose per half does the rest.
#[target_feature(enable = "avx2,fma")]
#[inline]
fn load_group(group: &[DenseSample; LANES]) -> [__m256; 4] {
    // SAFETY: each `wxyz` is four readable f32; the loads are unaligned.
    let half = |i: usize| unsafe { _mm_loadu_ps(group[i].wxyz.as_ptr()) };
    let row = |i: usize| _mm256_set_m128(half(i + 4), half(i));
    let (r0, r1, r2, r3) = (row(0), row(1), row(2), row(3));
    // t0 = w0 w1 x0 x1, t1 = y0 y1 z0 z1, t2 = w2 w3 x2 x3, t3 = y2 y3 z2 z3 (per 128-bit half).
    let (t0, t1) = (_mm256_unpacklo_ps(r0, r1), _mm256_unpackhi_ps(r0, r1));
    let (t2, t3) = (_mm256_unpacklo_ps(r2, r3), _mm256_unpackhi_ps(r2, r3));
    let lo = |a: __m256, b: __m256| {
        _mm256_castpd_ps(_mm256_unpacklo_pd(_mm256_castps_pd(a), _mm256_castps_pd(b)))
    };
    let hi = |a: __m256, b: __m256| {
        _mm256_castpd_ps(_mm256_unpackhi_pd(_mm256_castps_pd(a), _mm256_castps_pd(b)))
    };
    [lo(t0, t2), hi(t0, t2), lo(t1, t3), hi(t1, t3)]
}

/// The squared norm of every lane, rounded exactly as `DenseSample::norm_squared` (no FMA, same order),
/// so that a pruning threshold taken from either compares equal in the other.
#[target_feature(enable = "avx2,fma")]
#[inline]
fn norms_squared([w, x, y, z]: [__m256; 4]) -> __m256 {
    let square = |c: __m256| _mm256_mul_ps(c, c);
    _mm256_add_ps(
        _mm256_add_ps(_mm256_add_ps(square(w), square(x)), square(y)),
        square(z),
    )
}

/// Lanes whose squared norm is in (0, ∞); ordered comparisons are false for NaN.
#[target_feature(enable = "avx2,fma")]
#[inline]
fn usable_lanes(n2: __m256) -> __m256 {
    _mm256_and_ps(
        _mm256_cmp_ps::<_CMP_GT_OQ>(n2, _mm256_setzero_ps()),
        _mm256_cmp_ps::<_CMP_GT_OQ>(_mm256_set1_ps(f32::INFINITY), n2),
    )
}

/// Writes the bit pattern of each sample's squared norm to `keys`, 0 for unusable samples, and returns
/// how many are usable; `keys` has one slot per sample.
#[target_feature(enable = "avx2,fma")]
pub(crate) fn squared_norm_keys(samples: &[DenseSample], keys: &mut [u32]) -> usize {
    let (groups, tail) = samples.as_chunks::<LANES>();
    let (key_groups, key_tail) = keys.as_chunks_mut::<LANES>();
    let mut usable = _mm256_setzero_si256();
    for (group, out) in groups.iter().zip(key_groups) {
        let n2 = norms_squared(load_group(group));
        let kept = usable_lanes(n2);
        usable = _mm256_sub_epi32(usable, _mm256_castps_si256(kept));
        // SAFETY: `out` is eight writable u32; the store is unaligned.
        unsafe {
            _mm256_storeu_si256(
                out.as_mut_ptr().cast(),
                _mm256_castps_si256(_mm256_and_ps(kept, n2)),
            )
        };
    }
    let mut count: usize = int_lanes(usable).iter().map(|&c| c as usize).sum();
    for (sample, key) in tail.iter().zip(key_tail) {
        let n2 = sample.norm_squared();
        let kept = n2 > 0.0 && n2 < f32::INFINITY;
        *key = if kept { n2.to_bits() } else { 0 };
        count += usize::from(kept);
    }
    count
}

/// Σ fᵢ qᵢ qᵢᵀ over raw samples, with the same factors and the same skipping rules as the portable kernel.
#[target_feature(enable = "avx2,fma")]
pub(crate) fn dense_moments(samples: &[DenseSample], factor: DenseFactor) -> Moments {
    let one = _mm256_set1_ps(1.0);
    match factor {
        DenseFactor::Unit => accumulate(samples, |n2, _| _mm256_div_ps(one, n2)),
        DenseFactor::Norm => accumulate(samples, |n2, _| _mm256_div_ps(one, _mm256_sqrt_ps(n2))),
        DenseFactor::Segmentation => accumulate(samples, |n2, group| {
            let c = |i: usize| group[i].seg_confidence;
            let confidence = _mm256_setr_ps(c(0), c(1), c(2), c(3), c(4), c(5), c(6), c(7));
            _mm256_div_ps(confidence, n2)
        }),
        DenseFactor::NormAtLeast(threshold) => {
            let threshold = _mm256_set1_ps(threshold);
            accumulate(samples, |n2, _| {
                let kept = _mm256_cmp_ps::<_CMP_GE_OQ>(n2, threshold);
                _mm256_and_ps(kept, _mm256_div_ps(one, _mm256_sqrt_ps(n2)))
            })
        }
    }
}

#[target_feature(enable = "avx2,fma")]
#[inline]
fn accumulate(
    samples: &[DenseSample],
    factor: impl Fn(__m256, &[DenseSample; LANES]) -> __m256,
) -> Moments {
    let mut moments = Moments::default();
    for block in samples.chunks(FLUSH_EVERY) {
        let mut sums = [_mm256_setzero_ps(); 10];
        let (groups, tail) = block.as_chunks::<LANES>();
        for group in groups {
            add_group(&mut sums, group, &factor);
        }
        if !tail.is_empty() {
            // Zero samples are unusable and add nothing.
            let mut padded = [DenseSample::default(); LANES];
            padded[..tail.len()].copy_from_slice(tail);
            add_group(&mut sums, &padded, &factor);
        }
        for (total, lanes) in moments.sum.iter_mut().zip(sums) {
            *total += to_array(lanes).iter().map(|&v| f64::from(v)).sum::<f64>();
        }
    }
    moments
}

#[target_feature(enable = "avx2,fma")]
#[inline]
fn add_group(
    sums: &mut [__m256; 10],
    group: &[DenseSample; LANES],
    factor: &impl Fn(__m256, &[DenseSample; LANES]) -> __m256,
) {
    let [w, x, y, z] = load_group(group);
    let n2 = norms_squared([w, x, y, z]);
    let f = factor(n2, group);
    // NaN samples and NaN factors fail both masks.
    let keep = _mm256_and_ps(usable_lanes(n2), usable_lanes(f));
    let [w, x, y, z] = [w, x, y, z].map(|c| _mm256_and_ps(keep, c));
    let f = _mm256_and_ps(keep, f);
    let (fw, fx, fy, fz) = (
        _mm256_mul_ps(f, w),
        _mm256_mul_ps(f, x),
        _mm256_mul_ps(f, y),
        _mm256_mul_ps(f, z),
    );
    let products = [
        (fw, w),
        (fw, x),
        (fw, y),
        (fw, z),
        (fx, x),
        (fx, y),
        (fx, z),
        (fy, y),
        (fy, z),
        (fz, z),
    ];
    for (sum, (a, b)) in sums.iter_mut().zip(products) {
        *sum = _mm256_fmadd_ps(a, b, *sum);
    }
}

/// Hypotheses scored together in one pass over the samples; their broadcast components and per-lane
/// scores stay in registers or L1.
pub(crate) const HYPOTHESES_PER_PASS: usize = 4;

/// Samples per block of f32 weight sums: each lane adds at most `SCORE_BLOCK / LANES` weights in f32
/// before the sum moves to f64.
const SCORE_BLOCK: usize = 1024;

/// The inlier count and inlier weight sum of each hypothesis, over unit samples in component slices
/// whose common length is a multiple of [`LANES`]. Weights are summed only if `WEIGHTED`.
#[target_feature(enable = "avx2,fma")]
pub(crate) fn score_hypotheses<const WEIGHTED: bool>(
    components: [&[f32]; 4],
    weight: &[f32],
    hypotheses: &[[f32; 4]; HYPOTHESES_PER_PASS],
    abs_dot_bound: f32,
) -> [(usize, f64); HYPOTHESES_PER_PASS] {
    let [w, x, y, z] = components;
    let broadcast = hypotheses.map(|h| h.map(|c| _mm256_set1_ps(c)));
    let bound = _mm256_set1_ps(abs_dot_bound);
    let abs_mask = _mm256_set1_ps(f32::from_bits(0x7fff_ffff));
    let mut counts = [_mm256_setzero_si256(); HYPOTHESES_PER_PASS];
    let mut totals = [0.0_f64; HYPOTHESES_PER_PASS];
    let blocks = w
        .chunks(SCORE_BLOCK)
        .zip(x.chunks(SCORE_BLOCK))
        .zip(y.chunks(SCORE_BLOCK))
        .zip(z.chunks(SCORE_BLOCK))
        .zip(weight.chunks(SCORE_BLOCK));
    for ((((w, x), y), z), weight) in blocks {
        let mut sums = [_mm256_setzero_ps(); HYPOTHESES_PER_PASS];
        let groups = w
            .as_chunks::<LANES>()
            .0
            .iter()
            .zip(x.as_chunks::<LANES>().0)
            .zip(y.as_chunks::<LANES>().0)
            .zip(z.as_chunks::<LANES>().0)
            .zip(weight.as_chunks::<LANES>().0);
        for ((((w, x), y), z), weight) in groups {
            let (w, x, y, z) = (load(w), load(x), load(y), load(z));
            for ((count, sum), [hw, hx, hy, hz]) in counts.iter_mut().zip(&mut sums).zip(&broadcast)
            {
                let dot = _mm256_fmadd_ps(
                    *hw,
                    w,
                    _mm256_fmadd_ps(*hx, x, _mm256_fmadd_ps(*hy, y, _mm256_mul_ps(*hz, z))),
                );
                let inlier = _mm256_cmp_ps::<_CMP_GT_OQ>(_mm256_and_ps(dot, abs_mask), bound);
                // A true lane is all ones, −1 as an integer.
                *count = _mm256_sub_epi32(*count, _mm256_castps_si256(inlier));
                if WEIGHTED {
                    *sum = _mm256_add_ps(*sum, _mm256_and_ps(inlier, load(weight)));
                }
            }
        }
        for (total, sum) in totals.iter_mut().zip(sums) {
            *total += to_array(sum).iter().map(|&v| f64::from(v)).sum::<f64>();
        }
    }
    let mut scores = [(0_usize, 0.0_f64); HYPOTHESES_PER_PASS];
    for ((score, count), total) in scores.iter_mut().zip(counts).zip(totals) {
        let count: usize = int_lanes(count).iter().map(|&c| c as usize).sum();
        *score = (count, if WEIGHTED { total } else { count as f64 });
    }
    scores
}

/// The lanes of an integer register as an array.
#[target_feature(enable = "avx2,fma")]
#[inline]
fn int_lanes(v: __m256i) -> [u32; LANES] {
    let mut out = [0_u32; LANES];
    // SAFETY: `out` is 32 writable bytes; the store is unaligned.
    unsafe { _mm256_storeu_si256(out.as_mut_ptr().cast(), v) };
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::moments::accumulate_dense_portable;

    /// A deterministic mix of samples, some unusable, whose count is not a multiple of the lanes.
    fn samples() -> Vec<DenseSample> {
        (0..1031_u32)
            .map(|i| {
                let t = i as f32;
                let wxyz = [
                    (t * 0.37).sin(),
                    (t * 0.11).cos(),
                    (t * 0.53).sin(),
                    0.2 + t * 1e-3,
                ];
                let sample =
                    DenseSample::new(wxyz.map(|c| c * (1.0 + (i % 5) as f32)), (t * 0.7).cos());
                match i % 97 {
                    3 => DenseSample::new([f32::NAN, 0.0, 0.0, 1.0], 1.0),
                    5 => DenseSample::new([f32::INFINITY, 0.0, 0.0, 1.0], 1.0),
                    7 => DenseSample::default(),
                    _ => sample,
                }
            })
            .collect()
    }

    /// Σ fᵢ qᵢ qᵢᵀ in f64 from the same f32 squared norms and factors as both kernels (same order,
    /// correctly rounded), with the sums of |fᵢ qᵢ qᵢᵀ| that bound every kernel's rounding error.
    fn reference(samples: &[DenseSample], factor: DenseFactor) -> ([f64; 10], [f64; 10]) {
        let mut sum = [0.0_f64; 10];
        let mut magnitude = [0.0_f64; 10];
        for s in samples {
            let [w, x, y, z] = s.wxyz;
            let n2 = ((w * w + x * x) + y * y) + z * z;
            let f = match factor {
                DenseFactor::Unit => 1.0 / n2,
                DenseFactor::Norm => 1.0 / n2.sqrt(),
                DenseFactor::Segmentation => s.seg_confidence / n2,
                DenseFactor::NormAtLeast(t) if n2 >= t => 1.0 / n2.sqrt(),
                DenseFactor::NormAtLeast(_) => 0.0,
            };
            let usable = |v: f32| v > 0.0 && v < f32::INFINITY;
            if !(usable(n2) && usable(f)) {
                continue;
            }
            let q = [w, x, y, z].map(f64::from);
            let mut k = 0;
            for a in 0..4 {
                for b in a..4 {
                    let term = f64::from(f) * q[a] * q[b];
                    sum[k] += term;
                    magnitude[k] += term.abs();
                    k += 1;
                }
            }
        }
        (sum, magnitude)
    }

    /// Both kernels against the f64 reference, each within its own rounding-error bound.
    ///
    /// They share the f32 squared norm and factor bit for bit (the same operations in the same order,
    /// IEEE division and square root, which every x86-64 CPU rounds alike). What remains is f32
    /// rounding of two products and of a recursive sum of at most `FLUSH_EVERY / lanes` terms per lane
    /// before the f64 flush: |error| ≤ (terms per lane + 2)·u·Σ|fᵢ qₐ q_b| with u = 2⁻²⁴ (Higham,
    /// "Accuracy and Stability of Numerical Algorithms", §4.2), plus f64 rounding, which is far smaller.
    /// The bound holds on any CPU, so neither check can pass on one machine and fail on another.
    #[test]
    fn dense_moments_are_within_the_rounding_bound_of_an_f64_reference() {
        // Many samples (long per-lane sums), and three samples of norms that are not powers of two
        // (one term per lane, where the bound is a few ulps and an estimated reciprocal shows).
        let few = [
            DenseSample::new([1.5, 0.25, -0.5, 0.75], 0.9),
            DenseSample::new([0.3, -0.2, 0.1, 0.05], 0.6),
            DenseSample::new([-2.0, 3.0, 1.0, 2.5], 0.3),
        ];
        for samples in [samples(), few.to_vec()] {
            check_against_reference(&samples);
        }
    }

    fn check_against_reference(samples: &[DenseSample]) {
        let u = f64::from(f32::EPSILON) / 2.0;
        for factor in [
            DenseFactor::Unit,
            DenseFactor::Norm,
            DenseFactor::Segmentation,
            DenseFactor::NormAtLeast(0.2),
        ] {
            let (exact, magnitude) = reference(samples, factor);
            let mut kernels = vec![(
                "portable",
                accumulate_dense_portable(samples, factor),
                crate::moments::LANES,
            )];
            if available() {
                // SAFETY: `available` confirmed AVX2 and FMA just above.
                kernels.push(("avx2", unsafe { dense_moments(samples, factor) }, LANES));
            }
            for (name, moments, lanes) in kernels {
                let terms_per_lane = samples.len().div_ceil(lanes).min(FLUSH_EVERY / lanes) as f64;
                for k in 0..10 {
                    let bound = (terms_per_lane + 2.0) * u * magnitude[k] + 1e-12 * magnitude[k];
                    let error = (moments.sum[k] - exact[k]).abs();
                    assert!(
                        error <= bound,
                        "{name} {factor:?} entry {k}: {} against {} (error {error:e}, bound {bound:e})",
                        moments.sum[k],
                        exact[k]
                    );
                }
            }
        }
    }

    #[test]
    fn keys_are_the_bits_of_the_squared_norms() {
        if !available() {
            return;
        }
        let samples = samples();
        let mut keys = vec![0; samples.len()];
        // SAFETY: `available` confirmed AVX2 and FMA above.
        let usable = unsafe { squared_norm_keys(&samples, &mut keys) };
        assert_eq!(usable, samples.iter().filter(|s| s.is_usable()).count());
        for (sample, &key) in samples.iter().zip(&keys) {
            let expected = if sample.is_usable() {
                sample.norm_squared().to_bits()
            } else {
                0
            };
            assert_eq!(key, expected, "{sample:?}");
        }
    }
}
