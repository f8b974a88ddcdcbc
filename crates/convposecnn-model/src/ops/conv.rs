//! Stride-1 "same" convolutions as one fused candle op: im2col + gemm + bias (+ ReLU).
//!
//! Candle's CPU conv2d backward goes through conv_transpose2d, which is slow, and every node of
//! an autograd graph costs a zero-fill and an add of its gradient. So a k×k convolution with bias
//! and optional ReLU is a single [`CustomOp3`], [`ConvOp`]:
//!
//! - forward: `y[b] = act(W · cols(x[b]) + bias)`, with `cols = im2col(x)` built band by band
//!   (so the column buffer stays small) and multiplied with the `gemm` crate;
//! - backward: `g = dY ⊙ [y > 0]` (ReLU) or `dY`; `dW = Σ_b g[b] · cols(x[b])ᵀ` (columns
//!   recomputed, not stored), `db = Σ g`, `dX = col2im(Wᵀ · g)`.
//!
//! A 3×3 convolution with at least [`WINOGRAD_MIN_CHANNELS`] input channels and
//! [`WINOGRAD_MIN_TILES`] output tiles of 4×4 goes through
//! Winograd F(4×4, 3×3) instead (the `winograd` module), forward and both gradients, unless
//! [`set_conv_algorithm`] asks for im2col.
//!
//! A 1×1 convolution needs no im2col at all. On a non-CPU device, or for non-f32 tensors, the
//! layer is [`conv2d_gemm`]: the same im2col + gemm written with candle tensor ops, so that its
//! backward is matrix products and copies rather than candle's direct conv_transpose2d kernel.

use crate::ops::Activation;
use candle_core::{
    CpuStorage, CustomOp2, CustomOp3, DType, Layout, Module, Result, Shape, Tensor, bail,
};
use candle_nn::{Init, VarBuilder};
use rayon::prelude::*;
use std::sync::atomic::{AtomicU8, Ordering};

use super::winograd;

/// The fewest input channels for which a 3×3 convolution uses Winograd: with fewer (conv1_1 has
/// 3), the products are too thin for the transforms to pay.
pub const WINOGRAD_MIN_CHANNELS: usize = 8;

/// The fewest 4×4 output tiles per image for which a 3×3 convolution uses Winograd: below it
/// the 36 products are too short to be efficient, and im2col's single long product is faster
/// (conv5_2 at a 640×480 input, 80 tiles: forward + backward 97 ms through im2col, 128 ms
/// through Winograd; conv4_2, 300 tiles: 410 ms and 274 ms; `benches/conv.rs`).
pub const WINOGRAD_MIN_TILES: usize = 128;

/// How the fused CPU op computes its 3×3 convolutions.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ConvAlgorithm {
    /// Winograd F(4×4, 3×3) for 3×3 kernels with at least [`WINOGRAD_MIN_CHANNELS`] input
    /// channels and [`WINOGRAD_MIN_TILES`] tiles, where it is the faster; im2col + gemm
    /// otherwise (the default).
    Auto,
    /// Winograd F(4×4, 3×3) for every 3×3 kernel, im2col + gemm for other kernels.
    Winograd,
    /// im2col + gemm for every kernel: the direct sum, with the smallest rounding error.
    Im2col,
}

static CONV_ALGORITHM: AtomicU8 = AtomicU8::new(ConvAlgorithm::Auto as u8);

/// Sets the algorithm of every fused convolution built from now on, in this process.
pub fn set_conv_algorithm(algorithm: ConvAlgorithm) {
    CONV_ALGORITHM.store(algorithm as u8, Ordering::Relaxed);
}

/// The algorithm [`set_conv_algorithm`] last set ([`ConvAlgorithm::Auto`] unless changed).
pub fn conv_algorithm() -> ConvAlgorithm {
    [
        ConvAlgorithm::Auto,
        ConvAlgorithm::Winograd,
        ConvAlgorithm::Im2col,
    ]
    .into_iter()
    .find(|a| *a as u8 == CONV_ALGORITHM.load(Ordering::Relaxed))
    .unwrap_or(ConvAlgorithm::Auto)
}

impl std::str::FromStr for ConvAlgorithm {
    type Err = String;

