//! Fixed bilinear ×2 and ×8 upsampling, two taps per axis (rows, then columns).
//!
//! PoseCNN upsamples with transposed convolutions whose fixed, channel-diagonal kernels have
//! size 2s, stride s and SAME padding; the 1-D factors are `[0.25, 0.75, 0.75, 0.25]` for s = 2 and
//! `(2j+1)/16` mirrored for s = 8. Written out, output sample `o` reads the input at the
//! half-pixel position `(o + 0.5)/s − 0.5` with linear weights, and input samples outside the
//! image contribute **zero** (the transposed convolution's zero padding). So the first and last
//! `s/2` outputs along each axis are attenuated (e.g. `y[0] = 0.75·x[0]` for s = 2), unlike
//! PyTorch's `nn.Upsample`, which replicates the border. This module reproduces the
//! transposed-convolution semantics exactly: a constant `[s·n, n]` matrix per axis with two
//! non-zero taps per row.

use crate::ops::conv::contiguous_f32;
use candle_core::{CpuStorage, CustomOp1, DType, Device, Layout, Result, Shape, Tensor};
use rayon::prelude::*;

/// The two linear taps `(input index, weight)` of every output sample along an axis of `n`
/// inputs; a tap that falls outside the image has weight 0 (and index 0).
pub(crate) fn bilinear_taps(n: usize, factor: usize) -> Vec<[(usize, f32); 2]> {
    (0..n * factor)
        .map(|o| {
            let src = (o as f64 + 0.5) / factor as f64 - 0.5;
            let i0 = src.floor();
            let t = src - i0;
            [(i0 as isize, 1.0 - t), (i0 as isize + 1, t)].map(|(i, weight)| {
                if (0..n as isize).contains(&i) {
                    (i as usize, weight as f32)
                } else {
                    (0, 0.0)
                }
            })
        })
        .collect()
}

/// The `[n·factor, n]` row-major interpolation matrix of PoseCNN's transposed-conv upsampling.
pub fn bilinear_matrix(n: usize, factor: usize) -> Vec<f32> {
    let mut m = vec![0f32; n * factor * n];
    for (o, taps) in bilinear_taps(n, factor).iter().enumerate() {
        for &(i, weight) in taps {
            m[o * n + i] += weight;
        }
    }
    m
}

/// Upsamples `x` `[B, C, h, w]` to `[B, C, h·factor, w·factor]`.
///
/// Differentiable. On the CPU (f32) it is one op, [`Upsample`], that applies the two taps per
/// axis directly; elsewhere it is two matmuls with the constant [`bilinear_matrix`]es.
pub fn upsample_bilinear(x: &Tensor, factor: usize) -> Result<Tensor> {
    if x.device().is_cpu() && x.dtype() == DType::F32 {
        return x.contiguous()?.apply_op1(Upsample { factor });
    }
    let (_, _, h, w) = x.dims4()?;
    let device: &Device = x.device();
    let rows = Tensor::from_vec(bilinear_matrix(h, factor), (h * factor, h), device)?
        .to_dtype(x.dtype())?;
    let cols_t = Tensor::from_vec(bilinear_matrix(w, factor), (w * factor, w), device)?
        .to_dtype(x.dtype())?
        .t()?
        .contiguous()?;
    rows.broadcast_matmul(x)?.broadcast_matmul(&cols_t)
}

/// PoseCNN's fixed bilinear upsampling of every `[h, w]` plane by `factor`; its backward is
/// [`UpsampleAdjoint`].
#[derive(Debug, Clone, Copy)]
pub struct Upsample {
    /// The integer scale factor.
    pub factor: usize,
}

/// The adjoint (transpose) of [`Upsample`]: `[B, C, h·s, w·s]` → `[B, C, h, w]`.
#[derive(Debug, Clone, Copy)]
pub struct UpsampleAdjoint {
    /// The integer scale factor s.
    pub factor: usize,
    /// The coarse height h.
    pub height: usize,
    /// The coarse width w.
    pub width: usize,
}

