//! The last layer of the vertex and quaternion heads at each pixel's own class only.
//!
//! The training losses read, at every pixel, only the channels of that pixel's ground-truth class
//! (`loss::gather_class_channels`): 3 of the vertex head's 3·C and 4 of the quaternion head's 4·C
//! (66 and 88 for YCB-Video). These ops compute just those channels, fused with the layer that
//! makes them: the vertex head's ×8 upsampling plus bias, and the quaternion head's 3×3 score
//! convolution. Each pixel's value is what gathering the dense output gives; the dense
//! `[B, k·C, H, W]` tensor, and its gradient, are never formed. Inference still runs the dense
//! heads: without a label map every class's channels are needed.

use crate::ops::conv::contiguous_f32;
use crate::ops::upsample::bilinear_taps;
use candle_core::{
    CpuStorage, CustomOp1, CustomOp2, CustomOp3, DType, Layout, Result, Shape, Tensor, bail,
};
use rayon::prelude::*;
use std::sync::Arc;

/// A `[B, H, W]` label map on the CPU, as the ops read it.
#[derive(Debug, Clone)]
pub(crate) struct LabelMap {
    /// Class ids, image-major then row-major.
    pub(crate) ids: Arc<[u32]>,
    pub(crate) dims: (usize, usize, usize),
}

impl LabelMap {
    /// Checks that the map fits a `[B, k·classes, H, W]` dense prediction at resolution
    /// `(height, width)` and that every id is below `classes`.
    fn check(&self, b: usize, height: usize, width: usize, classes: usize, op: &str) -> Result<()> {
        if self.dims != (b, height, width) {
            bail!(
                "{op}: label map {:?} does not fit [{b}, {height}, {width}]",
                self.dims
            )
        }
        if let Some(bad) = self.ids.iter().find(|&&l| l as usize >= classes) {
            bail!("{op}: label {bad} is not below the {classes} classes")
        }
        Ok(())
    }
}

/// `Σ a·b` with 16 independent partial sums, so that the compiler vectorises it.
fn dot(a: &[f32], b: &[f32]) -> f32 {
    let mut acc = [0f32; 16];
    let (ca, cb) = (a.chunks_exact(16), b.chunks_exact(16));
    let tail: f32 = ca
        .remainder()
        .iter()
        .zip(cb.remainder())
        .map(|(x, y)| x * y)
        .sum();
    for (x, y) in ca.zip(cb) {
        for l in 0..16 {
            acc[l] += x[l] * y[l];
        }
    }
    acc.iter().sum::<f32>() + tail
}

/// `dst += s·src`.
fn axpy(dst: &mut [f32], s: f32, src: &[f32]) {
    for (d, v) in dst.iter_mut().zip(src) {
        *d += s * v;
    }
}

/// ×`factor` bilinear upsampling (PoseCNN's transposed convolution, `upsample`), plus bias, of
/// only the `k` channels of each output pixel's class: `scores` `[B, k·C, h, w]`, `bias` `[k·C]`
/// → `[B, k, h·s, w·s]`. Each value is computed in the same order as `upsample` then `bias_act`,
/// so it equals the gathered dense output bit for bit.
pub(crate) struct OwnClassUpsample {
    pub(crate) factor: usize,
    pub(crate) k: usize,
    pub(crate) label: LabelMap,
}

