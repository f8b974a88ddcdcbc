//! Stride-1 "same" convolutions as im2col + gemm, with a col2im backward.
//!
//! Candle's CPU conv2d backward goes through conv_transpose2d, which is slow. Here a k×k
//! convolution is `y[b] = W · cols[b] + bias`, where `cols = im2col(x)` is a custom op whose
//! backward is col2im. Candle's matmul autograd then yields dW = dY·colsᵀ and dcols = Wᵀ·dY,
//! and col2im scatters dcols back onto dX. A 1×1 convolution needs no im2col at all.
//! On a non-CPU device the layer falls back to candle's own conv2d.

use candle_core::{CpuStorage, CustomOp1, DType, Layout, Module, Result, Shape, Tensor, bail};
use candle_nn::{Init, VarBuilder};
use rayon::prelude::*;

/// im2col for a stride-1 convolution with an odd `kernel` and zero padding `kernel / 2`.
///
/// Maps `[B, C, H, W]` to `[B, C·k·k, H·W]`; row `c·k² + ky·k + kx` matches the row-major
/// flattening of a `[C_out, C, k, k]` weight. Its backward is [`Col2Im`].
#[derive(Debug, Clone, Copy)]
pub struct Im2Col {
    /// The (odd) kernel size k.
    pub kernel: usize,
}

/// The adjoint of [`Im2Col`]: sums `[B, C·k·k, H·W]` columns back onto `[B, C, H, W]`.
#[derive(Debug, Clone, Copy)]
pub struct Col2Im {
    /// The (odd) kernel size k.
    pub kernel: usize,
    /// Number of image channels C.
    pub channels: usize,
    /// Image height H.
    pub height: usize,
    /// Image width W.
    pub width: usize,
}

/// The valid destination range `[lo, hi)` of a row of `len` when shifted by `shift`.
fn shifted_range(len: usize, shift: isize) -> (usize, usize) {
    let lo = (-shift).clamp(0, len as isize) as usize;
    let hi = (len as isize - shift).clamp(0, len as isize) as usize;
    (lo, hi.max(lo))
}

fn contiguous_f32<'a>(storage: &'a CpuStorage, layout: &Layout, op: &str) -> Result<&'a [f32]> {
    let CpuStorage::F32(data) = storage else {
        bail!("{op}: only f32 storage is supported")
    };
    match layout.contiguous_offsets() {
        Some((start, end)) => Ok(&data[start..end]),
        None => bail!("{op}: the input must be contiguous"),
    }
}

/// Fills one channel's `k·k` column rows from its `h×w` plane.
fn im2col_plane(plane: &[f32], cols: &mut [f32], kernel: usize, h: usize, w: usize) {
    let pad = (kernel / 2) as isize;
    let hw = h * w;
    for ky in 0..kernel {
        for kx in 0..kernel {
            let rows = &mut cols[(ky * kernel + kx) * hw..][..hw];
            let dy = ky as isize - pad;
            let dx = kx as isize - pad;
            let (x_lo, x_hi) = shifted_range(w, dx);
            for y in 0..h {
                let dst = &mut rows[y * w..][..w];
                let sy = y as isize + dy;
                if sy < 0 || sy >= h as isize || x_lo == x_hi {
                    dst.fill(0.0);
                    continue;
                }
                let src = &plane[sy as usize * w..][..w];
                dst[..x_lo].fill(0.0);
                dst[x_hi..].fill(0.0);
                let s_lo = (x_lo as isize + dx) as usize;
                dst[x_lo..x_hi].copy_from_slice(&src[s_lo..s_lo + (x_hi - x_lo)]);
            }
        }
    }
}

/// Accumulates one channel's `k·k` column rows back onto its `h×w` plane.
fn col2im_plane(cols: &[f32], plane: &mut [f32], kernel: usize, h: usize, w: usize) {
    let pad = (kernel / 2) as isize;
    let hw = h * w;
    plane.fill(0.0);
    for ky in 0..kernel {
        for kx in 0..kernel {
            let rows = &cols[(ky * kernel + kx) * hw..][..hw];
            let dy = ky as isize - pad;
            let dx = kx as isize - pad;
            let (x_lo, x_hi) = shifted_range(w, dx);
            if x_lo == x_hi {
                continue;
            }
            for y in 0..h {
                let sy = y as isize + dy;
                if sy < 0 || sy >= h as isize {
                    continue;
                }
                let src = &rows[y * w + x_lo..y * w + x_hi];
                let s_lo = (x_lo as isize + dx) as usize;
                let dst = &mut plane[sy as usize * w + s_lo..][..x_hi - x_lo];
                for (d, s) in dst.iter_mut().zip(src) {
                    *d += s;
                }
            }
        }
    }
}