impl CustomOp1 for Upsample {
    fn name(&self) -> &'static str {
        "bilinear-upsample"
    }

    fn cpu_fwd(&self, storage: &CpuStorage, layout: &Layout) -> Result<(CpuStorage, Shape)> {
        let (b, c, h, w) = layout.shape().dims4()?;
        let x = contiguous_f32(storage, layout, self.name())?;
        let s = self.factor;
        let (big_h, big_w) = (h * s, w * s);
        let (row_taps, col_taps) = (bilinear_taps(h, s), bilinear_taps(w, s));
        let mut y = vec![0f32; b * c * big_h * big_w];
        y.par_chunks_mut(big_h * big_w)
            .zip(x.par_chunks(h * w))
            .for_each(|(out, plane)| {
                // Columns first (h × W), then rows.
                let mut wide = vec![0f32; h * big_w];
                for (src, dst) in plane.chunks(w).zip(wide.chunks_mut(big_w)) {
                    for (d, taps) in dst.iter_mut().zip(&col_taps) {
                        *d = taps[0].1 * src[taps[0].0] + taps[1].1 * src[taps[1].0];
                    }
                }
                for (dst, taps) in out.chunks_mut(big_w).zip(&row_taps) {
                    let (a, b) = (&wide[taps[0].0 * big_w..], &wide[taps[1].0 * big_w..]);
                    for ((d, a), b) in dst.iter_mut().zip(a).zip(b) {
                        *d = taps[0].1 * a + taps[1].1 * b;
                    }
                }
            });
        Ok((CpuStorage::F32(y), Shape::from((b, c, big_h, big_w))))
    }

    fn bwd(&self, arg: &Tensor, _res: &Tensor, grad_res: &Tensor) -> Result<Option<Tensor>> {
        let (_, _, height, width) = arg.dims4()?;
        let adjoint = UpsampleAdjoint {
            factor: self.factor,
            height,
            width,
        };
        Ok(Some(grad_res.contiguous()?.apply_op1_no_bwd(&adjoint)?))
    }
}

impl CustomOp1 for UpsampleAdjoint {
    fn name(&self) -> &'static str {
        "bilinear-upsample-adjoint"
    }

    fn cpu_fwd(&self, storage: &CpuStorage, layout: &Layout) -> Result<(CpuStorage, Shape)> {
        let (b, c, big_h, big_w) = layout.shape().dims4()?;
        let (h, w, s) = (self.height, self.width, self.factor);
        if (big_h, big_w) != (h * s, w * s) {
            candle_core::bail!(
                "{}: {:?} is not {h}×{w} scaled by {s}",
                self.name(),
                layout.shape()
            )
        }
        let g = contiguous_f32(storage, layout, self.name())?;
        let (row_taps, col_taps) = (bilinear_taps(h, s), bilinear_taps(w, s));
        let mut dx = vec![0f32; b * c * h * w];
        dx.par_chunks_mut(h * w)
            .zip(g.par_chunks(big_h * big_w))
            .for_each(|(out, grad)| {
                // Transposed rows first (h × W), then transposed columns.
                let mut wide = vec![0f32; h * big_w];
                for (src, taps) in grad.chunks(big_w).zip(&row_taps) {
                    for &(i, weight) in taps {
                        let dst = &mut wide[i * big_w..][..big_w];
                        for (d, s) in dst.iter_mut().zip(src) {
                            *d += weight * s;
                        }
                    }
                }
                for (src, dst) in wide.chunks(big_w).zip(out.chunks_mut(w)) {
                    for (s, taps) in src.iter().zip(&col_taps) {
                        dst[taps[0].0] += taps[0].1 * s;
                        dst[taps[1].0] += taps[1].1 * s;
                    }
                }
            });
        Ok((CpuStorage::F32(dx), Shape::from((b, c, h, w))))
    }

    fn bwd(&self, _arg: &Tensor, _res: &Tensor, grad_res: &Tensor) -> Result<Option<Tensor>> {
        let up = Upsample {
            factor: self.factor,
        };
        Ok(Some(grad_res.contiguous()?.apply_op1_no_bwd(&up)?))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn factor_two_matches_posecnn_kernel() {
        // Rows of the ×2 matrix for n = 3: interior rows are (0.25, 0.75) pairs of the kernel
        // [0.25, 0.75, 0.75, 0.25]; the first and last rows lose their outside neighbour.
        let m = bilinear_matrix(3, 2);
        let expected = [
            0.75, 0.0, 0.0, //
            0.75, 0.25, 0.0, //
            0.25, 0.75, 0.0, //
            0.0, 0.75, 0.25, //
            0.0, 0.25, 0.75, //
            0.0, 0.0, 0.75,
        ];
        for (a, b) in m.iter().zip(expected) {
            assert!((a - b).abs() < 1e-6, "{m:?}");
        }
    }

    #[test]
    fn factor_eight_interior_rows_sum_to_one_and_use_sixteenths() {
        let m = bilinear_matrix(4, 8);
        // Output 8 = 8·1 + 0 reads x[0]·7/16 + x[1]·9/16 (kernel taps 12 and 4).
        assert!((m[8 * 4] - 7.0 / 16.0).abs() < 1e-6);
        assert!((m[8 * 4 + 1] - 9.0 / 16.0).abs() < 1e-6);
        for o in 4..28 {
            let s: f32 = m[o * 4..o * 4 + 4].iter().sum();
            assert!((s - 1.0).abs() < 1e-6, "row {o} sums to {s}");
        }
    }
}
