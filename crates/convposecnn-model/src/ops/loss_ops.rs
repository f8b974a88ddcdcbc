//! Fused CPU ops for the dense losses: the per-pixel class-channel gather and softmax
//! cross-entropy, each one autograd node instead of a chain of full-resolution tensors.

use crate::ops::conv::contiguous_f32;
use candle_core::{CpuStorage, CustomOp2, Layout, Result, Shape, Tensor, bail};
use rayon::prelude::*;

fn contiguous_u32<'a>(storage: &'a CpuStorage, layout: &Layout, op: &str) -> Result<&'a [u32]> {
    let CpuStorage::U32(data) = storage else {
        bail!("{op}: labels must be u32")
    };
    match layout.contiguous_offsets() {
        Some((start, end)) => Ok(&data[start..end]),
        None => bail!("{op}: labels must be contiguous"),
    }
}

/// Checks that `dense` `[B, k·C, H, W]` and `label` `[B, H, W]` agree and that every label is
/// below C = `classes` (the dense channels / k when `classes` is `None`); returns (B, C, H·W).
fn check_labels(
    dense: &Layout,
    label: &Layout,
    labels: &[u32],
    k: usize,
    classes: Option<usize>,
    op: &str,
) -> Result<(usize, usize, usize)> {
    let (b, channels, h, w) = dense.shape().dims4()?;
    let classes = classes.unwrap_or(channels / k.max(1));
    let channels_fit = channels == k * classes || channels == k;
    if !channels_fit || label.shape().dims3()? != (b, h, w) {
        bail!(
            "{op}: {:?} and label {:?} disagree",
            dense.shape(),
            label.shape()
        )
    }
    if let Some(bad) = labels.iter().find(|&&l| l as usize >= classes) {
        bail!("{op}: label {bad} is not below the {classes} classes")
    }
    Ok((b, classes, h * w))
}

/// `pred` `[B, k·C, H, W]`, `label` `[B, H, W]` u32 → `[B, k, H, W]`: channels `k·label + j`.
pub(crate) struct GatherClassChannels {
    pub(crate) k: usize,
}

impl CustomOp2 for GatherClassChannels {
    fn name(&self) -> &'static str {
        "gather-class-channels"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let pred = contiguous_f32(s1, l1, self.name())?;
        let labels = contiguous_u32(s2, l2, self.name())?;
        let (b, classes, n) = check_labels(l1, l2, labels, self.k, None, self.name())?;
        let k = self.k;
        let mut out = vec![0f32; b * k * n];
        out.par_chunks_mut(k * n)
            .zip(pred.par_chunks(k * classes * n).zip(labels.par_chunks(n)))
            .for_each(|(out, (pred, labels))| {
                for (p, &l) in labels.iter().enumerate() {
                    for j in 0..k {
                        out[j * n + p] = pred[(k * l as usize + j) * n + p];
                    }
                }
            });
        let (_, _, h, w) = l1.shape().dims4()?;
        Ok((CpuStorage::F32(out), Shape::from((b, k, h, w))))
    }

    fn bwd(
        &self,
        pred: &Tensor,
        label: &Tensor,
        _res: &Tensor,
        grad_res: &Tensor,
    ) -> Result<(Option<Tensor>, Option<Tensor>)> {
        let (_, kc, _, _) = pred.dims4()?;
        let scatter = ScatterClassChannels {
            k: self.k,
            classes: kc / self.k,
        };
        let grad = grad_res.contiguous()?.apply_op2_no_bwd(label, &scatter)?;
        Ok((Some(grad), None))
    }
}

/// The adjoint of [`GatherClassChannels`]: `[B, k, H, W]` → `[B, k·C, H, W]`, zero elsewhere.
struct ScatterClassChannels {
    k: usize,
    classes: usize,
}