impl CustomOp2 for OwnClassUpsample {
    fn name(&self) -> &'static str {
        "own-class-upsample"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let (b, kc, h, w) = l1.shape().dims4()?;
        let scores = contiguous_f32(s1, l1, self.name())?;
        let bias = contiguous_f32(s2, l2, self.name())?;
        let (k, s) = (self.k, self.factor);
        if k == 0 || !kc.is_multiple_of(k) || bias.len() != kc {
            bail!(
                "{}: scores {:?}, bias {:?}, k = {k}",
                self.name(),
                l1.shape(),
                l2.shape()
            )
        }
        let (big_h, big_w) = (h * s, w * s);
        self.label.check(b, big_h, big_w, kc / k, self.name())?;
        let (row_taps, col_taps) = (bilinear_taps(h, s), bilinear_taps(w, s));
        let n = big_h * big_w;
        let mut out = vec![0f32; b * k * n];
        out.par_chunks_mut(n).enumerate().for_each(|(plane, out)| {
            let (image, j) = (plane / k, plane % k);
            let labels = &self.label.ids[image * n..][..n];
            let scores = &scores[image * kc * h * w..][..kc * h * w];
            for (y, rt) in row_taps.iter().enumerate() {
                for (x, ct) in col_taps.iter().enumerate() {
                    let ch = k * labels[y * big_w + x] as usize + j;
                    let src = &scores[ch * h * w..][..h * w];
                    let wide =
                        |r: usize| ct[0].1 * src[r * w + ct[0].0] + ct[1].1 * src[r * w + ct[1].0];
                    out[y * big_w + x] =
                        rt[0].1 * wide(rt[0].0) + rt[1].1 * wide(rt[1].0) + bias[ch];
                }
            }
        });
        Ok((CpuStorage::F32(out), Shape::from((b, k, big_h, big_w))))
    }

    fn bwd(
        &self,
        scores: &Tensor,
        _bias: &Tensor,
        _res: &Tensor,
        grad_res: &Tensor,
    ) -> Result<(Option<Tensor>, Option<Tensor>)> {
        let (_, kc, h, w) = scores.dims4()?;
        let adjoint = OwnClassUpsampleAdjoint {
            factor: self.factor,
            k: self.k,
            label: self.label.clone(),
            channels: kc,
            height: h,
            width: w,
        };
        let both = grad_res.contiguous()?.apply_op1_no_bwd(&adjoint)?;
        let d_scores = both
            .narrow(0, 0, scores.elem_count())?
            .reshape(scores.shape())?;
        let d_bias = both.narrow(0, scores.elem_count(), kc)?;
        Ok((Some(d_scores), Some(d_bias)))
    }
}

/// The adjoint of [`OwnClassUpsample`]: the `[B, k, H, W]` gradient → the scores' `[B, k·C, h, w]`
/// gradient followed by the bias's `[k·C]`, flat.
struct OwnClassUpsampleAdjoint {
    factor: usize,
    k: usize,
    label: LabelMap,
    channels: usize,
    height: usize,
    width: usize,
}

impl CustomOp1 for OwnClassUpsampleAdjoint {
    fn name(&self) -> &'static str {
        "own-class-upsample-adjoint"
    }

    fn cpu_fwd(&self, storage: &CpuStorage, layout: &Layout) -> Result<(CpuStorage, Shape)> {
        let (b, k, big_h, big_w) = layout.shape().dims4()?;
        let (kc, h, w, s) = (self.channels, self.height, self.width, self.factor);
        if k != self.k || (big_h, big_w) != (h * s, w * s) {
            bail!(
                "{}: gradient {:?} does not fit",
                self.name(),
                layout.shape()
            )
        }
        self.label.check(b, big_h, big_w, kc / k, self.name())?;
        let grad = contiguous_f32(storage, layout, self.name())?;
        let (row_taps, col_taps) = (bilinear_taps(h, s), bilinear_taps(w, s));
        let n = big_h * big_w;
        let mut out = vec![0f32; b * kc * h * w + kc];
        let (d_scores, d_bias) = out.split_at_mut(b * kc * h * w);
        let biases: Vec<Vec<f32>> = d_scores
            .par_chunks_mut(kc * h * w)
            .enumerate()
            .map(|(image, ds)| {
                let labels = &self.label.ids[image * n..][..n];
                let mut db = vec![0f32; kc];
                for j in 0..k {
                    let g = &grad[(image * k + j) * n..][..n];
                    for (y, rt) in row_taps.iter().enumerate() {
                        for (x, ct) in col_taps.iter().enumerate() {
                            let v = g[y * big_w + x];
                            if v == 0.0 {
                                continue;
                            }
                            let ch = k * labels[y * big_w + x] as usize + j;
                            db[ch] += v;
                            let plane = &mut ds[ch * h * w..][..h * w];
                            for &(r, wr) in rt {
                                for &(c, wc) in ct {
                                    plane[r * w + c] += wr * (wc * v);
                                }
                            }
                        }
                    }
                }
                db
            })
            .collect();
        for db in &biases {
            axpy(d_bias, 1.0, db);
        }
        let len = out.len();
        Ok((CpuStorage::F32(out), Shape::from(len)))
    }
}