    fn from_str(s: &str) -> std::result::Result<Self, String> {
        match s {
            "auto" => Ok(Self::Auto),
            "winograd" => Ok(Self::Winograd),
            "im2col" => Ok(Self::Im2col),
            other => Err(format!(
                "unknown convolution algorithm `{other}` (expected auto, winograd or im2col)"
            )),
        }
    }
}

impl std::fmt::Display for ConvAlgorithm {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Self::Auto => "auto",
            Self::Winograd => "winograd",
            Self::Im2col => "im2col",
        })
    }
}

impl ConvAlgorithm {
    /// Whether a `kernel`×`kernel` convolution of `c_in` channels on `height × width` images
    /// goes through Winograd.
    fn winograd(self, kernel: usize, c_in: usize, height: usize, width: usize) -> bool {
        let pays = c_in >= WINOGRAD_MIN_CHANNELS
            && height.div_ceil(4) * width.div_ceil(4) >= WINOGRAD_MIN_TILES;
        kernel == 3
            && match self {
                ConvAlgorithm::Auto => pays,
                ConvAlgorithm::Winograd => true,
                ConvAlgorithm::Im2col => false,
            }
    }
}

/// Upper bound on the floats of one im2col band (16 MiB), so full-resolution layers do not need
/// a column buffer of the whole image.
const BAND_FLOATS: usize = 4 << 20;

/// A read-only matrix view inside a slice: element (r, c) is `data[r·row_stride + c·col_stride]`.
#[derive(Debug, Clone, Copy)]
struct MatRef<'a> {
    data: &'a [f32],
    rows: usize,
    cols: usize,
    row_stride: usize,
    col_stride: usize,
}

impl<'a> MatRef<'a> {
    /// A row-major `rows × cols` matrix whose rows are `row_stride` apart.
    fn row_major(data: &'a [f32], rows: usize, cols: usize, row_stride: usize) -> Self {
        Self {
            data,
            rows,
            cols,
            row_stride,
            col_stride: 1,
        }
    }

    fn t(self) -> Self {
        Self {
            rows: self.cols,
            cols: self.rows,
            row_stride: self.col_stride,
            col_stride: self.row_stride,
            ..self
        }
    }

    /// Whether every element lies inside `data`.
    fn in_bounds(&self) -> bool {
        self.rows == 0
            || self.cols == 0
            || (self.rows - 1) * self.row_stride + (self.cols - 1) * self.col_stride
                < self.data.len()
    }
}

/// `dst = a · b` (or `dst += a · b` when `accumulate`), `dst` row-major with rows `dst_stride`
/// apart; multithreaded by the `gemm` crate on rayon's pool.
fn gemm_into(
    dst: &mut [f32],
    dst_stride: usize,
    a: MatRef,
    b: MatRef,
    accumulate: bool,
) -> Result<()> {
    let (m, k, n) = (a.rows, a.cols, b.cols);
    let dst_fits = m == 0 || n == 0 || (m - 1) * dst_stride + n <= dst.len();
    if b.rows != k || !a.in_bounds() || !b.in_bounds() || !dst_fits || (m > 1 && n > dst_stride) {
        bail!(
            "gemm_into: shapes {m}×{k} · {}×{n} do not fit their buffers",
            b.rows
        )
    }
    if m == 0 || n == 0 {
        return Ok(());
    }
    if k == 0 {
        if !accumulate {
            for row in dst.chunks_mut(dst_stride).take(m) {
                row[..n].fill(0.0);
            }
        }
        return Ok(());
    }
    // SAFETY: the checks above prove that every element gemm reads from `a` and `b` and every
    // element it writes in `dst` (m rows `dst_stride` apart, n columns) lies inside the slices,
    // and `dst` is borrowed mutably, so it does not alias `a` or `b`.
    unsafe {
        gemm::gemm(
            m,
            n,
            k,
            dst.as_mut_ptr(),
            1,
            dst_stride as isize,
            accumulate,
            a.data.as_ptr(),
            a.col_stride as isize,
            a.row_stride as isize,
            b.data.as_ptr(),
            b.col_stride as isize,
            b.row_stride as isize,
            1.0,
            1.0,
            false,
            false,
            false,
            gemm::Parallelism::Rayon(0),
        );
    }
    Ok(())
}

