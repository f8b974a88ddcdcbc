//! The training losses, as pure functions of tensors.
//!
//! Targets are compact: one class id per pixel plus that class's (nx, ny, ln z) and (w, x, y, z).
//! The matching channels are gathered from the dense per-class predictions, so a dense
//! per-class target is never built.

use crate::loss_ops::{GatherClassChannels, SoftmaxCrossEntropy};
use crate::model::ModelOutput;
use candle_core::{D, DType, Result, Tensor, bail};

/// Added to denominators, as PoseCNN's losses do (`+ 1e-10`).
pub const DENOMINATOR_EPSILON: f64 = 1e-10;
/// Keeps the quaternion normalisation differentiable at q = 0.
pub const NORM_EPSILON: f64 = 1e-12;
/// ε of Qloss `log(ε + 1 − |q̄·q|)` (Billings and Johnson-Roberson, SilhoNet 2019).
pub const QLOSS_EPSILON: f64 = 1e-4;
/// PLoss/SLoss hinge margin in scaled model units (PoseCNN's average-distance op).
pub const SHAPE_MATCH_MARGIN: f64 = 0.01;
/// Smooth-L1 transition point (PoseCNN's σ = 1).
const SMOOTH_L1_KNEE: f64 = 1.0;

/// Ground truth for a batch, in compact form.
#[derive(Debug, Clone)]
pub struct TargetTensors {
    /// `[B, H, W]` u32 class ids (0 = background).
    pub label: Tensor,
    /// `[B, 3, H, W]` f32: (nx, ny, ln z) of the pixel's own class; 0 on background.
    pub vertex: Tensor,
    /// `[B, 1, H, W]` f32: 10 on object pixels (PoseCNN `VERTEX_W_INSIDE`), 0 elsewhere.
    pub vertex_weight: Tensor,
    /// `[B, 4, H, W]` f32: ground-truth (w, x, y, z) of the pixel's object, with w ≥ 0.
    pub quaternion: Tensor,
}

/// The orientation loss.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RotationLoss {
    /// Pixel-wise squared distance between the normalised prediction and the target, on object
    /// pixels. As in the paper, the sign ambiguity is not folded out: the targets lie in the
    /// w ≥ 0 hemisphere, and the network learns to predict that representative.
    L2,
    /// Pixel-wise `log(ε + 1 − |q̄·q|)` on object pixels; invariant to q → −q.
    Qloss,
    /// PLoss, or SLoss for symmetric objects, on the naive per-object average of the dense
    /// quaternions (the normalised sum of the normalised pixel quaternions).
    ShapeMatch,
}

/// Loss weights and options.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LossConfig {
    /// Orientation loss variant.
    pub rotation: RotationLoss,
    /// α_seg (paper: 1).
    pub alpha_seg: f64,
    /// α_trans (paper: 1).
    pub alpha_trans: f64,
    /// α_rot (paper: 1 for L2 and Qloss, 100 for ShapeMatch).
    pub alpha_rot: f64,
    /// Factor on the log-depth channel's difference inside the vertex smooth-L1.
    ///
    /// The paper scales the metric depth by 100 "to bring the depth error to a similar range as
    /// the centre direction error". The network regresses ln z, where multiplying z by 100 only
    /// adds a constant, so the equivalent knob here scales the ln-z difference; 1 reproduces
    /// PoseCNN's published loss.
    pub depth_scale: f64,
    /// Online hard-pixel mining of the segmentation loss: when set, only pixels whose probability of
    /// their ground-truth class is below this count (PoseCNN-PyTorch's `HARD_LABEL_THRESHOLD`, 0.9).
    /// `None` averages over every pixel, as PoseCNN-TF does with its threshold of 1.0.
    pub hard_pixel_threshold: Option<f64>,
}

impl LossConfig {
    /// The paper's weights: α = 1, 1, 1, and α_rot = 100 for ShapeMatch; depth scale 1.
    pub fn paper(rotation: RotationLoss) -> Self {
        let alpha_rot = match rotation {
            RotationLoss::L2 | RotationLoss::Qloss => 1.0,
            RotationLoss::ShapeMatch => 100.0,
        };
        Self {
            rotation,
            alpha_seg: 1.0,
            alpha_trans: 1.0,
            alpha_rot,
            depth_scale: 1.0,
            hard_pixel_threshold: None,
        }
    }
}