/// The zero-padded copy of `x` `[B, C, H, W]` as `[B, H + 2, C, W + 2]`: one padded row of every
/// channel after another, so that a band of rows is one contiguous slice.
fn padded_rows(x: &[f32], b: usize, c: usize, h: usize, w: usize) -> Vec<f32> {
    let row = c * (w + 2);
    let mut xp = vec![0f32; b * (h + 2) * row];
    xp.par_chunks_mut(row).enumerate().for_each(|(i, dst)| {
        let (image, y) = (i / (h + 2), i % (h + 2));
        if y == 0 || y == h + 1 {
            return;
        }
        for ch in 0..c {
            let src = &x[((image * c + ch) * h + y - 1) * w..][..w];
            dst[ch * (w + 2) + 1..][..w].copy_from_slice(src);
        }
    });
    xp
}

/// The 3×3 neighbourhood of pixel `x` of output row `y` in the padded rows `xp` of one image,
/// in the weight layout `[C, 3, 3]`.
fn gather_column(xp: &[f32], c: usize, w: usize, y: usize, x: usize, col: &mut [f32]) {
    let row = c * (w + 2);
    for dy in 0..3 {
        let r = &xp[(y + dy) * row..][..row];
        for ch in 0..c {
            let src = &r[ch * (w + 2) + x..][..3];
            col[ch * 9 + dy * 3..][..3].copy_from_slice(src);
        }
    }
}

/// The 3×3 SAME convolution (stride 1, zero padding, as `conv2d`) of only the `k` output channels
/// of each pixel's class: `x` `[B, C_in, H, W]`, `weight` `[k·C, C_in, 3, 3]`, `bias` `[k·C]` →
/// `[B, k, H, W]`, linear.
pub(crate) struct OwnClassConv3x3 {
    pub(crate) k: usize,
    pub(crate) label: LabelMap,
}

/// Checks the shapes of an [`OwnClassConv3x3`]; returns `(B, C_in, H, W, k·C)`.
fn conv_dims(
    x: &Layout,
    weight: &Layout,
    k: usize,
    label: &LabelMap,
    op: &str,
) -> Result<(usize, usize, usize, usize, usize)> {
    let (b, c_in, h, w) = x.shape().dims4()?;
    let (kc, w_in, kh, kw) = weight.shape().dims4()?;
    if w_in != c_in || (kh, kw) != (3, 3) || k == 0 || !kc.is_multiple_of(k) {
        bail!(
            "{op}: weight {:?} does not fit input {:?} and k = {k}",
            weight.shape(),
            x.shape()
        )
    }
    label.check(b, h, w, kc / k, op)?;
    Ok((b, c_in, h, w, kc))
}