/// The contiguous f32 data of a CPU tensor argument.
pub(crate) fn contiguous_f32<'a>(
    storage: &'a CpuStorage,
    layout: &Layout,
    op: &str,
) -> Result<&'a [f32]> {
    let CpuStorage::F32(data) = storage else {
        bail!("{op}: only f32 storage is supported")
    };
    match layout.contiguous_offsets() {
        Some((start, end)) => Ok(&data[start..end]),
        None => bail!("{op}: the input must be contiguous"),
    }
}

/// The valid destination range `[lo, hi)` of a row of `len` when shifted by `shift`.
fn shifted_range(len: usize, shift: isize) -> (usize, usize) {
    let lo = (-shift).clamp(0, len as isize) as usize;
    let hi = (len as isize - shift).clamp(0, len as isize) as usize;
    (lo, hi.max(lo))
}

/// Geometry of one image and kernel.
#[derive(Debug, Clone, Copy)]
struct Geometry {
    kernel: usize,
    height: usize,
    width: usize,
}

impl Geometry {
    fn pixels(&self) -> usize {
        self.height * self.width
    }

    /// Output rows per im2col band for `channels` input channels.
    fn band_rows(&self, channels: usize) -> usize {
        let per_row = channels * self.kernel * self.kernel * self.width;
        (BAND_FLOATS / per_row.max(1)).clamp(1, self.height.max(1))
    }

    /// Iterates `(y0, y1)` bands of output rows.
    fn bands(&self, channels: usize) -> impl Iterator<Item = (usize, usize)> {
        let step = self.band_rows(channels);
        let h = self.height;
        (0..h).step_by(step).map(move |y0| (y0, (y0 + step).min(h)))
    }
}