/// One object instance for ShapeMatch.
#[derive(Debug, Clone)]
pub struct ShapeMatchObject {
    /// Which image of the batch.
    pub batch_index: usize,
    /// Its class id (network channel); its pixels are those where the GT label equals it.
    pub class_id: u32,
    /// Ground-truth rotation (w, x, y, z).
    pub gt_wxyz: [f32; 4],
    /// `[N, 3]` f32 model points, rescaled by [`posecnn_point_scale`].
    pub points: Tensor,
    /// Use SLoss (nearest-neighbour matching) instead of PLoss.
    pub symmetric: bool,
}

/// PoseCNN's training rescale of model points: `max(10, 2/max_extent)`, ×4 for symmetric objects.
pub fn posecnn_point_scale(max_extent_m: f32, symmetric: bool) -> f32 {
    let base = (2.0 / max_extent_m).max(10.0);
    if symmetric { 4.0 * base } else { base }
}

/// Every loss term, each a scalar tensor, so that a trainer can log them.
#[derive(Debug, Clone)]
pub struct LossTerms {
    /// α_seg·L_seg + α_trans·L_trans + α_rot·L_rot.
    pub total: Tensor,
    /// Mean cross-entropy over all pixels.
    pub segmentation: Tensor,
    /// Weighted smooth-L1 of the vertex field.
    pub vertex: Tensor,
    /// The selected orientation loss.
    pub rotation: Tensor,
}

/// Picks, at every pixel, the `k` channels of that pixel's class:
/// `pred` `[B, k·C, H, W]`, `label` `[B, H, W]` u32 → `[B, k, H, W]`.
pub fn gather_class_channels(pred: &Tensor, label: &Tensor, k: usize) -> Result<Tensor> {
    let (b, kc, h, w) = pred.dims4()?;
    if !kc.is_multiple_of(k) || label.dims3()? != (b, h, w) {
        bail!(
            "gather_class_channels: pred {:?} and label {:?} disagree",
            pred.shape(),
            label.shape()
        )
    }
    if pred.device().is_cpu() && pred.dtype() == DType::F32 {
        let label = label.to_dtype(DType::U32)?.contiguous()?;
        return pred
            .contiguous()?
            .apply_op2(&label, GatherClassChannels { k });
    }
    let pred = pred.reshape((b, kc / k, k, h, w))?;
    let index = label
        .to_dtype(DType::U32)?
        .reshape((b, 1, 1, h, w))?
        .broadcast_as((b, 1, k, h, w))?
        .contiguous()?;
    pred.gather(&index, 1)?.squeeze(1)
}

/// Mean cross-entropy over all pixels: `seg_logits` `[B, C, H, W]`, `label` `[B, H, W]` u32.
pub fn segmentation_loss(seg_logits: &Tensor, label: &Tensor) -> Result<Tensor> {
    if seg_logits.device().is_cpu() && seg_logits.dtype() == DType::F32 {
        let label = label.to_dtype(DType::U32)?.contiguous()?;
        return seg_logits
            .contiguous()?
            .apply_op2(&label, SoftmaxCrossEntropy);
    }
    let log_prob = candle_nn::ops::log_softmax(seg_logits, 1)?;
    let picked = gather_class_channels(&log_prob, label, 1)?;
    picked.mean_all()?.neg()
}

/// Cross-entropy over the hard pixels only: those whose ground-truth class probability is below
/// `threshold` (PoseCNN-PyTorch's hard-label loss). The mask carries no gradient; the mean is over
/// the masked pixels (`+1e-10`), so confidently right pixels, mostly background, stop diluting the rest.
pub fn hard_pixel_segmentation_loss(
    seg_logits: &Tensor,
    label: &Tensor,
    threshold: f64,
) -> Result<Tensor> {
    let log_prob = candle_nn::ops::log_softmax(seg_logits, 1)?;
    let picked = gather_class_channels(&log_prob, label, 1)?;
    let mask = picked
        .detach()
        .exp()?
        .lt(threshold)?
        .to_dtype(picked.dtype())?;
    let count = (mask.sum_all()? + DENOMINATOR_EPSILON)?;
    (picked * mask)?.sum_all()?.neg()?.div(&count)
}