impl CustomOp3 for OwnClassConv3x3 {
    fn name(&self) -> &'static str {
        "own-class-conv3x3"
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
        let (b, c_in, h, w, kc) = conv_dims(l1, l2, self.k, &self.label, self.name())?;
        let x = contiguous_f32(s1, l1, self.name())?;
        let weight = contiguous_f32(s2, l2, self.name())?;
        let bias = contiguous_f32(s3, l3, self.name())?;
        if bias.len() != kc {
            bail!("{}: bias {:?} is not [{kc}]", self.name(), l3.shape())
        }
        let (k, taps) = (self.k, c_in * 9);
        let xp = padded_rows(x, b, c_in, h, w);
        // Pixel-major [B, H, W, k] first, so that rows are written in parallel; then [B, k, H, W].
        let mut pixel_major = vec![0f32; b * h * w * k];
        pixel_major
            .par_chunks_mut(w * k)
            .enumerate()
            .for_each(|(i, out)| {
                let (image, y) = (i / h, i % h);
                let xp = &xp[image * (h + 2) * c_in * (w + 2)..][..(h + 2) * c_in * (w + 2)];
                let labels = &self.label.ids[(image * h + y) * w..][..w];
                let mut col = vec![0f32; taps];
                for (x, (o, &l)) in out.chunks_mut(k).zip(labels).enumerate() {
                    gather_column(xp, c_in, w, y, x, &mut col);
                    for (j, o) in o.iter_mut().enumerate() {
                        let ch = k * l as usize + j;
                        *o = dot(&weight[ch * taps..][..taps], &col) + bias[ch];
                    }
                }
            });
        let n = h * w;
        let mut out = vec![0f32; b * k * n];
        out.par_chunks_mut(n).enumerate().for_each(|(plane, dst)| {
            let (image, j) = (plane / k, plane % k);
            let src = &pixel_major[image * n * k..][..n * k];
            for (d, p) in dst.iter_mut().zip(src.chunks(k)) {
                *d = p[j];
            }
        });
        Ok((CpuStorage::F32(out), Shape::from((b, k, h, w))))
    }

    fn bwd(
        &self,
        x: &Tensor,
        weight: &Tensor,
        _bias: &Tensor,
        _res: &Tensor,
        grad_res: &Tensor,
    ) -> Result<(Option<Tensor>, Option<Tensor>, Option<Tensor>)> {
        let with_dx = x.track_op();
        let grads = OwnClassConvGrads {
            k: self.k,
            label: self.label.clone(),
            with_dx,
        };
        let x = x.contiguous()?;
        let both = grad_res
            .contiguous()?
            .apply_op3_no_bwd(&x, &weight.contiguous()?, &grads)?;
        let dx_len = if with_dx { x.elem_count() } else { 0 };
        let (w_len, kc) = (weight.elem_count(), weight.dim(0)?);
        let dx = if with_dx {
            Some(both.narrow(0, 0, dx_len)?.reshape(x.shape())?)
        } else {
            None
        };
        let dw = both.narrow(0, dx_len, w_len)?.reshape(weight.shape())?;
        let db = both.narrow(0, dx_len + w_len, kc)?;
        Ok((dx, Some(dw), Some(db)))
    }
}

/// Rows of output pixels per task of [`OwnClassConvGrads`]; at least 2, so that bands two apart
/// never write the same padded row of dx.
const GRAD_BAND_ROWS: usize = 8;

/// The gradients of [`OwnClassConv3x3`]: arguments (dY `[B, k, H, W]`, x, weight) → dx (when
/// `with_dx`), dw and db, flat. Pixels whose four gradients are zero (those outside every object
/// when the loss is masked) add nothing and are skipped.
struct OwnClassConvGrads {
    k: usize,
    label: LabelMap,
    with_dx: bool,
}