/// Fills one channel's `k·k` column rows for output rows `y0..y1` from its `h×w` plane.
///
/// Row `ky·k + kx` of the channel's block holds `plane[y + ky − p, x + kx − p]` (0 outside).
fn im2col_band(plane: &[f32], cols: &mut [f32], g: Geometry, y0: usize, y1: usize) {
    let (k, h, w) = (g.kernel, g.height, g.width);
    let pad = (k / 2) as isize;
    let n = (y1 - y0) * w;
    for ky in 0..k {
        for kx in 0..k {
            let rows = &mut cols[(ky * k + kx) * n..][..n];
            let dx = kx as isize - pad;
            let (x_lo, x_hi) = shifted_range(w, dx);
            for (y, dst) in (y0..y1).zip(rows.chunks_mut(w)) {
                let sy = y as isize + ky as isize - pad;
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

/// Adds one channel's `k·k` column rows for output rows `y0..y1` onto its `h×w` plane.
fn col2im_band(cols: &[f32], plane: &mut [f32], g: Geometry, y0: usize, y1: usize) {
    let (k, h, w) = (g.kernel, g.height, g.width);
    let pad = (k / 2) as isize;
    let n = (y1 - y0) * w;
    for ky in 0..k {
        for kx in 0..k {
            let rows = &cols[(ky * k + kx) * n..][..n];
            let dx = kx as isize - pad;
            let (x_lo, x_hi) = shifted_range(w, dx);
            if x_lo == x_hi {
                continue;
            }
            for (y, src) in (y0..y1).zip(rows.chunks(w)) {
                let sy = y as isize + ky as isize - pad;
                if sy < 0 || sy >= h as isize {
                    continue;
                }
                let s_lo = (x_lo as isize + dx) as usize;
                let dst = &mut plane[sy as usize * w + s_lo..][..x_hi - x_lo];
                for (d, s) in dst.iter_mut().zip(&src[x_lo..x_hi]) {
                    *d += s;
                }
            }
        }
    }
}

/// im2col of all channels of one image for rows `y0..y1`, parallel over channels.
fn im2col_image(image: &[f32], cols: &mut [f32], g: Geometry, y0: usize, y1: usize) {
    let block = g.kernel * g.kernel * (y1 - y0) * g.width;
    cols.par_chunks_mut(block)
        .zip(image.par_chunks(g.pixels()))
        .for_each(|(cols, plane)| im2col_band(plane, cols, g, y0, y1));
}

/// The fused convolution: arguments `x` `[B, C_in, H, W]`, `w` `[C_out, C_in, k, k]`,
/// `b` `[C_out]`, all contiguous f32; result `[B, C_out, H, W]`.
#[derive(Debug, Clone, Copy)]
pub struct ConvOp {
    /// The (odd) kernel size k; padding is `k / 2`.
    pub kernel: usize,
    /// What follows the convolution and its bias.
    pub activation: Activation,
    /// im2col or Winograd (for 3×3 kernels).
    pub algorithm: ConvAlgorithm,
}

fn conv_dims(x: &Layout, w: &Layout, kernel: usize, op: &str) -> Result<(usize, usize, usize)> {
    let (_, c_in, _, _) = x.shape().dims4()?;
    let (c_out, w_in, kh, kw) = w.shape().dims4()?;
    if w_in != c_in || kh != kernel || kw != kernel {
        bail!(
            "{op}: weight {:?} does not fit input {:?} and kernel {kernel}",
            w.shape(),
            x.shape()
        )
    }
    Ok((c_in, c_out, c_in * kernel * kernel))
}

impl CustomOp3 for ConvOp {
    fn name(&self) -> &'static str {
        "same-conv2d"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
        s3: &CpuStorage,
        l3: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let (batch, _, height, width) = l1.shape().dims4()?;
        let (c_in, c_out, k_len) = conv_dims(l1, l2, self.kernel, self.name())?;
        let x = contiguous_f32(s1, l1, self.name())?;
        let weight = contiguous_f32(s2, l2, self.name())?;
        let bias = contiguous_f32(s3, l3, self.name())?;
        if bias.len() != c_out {
            bail!("{}: bias {:?} is not [{c_out}]", self.name(), l3.shape())
        }
        let shape = Shape::from((batch, c_out, height, width));
        if self.algorithm.winograd(self.kernel, c_in, height, width) {
            let dims = winograd::Dims::new(batch, c_in, c_out, height, width);
            let y = winograd::forward(x, weight, bias, self.activation.is_relu(), dims)?;
            return Ok((CpuStorage::F32(y), shape));
        }
        let g = Geometry {
            kernel: self.kernel,
            height,
            width,
        };
        let n = g.pixels();
        let w_mat = MatRef::row_major(weight, c_out, k_len, k_len);
        let mut y = vec![0f32; batch * c_out * n];
        let mut cols = Vec::new();
        for (image, out) in x.chunks(c_in * n).zip(y.chunks_mut(c_out * n)) {
            if self.kernel == 1 {
                gemm_into(out, n, w_mat, MatRef::row_major(image, c_in, n, n), false)?;
            } else {
                for (y0, y1) in g.bands(c_in) {
                    let band = (y1 - y0) * width;
                    cols.resize(k_len * band, 0.0);
                    im2col_image(image, &mut cols, g, y0, y1);
                    let cols_mat = MatRef::row_major(&cols, k_len, band, band);
                    gemm_into(&mut out[y0 * width..], n, w_mat, cols_mat, false)?;
                }
            }
            let relu = self.activation.is_relu();
            out.par_chunks_mut(n).zip(bias).for_each(|(row, &b)| {
                if relu {
                    row.iter_mut().for_each(|v| *v = (*v + b).max(0.0));
                } else {
                    row.iter_mut().for_each(|v| *v += b);
                }
            });
        }
        Ok((
            CpuStorage::F32(y),
            Shape::from((batch, c_out, height, width)),
        ))
    }

    fn bwd(
        &self,
        x: &Tensor,
        weight: &Tensor,
        _bias: &Tensor,
        res: &Tensor,
        grad_res: &Tensor,
    ) -> Result<(Option<Tensor>, Option<Tensor>, Option<Tensor>)> {
        let grad = activation_grad(grad_res, res, self.activation)?;
        let db = bias_grad(&grad)?;
        // Output channels whose gradient is zero everywhere add nothing to dx or dw (the
        // quaternion score's channels of classes absent from the batch): they are left out.
        let Some(active) = active_channels(&grad)? else {
            let (dx, dw) = self.grads(x, weight, &grad)?;
            return Ok((dx, Some(dw), Some(db)));
        };
        if active.is_empty() {
            let dx = x.track_op().then(|| x.zeros_like()).transpose()?;
            return Ok((dx, Some(weight.zeros_like()?), Some(db)));
        }
        let count = active.len();
        let index = Tensor::from_vec(active, count, grad.device())?;
        let (dx, dw_active) = self.grads(
            x,
            &weight.index_select(&index, 0)?,
            &grad.index_select(&index, 1)?,
        )?;
        let dw = weight.zeros_like()?.index_add(&index, &dw_active, 0)?;
        Ok((dx, Some(dw), Some(db)))
    }
}

impl ConvOp {
    /// dx (when x takes part in the graph) and dw from the gradient before the activation.
    fn grads(
        &self,
        x: &Tensor,
        weight: &Tensor,
        grad: &Tensor,
    ) -> Result<(Option<Tensor>, Tensor)> {
        let kernel = self.kernel;
        let (_, c_in, height, width) = x.dims4()?;
        if self.algorithm.winograd(kernel, c_in, height, width) {
            let with_dx = x.track_op();
            let x = x.contiguous()?;
            let both =
                grad.apply_op3_no_bwd(&x, &weight.contiguous()?, &WinogradGrads { with_dx })?;
            let dx_len = if with_dx { x.elem_count() } else { 0 };
            let dw = both
                .narrow(0, dx_len, weight.elem_count())?
                .reshape(weight.shape())?;
            let dx = if with_dx {
                Some(both.narrow(0, 0, dx_len)?.reshape(x.shape())?)
            } else {
                None
            };
            return Ok((dx, dw));
        }
        let dx = if x.track_op() {
            Some(grad.apply_op2_no_bwd(weight, &ConvInputGrad { kernel })?)
        } else {
            None
        };
        let dw = x.apply_op2_no_bwd(grad, &ConvWeightGrad { kernel })?;
        Ok((dx, dw))
    }
}

/// The output channels of `grad` `[B, C, H, W]` (contiguous f32 on the CPU) that are not zero
/// everywhere, or `None` when at least three quarters are (then leaving the others out does not
/// pay for the copies).
fn active_channels(grad: &Tensor) -> Result<Option<Vec<u32>>> {
    let (batch, channels, height, width) = grad.dims4()?;
    let (storage, layout) = grad.storage_and_layout();
    let candle_core::Storage::Cpu(cpu) = &*storage else {
        return Ok(None);
    };
    let data = contiguous_f32(cpu, layout, "active-channels")?;
    let plane = height * width;
    let mut active = vec![false; channels];
    for image in data.chunks(channels * plane.max(1)).take(batch) {
        let nonzero: Vec<bool> = image
            .par_chunks(plane.max(1))
            .map(|p| p.iter().any(|v| *v != 0.0))
            .collect();
        for (a, n) in active.iter_mut().zip(nonzero) {
            *a |= n;
        }
    }
    let active: Vec<u32> = (0..channels as u32)
        .filter(|&c| active[c as usize])
        .collect();
    Ok((4 * active.len() < 3 * channels).then_some(active))
}

/// The gradient before the `activation` whose output was `res`, contiguous.
pub(crate) fn activation_grad(
    grad_res: &Tensor,
    res: &Tensor,
    activation: Activation,
) -> Result<Tensor> {
    match activation {
        Activation::Relu => grad_res.apply_op2_no_bwd(res, &ReluGrad),
        Activation::Linear => grad_res.contiguous(),
    }
}

/// The `[C]` gradient of a per-channel bias from the `[B, C, H, W]` output gradient.
pub(crate) fn bias_grad(grad: &Tensor) -> Result<Tensor> {
    let (b, c, h, w) = grad.dims4()?;
    grad.reshape((b, c, h * w))?.sum(2)?.sum(0)
}

/// `dY ⊙ [y > 0]`: arguments dY and y, same shape.
struct ReluGrad;

impl CustomOp2 for ReluGrad {
    fn name(&self) -> &'static str {
        "relu-grad"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        if l1.shape() != l2.shape() {
            bail!("relu-grad: shapes {:?} and {:?}", l1.shape(), l2.shape())
        }
        let grad = contiguous_f32(s1, l1, self.name())?;
        let y = contiguous_f32(s2, l2, self.name())?;
        let mut out = vec![0f32; grad.len()];
        out.par_chunks_mut(1 << 14)
            .zip(grad.par_chunks(1 << 14).zip(y.par_chunks(1 << 14)))
            .for_each(|(o, (g, y))| {
                for ((o, g), y) in o.iter_mut().zip(g).zip(y) {
                    *o = if *y > 0.0 { *g } else { 0.0 };
                }
            });
        Ok((CpuStorage::F32(out), l1.shape().clone()))
    }
}

/// `dX = col2im(Wᵀ · g)`: arguments g `[B, C_out, H, W]` and w `[C_out, C_in, k, k]`.
struct ConvInputGrad {
    kernel: usize,
}

impl CustomOp2 for ConvInputGrad {
    fn name(&self) -> &'static str {
        "same-conv2d-input-grad"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let (batch, c_out, height, width) = l1.shape().dims4()?;
        let (c_out_w, c_in, _, _) = l2.shape().dims4()?;
        if c_out_w != c_out {
            bail!("{}: {:?} vs {:?}", self.name(), l1.shape(), l2.shape())
        }
        let k_len = c_in * self.kernel * self.kernel;
        let grad = contiguous_f32(s1, l1, self.name())?;
        let weight = contiguous_f32(s2, l2, self.name())?;
        let g = Geometry {
            kernel: self.kernel,
            height,
            width,
        };
        let n = g.pixels();
        let w_t = MatRef::row_major(weight, c_out, k_len, k_len).t();
        let mut dx = vec![0f32; batch * c_in * n];
        let mut cols = Vec::new();
        for (grad, dx) in grad.chunks(c_out * n).zip(dx.chunks_mut(c_in * n)) {
            if self.kernel == 1 {
                gemm_into(dx, n, w_t, MatRef::row_major(grad, c_out, n, n), false)?;
                continue;
            }
            for (y0, y1) in g.bands(c_in) {
                let band = (y1 - y0) * width;
                cols.resize(k_len * band, 0.0);
                let g_band = MatRef::row_major(&grad[y0 * width..], c_out, band, n);
                gemm_into(&mut cols, band, w_t, g_band, false)?;
                let block = self.kernel * self.kernel * band;
                dx.par_chunks_mut(n)
                    .zip(cols.par_chunks(block))
                    .for_each(|(plane, cols)| col2im_band(cols, plane, g, y0, y1));
            }
        }
        Ok((
            CpuStorage::F32(dx),
            Shape::from((batch, c_in, height, width)),
        ))
    }
}

/// `dW = Σ_b g[b] · cols(x[b])ᵀ`: arguments x `[B, C_in, H, W]` and g `[B, C_out, H, W]`.
struct ConvWeightGrad {
    kernel: usize,
}

impl CustomOp2 for ConvWeightGrad {
    fn name(&self) -> &'static str {
        "same-conv2d-weight-grad"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let (batch, c_in, height, width) = l1.shape().dims4()?;
        let (batch_g, c_out, height_g, width_g) = l2.shape().dims4()?;
        if (batch, height, width) != (batch_g, height_g, width_g) {
            bail!("{}: {:?} vs {:?}", self.name(), l1.shape(), l2.shape())
        }
        let k_len = c_in * self.kernel * self.kernel;
        let x = contiguous_f32(s1, l1, self.name())?;
        let grad = contiguous_f32(s2, l2, self.name())?;
        let g = Geometry {
            kernel: self.kernel,
            height,
            width,
        };
        let n = g.pixels();
        let mut dw = vec![0f32; c_out * k_len];
        let mut cols = Vec::new();
        let mut first = true;
        for (image, grad) in x.chunks(c_in * n).zip(grad.chunks(c_out * n)) {
            if self.kernel == 1 {
                let cols_t = MatRef::row_major(image, c_in, n, n).t();
                let g_mat = MatRef::row_major(grad, c_out, n, n);
                gemm_into(&mut dw, k_len, g_mat, cols_t, !first)?;
                first = false;
                continue;
            }
            for (y0, y1) in g.bands(c_in) {
                let band = (y1 - y0) * width;
                cols.resize(k_len * band, 0.0);
                im2col_image(image, &mut cols, g, y0, y1);
                let cols_t = MatRef::row_major(&cols, k_len, band, band).t();
                let g_band = MatRef::row_major(&grad[y0 * width..], c_out, band, n);
                gemm_into(&mut dw, k_len, g_band, cols_t, !first)?;
                first = false;
            }
        }
        Ok((
            CpuStorage::F32(dw),
            Shape::from((c_out, c_in, self.kernel, self.kernel)),
        ))
    }
}