/// PoseCNN's vertex loss: `diff = w·(pred − target)`, smooth-L1, summed, over `Σ w·3 + 1e-10`.
///
/// `vertex` `[B, 3C, H, W]`; targets as in [`TargetTensors`]. The ln-z difference is multiplied
/// by `depth_scale`.
pub fn vertex_loss(vertex: &Tensor, targets: &TargetTensors, depth_scale: f64) -> Result<Tensor> {
    let pred = gather_class_channels(vertex, &targets.label, 3)?;
    let channel_scale = Tensor::new(&[1f32, 1.0, depth_scale as f32], vertex.device())?
        .to_dtype(vertex.dtype())?
        .reshape((1, 3, 1, 1))?;
    let diff = (pred - &targets.vertex)?
        .broadcast_mul(&targets.vertex_weight)?
        .broadcast_mul(&channel_scale)?;
    let abs = diff.abs()?;
    let clipped = abs.minimum(SMOOTH_L1_KNEE as f32)?;
    // 0.5·d² below the knee, |d| − 0.5 above it.
    let smooth = ((clipped.sqr()? * 0.5)? + (abs - clipped)?)?;
    let denom = (targets.vertex_weight.sum_all()? * 3.0)? + DENOMINATOR_EPSILON;
    smooth.sum_all()?.div(&denom?)
}

/// Scales `[B, 4, H, W]` quaternions to unit norm along dim 1.
fn normalise_dim1(q: &Tensor) -> Result<Tensor> {
    let norm = (q.sqr()?.sum_keepdim(1)? + NORM_EPSILON)?.sqrt()?;
    q.broadcast_div(&norm)
}

/// `[B, 1, H, W]` of `dtype`, 1 on object pixels (label > 0).
fn object_mask(label: &Tensor, dtype: DType) -> Result<Tensor> {
    label.ne(0u32)?.to_dtype(dtype)?.unsqueeze(1)
}

fn masked_mean(per_pixel: &Tensor, mask: &Tensor) -> Result<Tensor> {
    let denom = (mask.sum_all()? + DENOMINATOR_EPSILON)?;
    (per_pixel * mask)?.sum_all()?.div(&denom)
}

/// Pixel-wise L2 on object pixels: mean of `|q̂ − g|²`, with q̂ the normalised prediction.
pub fn l2_rotation_loss(quaternion: &Tensor, targets: &TargetTensors) -> Result<Tensor> {
    let q = normalise_dim1(&gather_class_channels(quaternion, &targets.label, 4)?)?;
    let per_pixel = (q - &targets.quaternion)?.sqr()?.sum_keepdim(1)?;
    masked_mean(
        &per_pixel,
        &object_mask(&targets.label, quaternion.dtype())?,
    )
}

/// Qloss on object pixels: mean of `log(ε + 1 − |q̂·g|)`.
pub fn qloss(quaternion: &Tensor, targets: &TargetTensors) -> Result<Tensor> {
    let q = normalise_dim1(&gather_class_channels(quaternion, &targets.label, 4)?)?;
    let dot = (q * &targets.quaternion)?.sum_keepdim(1)?.abs()?;
    let per_pixel = (dot.neg()? + (1.0 + QLOSS_EPSILON))?.log()?;
    masked_mean(
        &per_pixel,
        &object_mask(&targets.label, quaternion.dtype())?,
    )
}

/// The rotation matrix of a unit quaternion tensor `[4]` (w, x, y, z), homogeneous form → `[3, 3]`.
pub fn rotation_from_wxyz(q: &Tensor) -> Result<Tensor> {
    let c = |i: usize| q.get(i);
    let (w, x, y, z) = (c(0)?, c(1)?, c(2)?, c(3)?);
    let two = |a: &Tensor, b: &Tensor, s: f64, c: &Tensor, d: &Tensor| -> Result<Tensor> {
        ((a * b)? + ((c * d)? * s)?)? * 2.0
    };
    let (ww, xx, yy, zz) = (w.sqr()?, x.sqr()?, y.sqr()?, z.sqr()?);
    let entries = [
        (((&ww + &xx)? - &yy)? - &zz)?,
        two(&x, &y, -1.0, &w, &z)?,
        two(&x, &z, 1.0, &w, &y)?,
        two(&x, &y, 1.0, &w, &z)?,
        (((&ww - &xx)? + &yy)? - &zz)?,
        two(&y, &z, -1.0, &w, &x)?,
        two(&x, &z, -1.0, &w, &y)?,
        two(&y, &z, 1.0, &w, &x)?,
        (((&ww - &xx)? - &yy)? + &zz)?,
    ];
    Tensor::stack(&entries, 0)?.reshape((3, 3))
}