impl CustomOp3 for OwnClassConvGrads {
    fn name(&self) -> &'static str {
        "own-class-conv3x3-grads"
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
        let (b, c_in, h, w, kc) = conv_dims(l2, l3, self.k, &self.label, self.name())?;
        let k = self.k;
        if l1.shape().dims4()? != (b, k, h, w) {
            bail!(
                "{}: gradient {:?} is not [{b}, {k}, {h}, {w}]",
                self.name(),
                l1.shape()
            )
        }
        let grad = contiguous_f32(s1, l1, self.name())?;
        let x = contiguous_f32(s2, l2, self.name())?;
        let weight = contiguous_f32(s3, l3, self.name())?;
        let taps = c_in * 9;
        let xp = padded_rows(x, b, c_in, h, w);
        let row = c_in * (w + 2);
        let image_len = (h + 2) * row;
        let mut dxp = vec![0f32; if self.with_dx { b * image_len } else { 0 }];
        let n = h * w;
        // One band of output rows: its dw and db, and its dx added into `dxp_band`, the padded
        // rows from the band's first row on.
        let band = |image: usize, y0: usize, dxp_band: &mut [f32]| -> (Vec<f32>, Vec<f32>) {
            let (mut dw, mut db) = (vec![0f32; kc * taps], vec![0f32; kc]);
            let (mut col, mut dcol, mut g) = (vec![0f32; taps], vec![0f32; taps], vec![0f32; k]);
            let xp = &xp[image * image_len..][..image_len];
            for y in y0..(y0 + GRAD_BAND_ROWS).min(h) {
                for x in 0..w {
                    let p = y * w + x;
                    for (j, v) in g.iter_mut().enumerate() {
                        *v = grad[(image * k + j) * n + p];
                    }
                    if g.iter().all(|&v| v == 0.0) {
                        continue;
                    }
                    let first = k * self.label.ids[image * n + p] as usize;
                    gather_column(xp, c_in, w, y, x, &mut col);
                    dcol.fill(0.0);
                    for (j, &v) in g.iter().enumerate() {
                        let ch = first + j;
                        db[ch] += v;
                        axpy(&mut dw[ch * taps..][..taps], v, &col);
                        axpy(&mut dcol, v, &weight[ch * taps..][..taps]);
                    }
                    if dxp_band.is_empty() {
                        continue;
                    }
                    for dy in 0..3 {
                        let r = &mut dxp_band[(y - y0 + dy) * row..][..row];
                        for ch in 0..c_in {
                            let dst = &mut r[ch * (w + 2) + x..][..3];
                            for (d, v) in dst.iter_mut().zip(&dcol[ch * 9 + dy * 3..][..3]) {
                                *d += v;
                            }
                        }
                    }
                }
            }
            (dw, db)
        };
        let bands = h.div_ceil(GRAD_BAND_ROWS);
        let add = |a: (Vec<f32>, Vec<f32>), b: (Vec<f32>, Vec<f32>)| {
            let (mut dw, mut db) = a;
            axpy(&mut dw, 1.0, &b.0);
            axpy(&mut db, 1.0, &b.1);
            (dw, db)
        };
        let zero = || (vec![0f32; kc * taps], vec![0f32; kc]);
        let sums = if self.with_dx {
            // Even bands, then odd ones: a band writes its own padded rows and the two after
            // them, which belong to the next band; bands two apart never overlap.
            let mut sums = zero();
            for parity in 0..2 {
                let start = parity * GRAD_BAND_ROWS * row;
                let mut work = Vec::new();
                for (image, img) in dxp.chunks_mut(image_len).enumerate() {
                    let chunks = img[start.min(image_len)..].chunks_mut(2 * GRAD_BAND_ROWS * row);
                    for (t, chunk) in chunks.enumerate() {
                        let index = 2 * t + parity;
                        if index < bands {
                            work.push((image, index * GRAD_BAND_ROWS, chunk));
                        }
                    }
                }
                let part = work
                    .into_par_iter()
                    .map(|(image, y0, chunk)| band(image, y0, chunk))
                    .reduce(zero, add);
                sums = add(sums, part);
            }
            sums
        } else {
            (0..b * bands)
                .into_par_iter()
                .map(|i| band(i / bands, (i % bands) * GRAD_BAND_ROWS, &mut []))
                .reduce(zero, add)
        };
        let dx_len = if self.with_dx { b * c_in * n } else { 0 };
        let mut out = vec![0f32; dx_len + kc * taps + kc];
        let (dx, rest) = out.split_at_mut(dx_len);
        dx.par_chunks_mut(n).enumerate().for_each(|(plane, dst)| {
            let (image, ch) = (plane / c_in, plane % c_in);
            for (y, d) in dst.chunks_mut(w).enumerate() {
                let src = &dxp[image * image_len + (y + 1) * row + ch * (w + 2) + 1..][..w];
                d.copy_from_slice(src);
            }
        });
        rest[..kc * taps].copy_from_slice(&sums.0);
        rest[kc * taps..].copy_from_slice(&sums.1);
        let len = out.len();
        Ok((CpuStorage::F32(out), Shape::from(len)))
    }
}

impl LabelMap {
    /// The CPU copy of `label` `[B, H, W]` (any integer dtype).
    fn of(label: &Tensor) -> Result<Self> {
        let dims = label.dims3()?;
        let ids = label
            .to_dtype(DType::U32)?
            .flatten_all()?
            .to_vec1::<u32>()?;
        Ok(Self {
            ids: ids.into(),
            dims,
        })
    }
}

/// `gather_class_channels(upsample_bilinear(scores, factor) + bias, label, k)`: `scores`
/// `[B, k·C, h, w]`, `bias` `[k·C]`, `label` `[B, h·s, w·s]` → `[B, k, h·s, w·s]`.
///
/// One op ([`OwnClassUpsample`]), f32 on the CPU only; bit-identical to the dense formulation.
pub(crate) fn upsample_of_label(
    scores: &Tensor,
    bias: &Tensor,
    factor: usize,
    k: usize,
    label: &Tensor,
) -> Result<Tensor> {
    let op = OwnClassUpsample {
        factor,
        k,
        label: LabelMap::of(label)?,
    };
    scores.contiguous()?.apply_op2(&bias.contiguous()?, op)
}