/// Both gradients of a 3×3 convolution through Winograd: arguments g `[B, C_out, H, W]`, x
/// `[B, C_in, H, W]` and w `[C_out, C_in, 3, 3]`; result one vector, dx (when `with_dx`) then dw.
struct WinogradGrads {
    with_dx: bool,
}

impl CustomOp3 for WinogradGrads {
    fn name(&self) -> &'static str {
        "same-conv2d-winograd-grads"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
        s3: &CpuStorage,
        l3: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let (batch, c_out, height, width) = l1.shape().dims4()?;
        let (c_in, c_out_w, _) = conv_dims(l2, l3, 3, self.name())?;
        if c_out_w != c_out || l2.shape().dims4()?.0 != batch {
            bail!("{}: {:?} vs {:?}", self.name(), l1.shape(), l2.shape())
        }
        let grad = contiguous_f32(s1, l1, self.name())?;
        let x = contiguous_f32(s2, l2, self.name())?;
        let weight = contiguous_f32(s3, l3, self.name())?;
        let dims = winograd::Dims::new(batch, c_in, c_out, height, width);
        let out = winograd::gradients(grad, x, weight, dims, self.with_dx)?;
        let len = out.len();
        Ok((CpuStorage::F32(out), Shape::from(len)))
    }
}