/// PLoss or SLoss between rotations `r_pred` and `r_gt` (`[3, 3]`) over `points` `[N, 3]`:
/// `Σ_p max(0, d_p² − margin) / (2N)`.
pub fn shape_match_distance(
    r_pred: &Tensor,
    r_gt: &Tensor,
    points: &Tensor,
    symmetric: bool,
) -> Result<Tensor> {
    let (n, _) = points.dims2()?;
    let pred = points.matmul(&r_pred.t()?)?;
    let gt = points.matmul(&r_gt.t()?)?;
    let d2 = if symmetric {
        let pred_sq = pred.sqr()?.sum_keepdim(1)?;
        let gt_sq = gt.sqr()?.sum_keepdim(1)?.t()?;
        let cross = pred.matmul(&gt.t()?)?;
        (pred_sq.broadcast_add(&gt_sq)? - (cross * 2.0)?)?.min(D::Minus1)?
    } else {
        (pred - gt)?.sqr()?.sum(D::Minus1)?
    };
    (d2 - SHAPE_MATCH_MARGIN)?.relu()?.sum_all()? / (2.0 * n as f64)
}

/// ShapeMatch on the naive per-object average, averaged over the objects that have at least one
/// GT pixel; 0 when there is none.
pub fn shape_match_loss(
    quaternion: &Tensor,
    label: &Tensor,
    objects: &[ShapeMatchObject],
) -> Result<Tensor> {
    let (b, channels, _, _) = quaternion.dims4()?;
    let device = quaternion.device();
    let mut per_object = Vec::with_capacity(objects.len());
    for object in objects {
        if object.batch_index >= b {
            bail!(
                "shape_match_loss: batch index {} out of range for batch {b}",
                object.batch_index
            )
        }
        let image_label = label.get(object.batch_index)?.unsqueeze(0)?;
        let mask = image_label
            .eq(object.class_id)?
            .to_dtype(quaternion.dtype())?;
        if mask.sum_all()?.to_dtype(DType::F64)?.to_scalar::<f64>()? == 0.0 {
            continue;
        }
        let first_channel = 4 * object.class_id as usize;
        if first_channel + 4 > channels {
            bail!(
                "shape_match_loss: class {} has no channels in {:?}",
                object.class_id,
                quaternion.shape()
            )
        }
        let class_q = quaternion
            .get(object.batch_index)?
            .narrow(0, first_channel, 4)?;
        let q = normalise_dim1(&class_q.unsqueeze(0)?)?.squeeze(0)?;
        let sum = q.broadcast_mul(&mask)?.sum((1, 2))?;
        let mean = sum.broadcast_div(&(sum.sqr()?.sum_all()? + NORM_EPSILON)?.sqrt()?)?;
        let gt_norm = object
            .gt_wxyz
            .iter()
            .map(|v| v * v)
            .sum::<f32>()
            .sqrt()
            .max(f32::MIN_POSITIVE);
        let gt = Tensor::new(&object.gt_wxyz.map(|v| v / gt_norm), device)?
            .to_dtype(quaternion.dtype())?;
        let points = object.points.to_dtype(quaternion.dtype())?;
        per_object.push(shape_match_distance(
            &rotation_from_wxyz(&mean)?,
            &rotation_from_wxyz(&gt)?,
            &points,
            object.symmetric,
        )?);
    }
    if per_object.is_empty() {
        return Tensor::new(0f32, device)?.to_dtype(quaternion.dtype());
    }
    Tensor::stack(&per_object, 0)?.mean_all()
}

/// All terms and their weighted total for one batch.
pub fn compute_losses(
    output: &ModelOutput,
    targets: &TargetTensors,
    objects: &[ShapeMatchObject],
    cfg: &LossConfig,
) -> Result<LossTerms> {
    let segmentation = match cfg.hard_pixel_threshold {
        Some(threshold) => {
            hard_pixel_segmentation_loss(&output.seg_logits, &targets.label, threshold)?
        }
        None => segmentation_loss(&output.seg_logits, &targets.label)?,
    };
    let vertex = vertex_loss(&output.vertex, targets, cfg.depth_scale)?;
    let rotation = match cfg.rotation {
        RotationLoss::L2 => l2_rotation_loss(&output.quaternion, targets)?,
        RotationLoss::Qloss => qloss(&output.quaternion, targets)?,
        RotationLoss::ShapeMatch => shape_match_loss(&output.quaternion, &targets.label, objects)?,
    };
    let total = (((&segmentation * cfg.alpha_seg)? + (&vertex * cfg.alpha_trans)?)?
        + (&rotation * cfg.alpha_rot)?)?;
    Ok(LossTerms {
        total,
        segmentation,
        vertex,
        rotation,
    })
}