/// `gather_class_channels(conv2d(x, weight, bias), label, k)` for a linear 3×3 SAME
/// convolution: `x` `[B, C_in, H, W]`, `weight` `[k·C, C_in, 3, 3]`, `bias` `[k·C]`, `label`
/// `[B, H, W]` → `[B, k, H, W]`.
///
/// One op ([`OwnClassConv3x3`]), f32 on the CPU only, with C times fewer multiplications than
/// the dense convolution.
pub(crate) fn conv3x3_of_label(
    x: &Tensor,
    weight: &Tensor,
    bias: &Tensor,
    k: usize,
    label: &Tensor,
) -> Result<Tensor> {
    let op = OwnClassConv3x3 {
        k,
        label: LabelMap::of(label)?,
    };
    x.contiguous()?
        .apply_op3(&weight.contiguous()?, &bias.contiguous()?, op)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::loss::gather_class_channels;
    use crate::ops::Activation;
    use crate::ops::bias_act::bias_act;
    use crate::ops::upsample::upsample_bilinear;
    use candle_core::{D, Device, Var};
    use rand::{Rng, SeedableRng};

    fn random(shape: &[usize], rng: &mut rand::rngs::StdRng) -> Vec<f32> {
        let n = shape.iter().product();
        (0..n).map(|_| rng.random_range(-1.0f32..1.0)).collect()
    }

    /// Class ids in 0..classes in blobs, as segmentations come, with every class present.
    fn labels(b: usize, h: usize, w: usize, classes: u32, rng: &mut rand::rngs::StdRng) -> Tensor {
        let ids: Vec<u32> = (0..b * h * w)
            .map(|i| {
                let (y, x) = ((i / w) % h, i % w);
                if rng.random_bool(0.2) {
                    rng.random_range(0..classes)
                } else {
                    ((y / 3 + x / 4) as u32) % classes
                }
            })
            .collect();
        Tensor::from_vec(ids, (b, h, w), &Device::Cpu).unwrap()
    }

    /// Loss weights: half of the pixels get none, as the masked losses give background pixels.
    fn weights(shape: (usize, usize, usize, usize), rng: &mut rand::rngs::StdRng) -> Tensor {
        let (b, k, h, w) = shape;
        let keep: Vec<bool> = (0..b * h * w).map(|_| rng.random_bool(0.5)).collect();
        let r: Vec<f32> = (0..b * k * h * w)
            .map(|i| {
                let (image, p) = (i / (k * h * w), i % (h * w));
                if keep[image * h * w + p] {
                    rng.random_range(-1.0f32..1.0)
                } else {
                    0.0
                }
            })
            .collect();
        Tensor::from_vec(r, shape, &Device::Cpu).unwrap()
    }

    /// `|got − want| ≤ tol · max|want|` element by element.
    fn assert_close(got: &Tensor, want: &Tensor, tol: f64, what: &str) -> Result<()> {
        let g: Vec<f64> = got.to_dtype(DType::F64)?.flatten_all()?.to_vec1()?;
        let w: Vec<f64> = want.to_dtype(DType::F64)?.flatten_all()?.to_vec1()?;
        assert_eq!(g.len(), w.len(), "{what}: lengths");
        let scale = w.iter().fold(0f64, |m, v| m.max(v.abs()));
        assert!(scale > 0.0, "{what}: the reference is all zero");
        let (i, worst) = g
            .iter()
            .zip(&w)
            .map(|(a, b)| (a - b).abs())
            .enumerate()
            .fold((0, 0f64), |m, (i, d)| if d > m.1 { (i, d) } else { m });
        assert!(
            worst <= tol * scale,
            "{what}: element {i} is {} against {} (scale {scale})",
            g[i],
            w[i]
        );
        Ok(())
    }

    #[test]
    fn upsample_matches_the_gathered_dense_output_and_its_gradients() -> Result<()> {
        let mut rng = rand::rngs::StdRng::seed_from_u64(7);
        let dev = Device::Cpu;
        for (b, classes, h, w, factor) in [(2, 4, 3, 5, 8), (1, 3, 4, 2, 2), (2, 1, 2, 2, 8)] {
            let (k, kc) = (3, 3 * classes);
            let scores = Var::from_vec(random(&[b, kc, h, w], &mut rng), (b, kc, h, w), &dev)?;
            let bias = Var::from_vec(random(&[kc], &mut rng), kc, &dev)?;
            let label = labels(b, h * factor, w * factor, classes as u32, &mut rng);
            let r = weights((b, k, h * factor, w * factor), &mut rng);

            let own = upsample_of_label(scores.as_tensor(), bias.as_tensor(), factor, k, &label)?;
            let full = upsample_bilinear(scores.as_tensor(), factor)?;
            let dense = bias_act(&full, bias.as_tensor(), Activation::Linear)?;
            let reference = gather_class_channels(&dense, &label, k)?;
            let diff = (&own - &reference)?.abs()?.flatten_all()?.max(D::Minus1)?;
            assert_eq!(
                diff.to_scalar::<f32>()?,
                0.0,
                "forward differs from the dense output"
            );

            let got = (own * &r)?.sum_all()?.backward()?;
            let want = (reference * &r)?.sum_all()?.backward()?;
            for (var, what) in [(&scores, "d scores"), (&bias, "d bias")] {
                let g = got.get(var.as_tensor()).expect("gradient");
                let e = want.get(var.as_tensor()).expect("gradient");
                assert_close(g, e, 1e-5, what)?;
            }
        }
        Ok(())
    }

    #[test]
    fn conv_matches_the_gathered_dense_convolution_and_its_gradients() -> Result<()> {
        let mut rng = rand::rngs::StdRng::seed_from_u64(11);
        let dev = Device::Cpu;
        // Heights below, at and across the gradient bands of 8 rows; 5 and 17 input channels
        // leave remainders in the 16-wide dot products.
        for (b, c_in, classes, h, w, with_dx) in [
            (2, 5, 3, 11, 13, true),
            (1, 17, 4, 17, 6, true),
            (2, 3, 2, 2, 3, true),
            (1, 5, 3, 24, 9, false),
        ] {
            let (k, kc) = (4, 4 * classes);
            let x_data = random(&[b, c_in, h, w], &mut rng);
            let x = Var::from_vec(x_data.clone(), (b, c_in, h, w), &dev)?;
            let x_in = if with_dx {
                x.as_tensor().clone()
            } else {
                Tensor::from_vec(x_data, (b, c_in, h, w), &dev)?
            };
            let weight =
                Var::from_vec(random(&[kc, c_in, 3, 3], &mut rng), (kc, c_in, 3, 3), &dev)?;
            let bias = Var::from_vec(random(&[kc], &mut rng), kc, &dev)?;
            let label = labels(b, h, w, classes as u32, &mut rng);
            let r = weights((b, k, h, w), &mut rng);

            let own = conv3x3_of_label(&x_in, weight.as_tensor(), bias.as_tensor(), k, &label)?;
            // The reference: candle's own convolution in f64, then the gather.
            let f64_of = |t: &Tensor| t.to_dtype(DType::F64);
            let dense = f64_of(&x_in)?
                .conv2d(&f64_of(weight.as_tensor())?, 1, 1, 1, 1)?
                .broadcast_add(&f64_of(bias.as_tensor())?.reshape((1, kc, 1, 1))?)?;
            let reference = gather_class_channels(&dense, &label, k)?;
            assert_close(&own, &reference, 1e-5, "forward")?;

            let got = (own * &r)?.sum_all()?.backward()?;
            let want = (reference * f64_of(&r)?)?.sum_all()?.backward()?;
            let mut vars = vec![(&weight, "dw"), (&bias, "db")];
            if with_dx {
                vars.push((&x, "dx"));
            } else {
                assert!(
                    got.get(x.as_tensor()).is_none(),
                    "dx of an input without a gradient"
                );
            }
            for (var, what) in vars {
                let g = got.get(var.as_tensor()).expect("gradient");
                let e = want.get(var.as_tensor()).expect("gradient");
                assert_close(g, e, 1e-5, what)?;
            }
        }
        Ok(())
    }
}