/// A stride-1, zero-padded ("same") k×k convolution with bias, torchvision-shaped:
/// `weight` `[C_out, C_in, k, k]`, `bias` `[C_out]`.
#[derive(Debug, Clone)]
pub struct SameConv2d {
    weight: Tensor,
    bias: Tensor,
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
        Ok(Self { weight, bias })
    }

    /// The `[C_out, C_in, k, k]` weight.
    pub fn weight(&self) -> &Tensor {
        &self.weight
    }

    /// Output channels.
    pub fn out_channels(&self) -> usize {
        self.bias.dims1().unwrap_or(0)
    }

    /// The `[C_out]` bias.
    pub fn bias(&self) -> &Tensor {
        &self.bias
    }

    /// Kernel size k of the k×k convolution.
    pub fn kernel(&self) -> usize {
        self.weight.dims().last().copied().unwrap_or(1)
    }

    /// The convolution without its bias (the bias gets no gradient from this output).
    pub fn forward_without_bias(&self, x: &Tensor) -> Result<Tensor> {
        let zero = self.bias.zeros_like()?;
        if x.device().is_cpu() && x.dtype() == DType::F32 {
            return conv2d_fused(x, &self.weight, &zero, Activation::Linear);
        }
        conv2d_gemm(x, &self.weight, &zero)
    }

    /// The convolution followed by `activation`, fused into one op on the CPU.
    pub fn forward_act(&self, x: &Tensor, activation: Activation) -> Result<Tensor> {
        if x.device().is_cpu() && x.dtype() == DType::F32 {
            return conv2d_fused(x, &self.weight, &self.bias, activation);
        }
        let y = conv2d_gemm(x, &self.weight, &self.bias)?;
        match activation {
            Activation::Relu => y.relu(),
            Activation::Linear => Ok(y),
        }
    }
}

