//! Fixed bilinear ×2 and ×8 upsampling as two matmuls (rows, then columns).
//!
//! PoseCNN upsamples with transposed convolutions whose fixed, channel-diagonal kernels have
//! size 2s, stride s and SAME padding; the 1-D factors are `[0.25, 0.75, 0.75, 0.25]` for s = 2 and
//! `(2j+1)/16` mirrored for s = 8. Written out, output sample `o` reads the input at the
//! half-pixel position `(o + 0.5)/s − 0.5` with linear weights, and input samples outside the
//! image contribute **zero** (the transposed convolution's zero padding). So the first and last
//! `s/2` outputs along each axis are attenuated (e.g. `y[0] = 0.75·x[0]` for s = 2), unlike
//! PyTorch's `nn.Upsample`, which replicates the border. This module reproduces the
//! transposed-convolution semantics exactly, as a constant `[s·n, n]` matrix per axis.

use candle_core::{Device, Result, Tensor};

/// The `[n·factor, n]` row-major interpolation matrix of PoseCNN's transposed-conv upsampling.
pub fn bilinear_matrix(n: usize, factor: usize) -> Vec<f32> {
    let out = n * factor;
    let mut m = vec![0f32; out * n];
    for o in 0..out {
        let src = (o as f64 + 0.5) / factor as f64 - 0.5;
        let i0 = src.floor();
        let t = src - i0;
        for (i, weight) in [(i0 as isize, 1.0 - t), (i0 as isize + 1, t)] {
            if (0..n as isize).contains(&i) {
                m[o * n + i as usize] = weight as f32;
            }
        }
    }
    m
}

/// Upsamples `x` `[B, C, h, w]` to `[B, C, h·factor, w·factor]`.
///
/// Differentiable: it is two matmuls with constant matrices.
pub fn upsample_bilinear(x: &Tensor, factor: usize) -> Result<Tensor> {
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