impl CustomOp1 for Im2Col {
    fn name(&self) -> &'static str {
        "im2col"
    }

    fn cpu_fwd(&self, storage: &CpuStorage, layout: &Layout) -> Result<(CpuStorage, Shape)> {
        let (b, c, h, w) = layout.shape().dims4()?;
        let input = contiguous_f32(storage, layout, self.name())?;
        let k2 = self.kernel * self.kernel;
        let mut cols = vec![0f32; b * c * k2 * h * w];
        cols.par_chunks_mut(k2 * h * w)
            .zip(input.par_chunks(h * w))
            .for_each(|(cols, plane)| im2col_plane(plane, cols, self.kernel, h, w));
        Ok((CpuStorage::F32(cols), Shape::from((b, c * k2, h * w))))
    }

    fn bwd(&self, arg: &Tensor, _res: &Tensor, grad_res: &Tensor) -> Result<Option<Tensor>> {
        let (_, channels, height, width) = arg.dims4()?;
        let col2im = Col2Im {
            kernel: self.kernel,
            channels,
            height,
            width,
        };
        Ok(Some(grad_res.contiguous()?.apply_op1(col2im)?))
    }
}

impl CustomOp1 for Col2Im {
    fn name(&self) -> &'static str {
        "col2im"
    }

    fn cpu_fwd(&self, storage: &CpuStorage, layout: &Layout) -> Result<(CpuStorage, Shape)> {
        let (b, rows, n) = layout.shape().dims3()?;
        let (c, h, w) = (self.channels, self.height, self.width);
        let k2 = self.kernel * self.kernel;
        if rows != c * k2 || n != h * w {
            bail!(
                "col2im: columns {:?} do not match C={c}, k={}, H={h}, W={w}",
                layout.shape(),
                self.kernel
            )
        }
        let cols = contiguous_f32(storage, layout, self.name())?;
        let mut image = vec![0f32; b * c * h * w];
        image
            .par_chunks_mut(h * w)
            .zip(cols.par_chunks(k2 * h * w))
            .for_each(|(plane, cols)| col2im_plane(cols, plane, self.kernel, h, w));
        Ok((CpuStorage::F32(image), Shape::from((b, c, h, w))))
    }

    fn bwd(&self, _arg: &Tensor, _res: &Tensor, grad_res: &Tensor) -> Result<Option<Tensor>> {
        Ok(Some(grad_res.contiguous()?.apply_op1(Im2Col {
            kernel: self.kernel,
        })?))
    }
}

/// A stride-1, zero-padded ("same") k×k convolution with bias, torchvision-shaped:
/// `weight` `[C_out, C_in, k, k]`, `bias` `[C_out]`.
#[derive(Debug, Clone)]
pub struct SameConv2d {
    weight: Tensor,
    bias: Tensor,
    kernel: usize,
}

impl SameConv2d {
    /// Builds the layer's `weight` and `bias` under `vb`, He-initialised (fan-in, ReLU gain)
    /// with zero bias when the variables are new.
    pub fn new(c_in: usize, c_out: usize, kernel: usize, vb: VarBuilder) -> Result<Self> {
        if kernel.is_multiple_of(2) {
            bail!("SameConv2d: kernel size {kernel} must be odd")
        }
        let init = Init::Kaiming {
            dist: candle_nn::init::NormalOrUniform::Normal,
            fan: candle_nn::init::FanInOut::FanIn,
            non_linearity: candle_nn::init::NonLinearity::ReLU,
        };
        let weight = vb.get_with_hints((c_out, c_in, kernel, kernel), "weight", init)?;
        let bias = vb.get_with_hints(c_out, "bias", Init::Const(0.0))?;
        Ok(Self {
            weight,
            bias,
            kernel,
        })
    }

    /// The `[C_out, C_in, k, k]` weight.
    pub fn weight(&self) -> &Tensor {
        &self.weight
    }

    /// Output channels.
    pub fn out_channels(&self) -> usize {
        self.bias.dims1().unwrap_or(0)
    }
}

/// `x` `[B, C_in, H, W]` → `[B, C_out, H, W]` through im2col + gemm (CPU, f32).
pub fn conv2d_im2col(x: &Tensor, weight: &Tensor, bias: &Tensor) -> Result<Tensor> {
    let (b, c_in, h, w) = x.dims4()?;
    let (c_out, w_in, kh, kw) = weight.dims4()?;
    if w_in != c_in || kh != kw {
        bail!(
            "conv2d_im2col: weight {:?} does not fit input {:?}",
            weight.shape(),
            x.shape()
        )
    }
    let x = x.contiguous()?;
    let cols = if kh == 1 {
        x.reshape((b, c_in, h * w))?
    } else {
        x.apply_op1(Im2Col { kernel: kh })?
    };
    let w2 = weight.reshape((c_out, c_in * kh * kw))?;
    let y = w2.broadcast_matmul(&cols)?;
    y.broadcast_add(&bias.reshape((1, c_out, 1))?)?
        .reshape((b, c_out, h, w))
}

impl Module for SameConv2d {
    fn forward(&self, x: &Tensor) -> Result<Tensor> {
        if x.device().is_cpu() && x.dtype() == DType::F32 {
            conv2d_im2col(x, &self.weight, &self.bias)
        } else {
            let cfg = candle_nn::Conv2dConfig {
                padding: self.kernel / 2,
                ..Default::default()
            };
            let y = x.conv2d(
                &self.weight,
                cfg.padding,
                cfg.stride,
                cfg.dilation,
                cfg.groups,
            )?;
            y.broadcast_add(&self.bias.reshape((1, (), 1, 1))?)
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn shifted_range_clips_to_row() {
        assert_eq!(shifted_range(5, -1), (1, 5));
        assert_eq!(shifted_range(5, 1), (0, 4));
        assert_eq!(shifted_range(2, 3), (0, 0));
    }
}