/// `x` `[B, C_in, H, W]` → `[B, C_out, H, W]`, a stride-1 "same" convolution with bias, as one
/// matrix product of candle tensor ops, on any device and for any float type.
///
/// The columns `[C_in·k·k, B·H·W]` are the k² shifted views of the zero-padded input stacked
/// channel-major, so row `c·k² + dy·k + dx` meets weight `[c, dy, dx]`; the weight
/// `[C_out, C_in·k·k]` times the columns is the output. Autograd then runs two matrix products
/// and k² slice gradients.
pub fn conv2d_gemm(x: &Tensor, weight: &Tensor, bias: &Tensor) -> Result<Tensor> {
    let (b, c_in, h, w) = x.dims4()?;
    let (c_out, c_w, kh, kw) = weight.dims4()?;
    if kh != kw || kh.is_multiple_of(2) || c_w != c_in {
        bail!(
            "conv2d_gemm: weight {:?} does not fit input {:?} (odd square kernel expected)",
            weight.shape(),
            x.shape()
        )
    }
    let k = kh;
    let channel_major = x.transpose(0, 1)?;
    let cols = if k == 1 {
        channel_major.contiguous()?.reshape((c_in, b * h * w))?
    } else {
        let pad = k / 2;
        let padded = channel_major
            .pad_with_zeros(2, pad, pad)?
            .pad_with_zeros(3, pad, pad)?;
        let mut shifted = Vec::with_capacity(k * k);
        for dy in 0..k {
            for dx in 0..k {
                shifted.push(padded.narrow(2, dy, h)?.narrow(3, dx, w)?);
            }
        }
        Tensor::stack(&shifted, 1)?.reshape((c_in * k * k, b * h * w))?
    };
    weight
        .reshape((c_out, c_in * k * k))?
        .matmul(&cols)?
        .broadcast_add(&bias.reshape((c_out, 1))?)?
        .reshape((c_out, b, h, w))?
        .transpose(0, 1)?
        .contiguous()
}