impl CustomOp2 for ScatterClassChannels {
    fn name(&self) -> &'static str {
        "scatter-class-channels"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let grad = contiguous_f32(s1, l1, self.name())?;
        let labels = contiguous_u32(s2, l2, self.name())?;
        let (b, _, n) = check_labels(l1, l2, labels, self.k, Some(self.classes), self.name())?;
        let k = self.k;
        if l1.shape().dims4()?.1 != k {
            bail!(
                "{}: gradient {:?} is not [B, {k}, H, W]",
                self.name(),
                l1.shape()
            )
        }
        let mut out = vec![0f32; b * k * self.classes * n];
        out.par_chunks_mut(k * self.classes * n)
            .zip(grad.par_chunks(k * n).zip(labels.par_chunks(n)))
            .for_each(|(out, (grad, labels))| {
                for (p, &l) in labels.iter().enumerate() {
                    for j in 0..k {
                        out[(k * l as usize + j) * n + p] = grad[j * n + p];
                    }
                }
            });
        let (_, _, h, w) = l1.shape().dims4()?;
        Ok((
            CpuStorage::F32(out),
            Shape::from((b, k * self.classes, h, w)),
        ))
    }
}

/// Mean over pixels of `−log softmax(logits)[label]`: `logits` `[B, C, H, W]`, `label`
/// `[B, H, W]` u32 → a scalar.
pub(crate) struct SoftmaxCrossEntropy;

/// Per pixel, the softmax over the C channels of `logits` (plane stride `n`) at pixel `p`,
/// written to `probs`; returns the log of the normaliser after the max shift, and the max.
fn softmax_at(logits: &[f32], n: usize, p: usize, probs: &mut [f32]) -> (f32, f32) {
    let max = (0..probs.len())
        .map(|c| logits[c * n + p])
        .fold(f32::NEG_INFINITY, f32::max);
    let mut sum = 0f32;
    for (c, prob) in probs.iter_mut().enumerate() {
        *prob = (logits[c * n + p] - max).exp();
        sum += *prob;
    }
    probs.iter_mut().for_each(|v| *v /= sum);
    (sum.ln(), max)
}

impl CustomOp2 for SoftmaxCrossEntropy {
    fn name(&self) -> &'static str {
        "softmax-cross-entropy"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let logits = contiguous_f32(s1, l1, self.name())?;
        let labels = contiguous_u32(s2, l2, self.name())?;
        let (b, classes, n) = check_labels(l1, l2, labels, 1, None, self.name())?;
        let total: f64 = logits
            .par_chunks(classes * n)
            .zip(labels.par_chunks(n))
            .map(|(logits, labels)| {
                let mut probs = vec![0f32; classes];
                labels
                    .iter()
                    .enumerate()
                    .map(|(p, &l)| {
                        let (log_sum, max) = softmax_at(logits, n, p, &mut probs);
                        f64::from(log_sum + max - logits[l as usize * n + p])
                    })
                    .sum::<f64>()
            })
            .sum();
        let mean = total / (b * n).max(1) as f64;
        Ok((CpuStorage::F32(vec![mean as f32]), Shape::from(())))
    }

    fn bwd(
        &self,
        logits: &Tensor,
        label: &Tensor,
        _res: &Tensor,
        grad_res: &Tensor,
    ) -> Result<(Option<Tensor>, Option<Tensor>)> {
        let scale = grad_res
            .to_dtype(candle_core::DType::F32)?
            .to_scalar::<f32>()?;
        let grad = logits
            .contiguous()?
            .apply_op2_no_bwd(label, &SoftmaxCrossEntropyGrad { scale })?;
        Ok((Some(grad), None))
    }
}

/// `scale · (softmax − onehot) / (B·H·W)`.
struct SoftmaxCrossEntropyGrad {
    scale: f32,
}

impl CustomOp2 for SoftmaxCrossEntropyGrad {
    fn name(&self) -> &'static str {
        "softmax-cross-entropy-grad"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let logits = contiguous_f32(s1, l1, self.name())?;
        let labels = contiguous_u32(s2, l2, self.name())?;
        let (b, classes, n) = check_labels(l1, l2, labels, 1, None, self.name())?;
        let scale = self.scale / (b * n).max(1) as f32;
        let mut out = vec![0f32; logits.len()];
        out.par_chunks_mut(classes * n)
            .zip(logits.par_chunks(classes * n).zip(labels.par_chunks(n)))
            .for_each(|(out, (logits, labels))| {
                let mut probs = vec![0f32; classes];
                for (p, &l) in labels.iter().enumerate() {
                    softmax_at(logits, n, p, &mut probs);
                    probs[l as usize] -= 1.0;
                    for (c, prob) in probs.iter().enumerate() {
                        out[c * n + p] = scale * prob;
                    }
                }
            });
        Ok((CpuStorage::F32(out), l1.shape().clone()))
    }
}
