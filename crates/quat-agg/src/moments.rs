//! The 4×4 moment matrix Σ fᵢ qᵢ qᵢᵀ, accumulated in f32 lanes, and its dominant eigenvector.

use nalgebra::{Matrix4, Quaternion, SymmetricEigen, UnitQuaternion};

use crate::sample::{DenseSample, canonical, is_usable_norm_squared};

/// Samples per lane group; eight f32 lanes fill one AVX register or two SSE registers.
pub(crate) const LANES: usize = 8;

/// Samples summed in f32 before the partial sums move to f64. Each lane then adds at most
/// `FLUSH_EVERY / LANES` terms, which keeps the f32 rounding error below about 1e-5 relative.
const FLUSH_EVERY: usize = 1024;

/// One lane group of quaternion components, w, x, y, z.
pub(crate) type Lanes4 = [[f32; LANES]; 4];

/// The ten distinct entries of the symmetric 4×4 matrix Σ fᵢ qᵢ qᵢᵀ, in the order
/// ww, wx, wy, wz, xx, xy, xz, yy, yz, zz.
#[derive(Clone, Copy, Debug, Default)]
pub(crate) struct Moments {
    sum: [f64; 10],
}

/// Per-lane f32 partial sums of the ten entries.
struct LaneSums([[f32; LANES]; 10]);

impl LaneSums {
    const ZERO: Self = Self([[0.0; LANES]; 10]);

    /// Adds fₗ qₗ qₗᵀ for every lane; a lane with f = 0 and q = 0 adds nothing.
    #[inline(always)]
    fn add(&mut self, q: &Lanes4, factor: &[f32; LANES]) {
        let [w, x, y, z] = q;
        let s = &mut self.0;
        for l in 0..LANES {
            let (fw, fx, fy, fz) = (
                factor[l] * w[l],
                factor[l] * x[l],
                factor[l] * y[l],
                factor[l] * z[l],
            );
            s[0][l] += fw * w[l];
            s[1][l] += fw * x[l];
            s[2][l] += fw * y[l];
            s[3][l] += fw * z[l];
            s[4][l] += fx * x[l];
            s[5][l] += fx * y[l];
            s[6][l] += fx * z[l];
            s[7][l] += fy * y[l];
            s[8][l] += fy * z[l];
            s[9][l] += fz * z[l];
        }
    }

    /// Moves the partial sums into f64 and clears them.
    fn flush_into(&mut self, moments: &mut Moments) {
        for (total, lanes) in moments.sum.iter_mut().zip(&self.0) {
            *total += lanes.iter().map(|&v| f64::from(v)).sum::<f64>();
        }
        *self = Self::ZERO;
    }
}

/// Copies up to `LANES` samples into lane arrays; missing lanes stay zero and are thus unusable.
#[inline(always)]
pub(crate) fn gather(chunk: &[DenseSample]) -> (Lanes4, [f32; LANES]) {
    let mut q = [[0.0; LANES]; 4];
    let mut confidence = [0.0; LANES];
    for (l, sample) in chunk.iter().enumerate().take(LANES) {
        for c in 0..4 {
            q[c][l] = sample.wxyz[c];
        }
        confidence[l] = sample.seg_confidence;
    }
    (q, confidence)
}

/// The squared norm of every lane.
#[inline(always)]
pub(crate) fn norms_squared(q: &Lanes4) -> [f32; LANES] {
    let mut n2 = [0.0; LANES];
    for (l, n) in n2.iter_mut().enumerate() {
        *n = q[0][l] * q[0][l] + q[1][l] * q[1][l] + q[2][l] * q[2][l] + q[3][l] * q[3][l];
    }
    n2
}

/// Σ fᵢ qᵢ qᵢᵀ over raw samples, where `factor(n2, confidence)` gives fᵢ from the squared norm and the
/// segmentation confidence of each sample. Unusable samples, and samples whose factor is not finite and
/// positive, contribute nothing; the factor is evaluated for every sample, so it must not panic.
#[inline(always)]
pub(crate) fn accumulate_dense(
    samples: &[DenseSample],
    factor: impl Fn(f32, f32) -> f32,
) -> Moments {
    let mut moments = Moments::default();
    let mut lanes = LaneSums::ZERO;
    for block in samples.chunks(FLUSH_EVERY) {
        let mut groups = block.chunks_exact(LANES);
        for group in &mut groups {
            add_dense_group(&mut lanes, group, &factor);
        }
        add_dense_group(&mut lanes, groups.remainder(), &factor);
        lanes.flush_into(&mut moments);
    }
    moments
}

#[inline(always)]
fn add_dense_group(lanes: &mut LaneSums, group: &[DenseSample], factor: &impl Fn(f32, f32) -> f32) {
    let (mut q, confidence) = gather(group);
    let n2 = norms_squared(&q);
    let mut f = [0.0; LANES];
    for l in 0..LANES {
        let candidate = factor(n2[l], confidence[l]);
        // Comparisons with NaN are false, so NaN samples and NaN factors are dropped here.
        let keep = is_usable_norm_squared(n2[l]) && candidate > 0.0 && candidate < f32::INFINITY;
        f[l] = if keep { candidate } else { 0.0 };
        for c in q.iter_mut() {
            c[l] = if keep { c[l] } else { 0.0 };
        }
    }
    lanes.add(&q, &f);
}

/// Σ fᵢ qᵢ qᵢᵀ over samples already split into component slices, with fᵢ = `factor(i)`;
/// the caller guarantees that a zero factor goes with a finite quaternion.
#[inline(always)]
pub(crate) fn accumulate_components(
    components: [&[f32]; 4],
    factor: impl Fn(usize) -> f32,
) -> Moments {
    let [w, x, y, z] = components;
    let n = w.len().min(x.len()).min(y.len()).min(z.len());
    let mut moments = Moments::default();
    let mut lanes = LaneSums::ZERO;
    let mut start = 0;
    while start < n {
        let end = (start + FLUSH_EVERY).min(n);
        let mut i = start;
        while i < end {
            let mut q = [[0.0; LANES]; 4];
            let mut f = [0.0; LANES];
            for l in 0..LANES.min(end - i) {
                q[0][l] = w[i + l];
                q[1][l] = x[i + l];
                q[2][l] = y[i + l];
                q[3][l] = z[i + l];
                f[l] = factor(i + l);
            }
            lanes.add(&q, &f);
            i += LANES;
        }
        lanes.flush_into(&mut moments);
        start = end;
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