/// `x` `[B, C_in, H, W]` → `act([B, C_out, H, W])` through the fused [`ConvOp`] (CPU, f32), with
/// the algorithm of [`conv_algorithm`].
pub fn conv2d_fused(
    x: &Tensor,
    weight: &Tensor,
    bias: &Tensor,
    activation: Activation,
) -> Result<Tensor> {
    conv2d_fused_with(x, weight, bias, activation, conv_algorithm())
}

/// [`conv2d_fused`] with an explicit algorithm.
pub fn conv2d_fused_with(
    x: &Tensor,
    weight: &Tensor,
    bias: &Tensor,
    activation: Activation,
    algorithm: ConvAlgorithm,
) -> Result<Tensor> {
    let (_, _, kh, kw) = weight.dims4()?;
    if kh != kw || kh.is_multiple_of(2) {
        bail!(
            "conv2d_fused: weight {:?} is not odd and square",
            weight.shape()
        )
    }
    x.contiguous()?.apply_op3(
        &weight.contiguous()?,
        &bias.contiguous()?,
        ConvOp {
            kernel: kh,
            activation,
            algorithm,
        },
    )
}

/// `x` `[B, C_in, H, W]` → `[B, C_out, H, W]` through im2col + gemm (CPU, f32), no activation.
pub fn conv2d_im2col(x: &Tensor, weight: &Tensor, bias: &Tensor) -> Result<Tensor> {
    conv2d_fused_with(x, weight, bias, Activation::Linear, ConvAlgorithm::Im2col)
}

/// `x` `[B, C_in, H, W]` → `[B, C_out, H, W]` through Winograd F(4×4, 3×3) for 3×3 kernels,
/// im2col otherwise; CPU, f32, no activation.
pub fn conv2d_winograd(x: &Tensor, weight: &Tensor, bias: &Tensor) -> Result<Tensor> {
    conv2d_fused_with(x, weight, bias, Activation::Linear, ConvAlgorithm::Winograd)
}

impl Module for SameConv2d {
    fn forward(&self, x: &Tensor) -> Result<Tensor> {
        self.forward_act(x, Activation::Linear)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn auto_uses_winograd_where_it_pays() {
        let auto = ConvAlgorithm::Auto;
        // 16 × 8 = 128 tiles of 4×4.
        assert!(auto.winograd(3, WINOGRAD_MIN_CHANNELS, 64, 32));
        assert!(!auto.winograd(3, WINOGRAD_MIN_CHANNELS - 1, 64, 32));
        assert!(!auto.winograd(3, WINOGRAD_MIN_CHANNELS, 60, 32));
        assert!(!auto.winograd(1, 64, 480, 640));
        assert!(ConvAlgorithm::Winograd.winograd(3, 1, 1, 1));
        assert!(!ConvAlgorithm::Im2col.winograd(3, 64, 480, 640));
        for a in [
            ConvAlgorithm::Auto,
            ConvAlgorithm::Winograd,
            ConvAlgorithm::Im2col,
        ] {
            assert_eq!(a.to_string().parse::<ConvAlgorithm>(), Ok(a));
        }
        assert!("fft".parse::<ConvAlgorithm>().unwrap_err().contains("fft"));
    }

    #[test]
    fn shifted_range_clips_to_row() {
        assert_eq!(shifted_range(5, -1), (1, 5));
        assert_eq!(shifted_range(5, 1), (0, 4));
        assert_eq!(shifted_range(2, 3), (0, 0));
    }

    #[test]
    fn bands_cover_every_row_once() {
        let g = Geometry {
            kernel: 3,
            height: 37,
            width: 4096,
        };
        let bands: Vec<_> = g.bands(64).collect();
        assert!(bands.len() > 1, "{bands:?}");
        assert_eq!(bands[0].0, 0);
        assert_eq!(bands[bands.len() - 1].1, 37);
        assert!(bands.windows(2).all(|p| p[0].1 == p[1].0));
    }
}
