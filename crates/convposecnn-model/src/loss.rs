//! The training losses, as pure functions of tensors.
//!
//! Targets are compact: one class id per pixel plus that class's (nx, ny, ln z) and (w, x, y, z).
//! The matching channels are gathered from the dense per-class predictions, so a dense
//! per-class target is never built.

use crate::model::{ClassChannels, ModelOutput};
use crate::ops::loss_ops::{GatherClassChannels, SoftmaxCrossEntropy};
use candle_core::{D, DType, Result, Tensor, bail};

/// Added to denominators, as PoseCNN's losses do (`+ 1e-10`).
pub const DENOMINATOR_EPSILON: f64 = 1e-10;
/// Keeps the quaternion normalisation differentiable at q = 0.
pub const NORM_EPSILON: f64 = 1e-12;
/// ε of Qloss `log(ε + 1 − |q̄·q|)` (Billings and Johnson-Roberson, SilhoNet 2019).
pub const QLOSS_EPSILON: f64 = 1e-4;
/// Hinge margin of [`RotationLoss::ShapeMatchPosecnn`], in PoseCNN's rescaled point units: a point
/// whose squared distance is below it costs nothing (PoseCNN-TF
/// `lib/average_distance_loss/average_distance_loss_op_gpu.cu.cc:177-181`, margin 0.01).
/// The paper's PLoss/SLoss have no margin.
pub const POSECNN_SHAPE_MATCH_MARGIN: f64 = 0.01;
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

/// The orientation loss; its names (`l2`, `qloss`, `shape`, `shape-posecnn`) are those of
/// `--rot-loss` and `run.json`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum RotationLoss {
    /// The paper's pixel-wise L2 ("Losses and Training"): the mean over ground-truth object pixels
    /// of `|q − g|²`, with q the **raw** network output (not normalised) and g the unit target.
    ///
    /// Because q is not normalised, the loss also sees its norm: the per-pixel optimum is the mean
    /// E(g) of the targets the network cannot tell apart at that pixel, whose norm falls below 1
    /// where they conflict. That norm is what the paper's norm weighting of the aggregation reads
    /// ("Aggregation of Dense Orientation Predictions").
    /// As in the paper, the sign ambiguity is not folded out: the targets lie in the w ≥ 0
    /// hemisphere, and the network learns to predict that representative.
    L2,
    /// Qloss (Billings and Johnson-Roberson, SilhoNet 2019; the paper's Qloss equation): the mean
    /// over object pixels of `log(ε + 1 − |q̄·g|)`, with q̄ the normalised prediction (the log needs
    /// `|q̄·g| ≤ 1`); invariant to q → −q.
    Qloss,
    /// The paper's SMLoss ("Losses and Training", PLoss and SLoss equations): PLoss, or SLoss for
    /// symmetric objects, `(1/2m) Σ_x ‖R(q̃)x − R(q)x‖²` (SLoss: min over the GT-rotated x₂), on the
    /// model points in metres, with no margin, on the naive per-object average q̃ of the dense raw
    /// outputs ("the normalized sum of all quaternions": summed raw, normalised once).
    /// [`LossConfig::paper`] weights it by α_rot = 100 (paper, "Training").
    #[serde(rename = "shape")]
    ShapeMatch,
    /// PoseCNN-TF's PLoss/SLoss on the same naive per-object average: the points are first
    /// rescaled by [`posecnn_point_scale`] (`lib/gt_synthesize_layer/minibatch.py:48-58`), and each
    /// point costs `max(0, d² − 0.01) / (2m)` (`average_distance_loss_op_gpu.cu.cc:177-181`).
    /// [`LossConfig::paper`] weights it by α_rot = 1 (PoseCNN `POSE_W`, `fcn/train.py:489-517`).
    #[serde(rename = "shape-posecnn")]
    ShapeMatchPosecnn,
}

impl RotationLoss {
    /// The user-facing name: `l2`, `qloss`, `shape` or `shape-posecnn`.
    pub fn name(self) -> &'static str {
        match self {
            RotationLoss::L2 => "l2",
            RotationLoss::Qloss => "qloss",
            RotationLoss::ShapeMatch => "shape",
            RotationLoss::ShapeMatchPosecnn => "shape-posecnn",
        }
    }

    /// Whether the loss compares rotated model points (ShapeMatch in either form), so that
    /// training needs each object's points.
    pub fn needs_model_points(self) -> bool {
        matches!(
            self,
            RotationLoss::ShapeMatch | RotationLoss::ShapeMatchPosecnn
        )
    }
}

impl std::fmt::Display for RotationLoss {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

impl std::str::FromStr for RotationLoss {
    type Err = crate::Error;

    fn from_str(s: &str) -> std::result::Result<Self, crate::Error> {
        [
            RotationLoss::L2,
            RotationLoss::Qloss,
            RotationLoss::ShapeMatch,
            RotationLoss::ShapeMatchPosecnn,
        ]
        .into_iter()
        .find(|loss| loss.name() == s)
        .ok_or_else(|| crate::Error::InvalidRotationLoss {
            value: s.to_string(),
        })
    }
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
    /// α_rot (paper: 1 for L2 and Qloss, 100 for ShapeMatch; PoseCNN: 1 for its own ShapeMatch).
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
    /// The paper's weights ("Training"): α_seg = α_trans = 1, α_rot = 1 for L2 and Qloss and 100
    /// for ShapeMatch; depth scale 1.
    /// [`RotationLoss::ShapeMatchPosecnn`] gets PoseCNN's α_rot = 1 (`POSE_W`, `fcn/train.py:489-517`),
    /// since its point rescale already brings the loss to PoseCNN's range.
    pub fn paper(rotation: RotationLoss) -> Self {
        let alpha_rot = match rotation {
            RotationLoss::L2 | RotationLoss::Qloss | RotationLoss::ShapeMatchPosecnn => 1.0,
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
    /// `[N, 3]` f32 model points in metres, in the model frame (unscaled, for both ShapeMatch
    /// variants).
    pub points: Tensor,
    /// The largest of the model's three extents in metres (YCB-Video `extents.txt`), from which
    /// [`RotationLoss::ShapeMatchPosecnn`] rescales the points; must be positive and finite for
    /// that variant, unused by the paper's.
    pub max_extent_m: f32,
    /// Use SLoss (nearest-neighbour matching) instead of PLoss.
    pub symmetric: bool,
    /// PoseCNN: the row of [`ModelOutput::roi_quaternion`] that predicts this object; `None`
    /// for ConvPoseCNN, whose prediction is the average over the object's pixels.
    pub roi: Option<usize>,
}

/// PoseCNN's training rescale of model points: `max(10, 2/max_extent)`, ×4 for symmetric objects
/// (PoseCNN-TF `lib/gt_synthesize_layer/minibatch.py:48-58`); [`RotationLoss::ShapeMatchPosecnn`]
/// applies it inside the loss.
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
    Ok(hard_pixel_segmentation_loss_counted(seg_logits, label, threshold)?.0)
}

/// [`hard_pixel_segmentation_loss`] and the number of hard pixels it averaged over.
fn hard_pixel_segmentation_loss_counted(
    seg_logits: &Tensor,
    label: &Tensor,
    threshold: f64,
) -> Result<(Tensor, f64)> {
    let log_prob = candle_nn::ops::log_softmax(seg_logits, 1)?;
    let picked = gather_class_channels(&log_prob, label, 1)?;
    let mask = picked
        .detach()
        .exp()?
        .lt(threshold)?
        .to_dtype(picked.dtype())?;
    let hard = mask.sum_all()?;
    let count = (&hard + DENOMINATOR_EPSILON)?;
    let loss = (picked * mask)?.sum_all()?.neg()?.div(&count)?;
    Ok((loss, scalar_f64(&hard)?))
}

fn scalar_f64(t: &Tensor) -> Result<f64> {
    t.to_dtype(DType::F64)?.to_scalar::<f64>()
}

/// PoseCNN's vertex loss: `diff = w·(pred − target)`, smooth-L1, summed, over `Σ w·3 + 1e-10`.
///
/// `vertex` `[B, 3C, H, W]`; targets as in [`TargetTensors`]. The ln-z difference is multiplied
/// by `depth_scale`.
pub fn vertex_loss(vertex: &Tensor, targets: &TargetTensors, depth_scale: f64) -> Result<Tensor> {
    let pred = gather_class_channels(vertex, &targets.label, 3)?;
    vertex_loss_of_label(&pred, targets, depth_scale)
}

/// [`vertex_loss`] on the `[B, 3, H, W]` prediction of each pixel's own class.
fn vertex_loss_of_label(
    pred: &Tensor,
    targets: &TargetTensors,
    depth_scale: f64,
) -> Result<Tensor> {
    let channel_scale = Tensor::new(&[1f32, 1.0, depth_scale as f32], pred.device())?
        .to_dtype(pred.dtype())?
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

/// The paper's pixel-wise L2 on object pixels: mean of `|q − g|²` (summed over w, x, y, z), with q
/// the raw, un-normalised prediction; see [`RotationLoss::L2`].
///
/// `quaternion` `[B, 4C, H, W]`; targets as in [`TargetTensors`]; 0 when there is no object pixel.
pub fn l2_rotation_loss(quaternion: &Tensor, targets: &TargetTensors) -> Result<Tensor> {
    l2_rotation_loss_of_label(
        &gather_class_channels(quaternion, &targets.label, 4)?,
        targets,
    )
}

/// [`l2_rotation_loss`] on the `[B, 4, H, W]` quaternions of each pixel's own class.
fn l2_rotation_loss_of_label(q: &Tensor, targets: &TargetTensors) -> Result<Tensor> {
    let per_pixel = (q - &targets.quaternion)?.sqr()?.sum_keepdim(1)?;
    masked_mean(&per_pixel, &object_mask(&targets.label, q.dtype())?)
}

/// Qloss on object pixels: mean of `log(ε + 1 − |q̄·g|)`, with q̄ the normalised prediction.
pub fn qloss(quaternion: &Tensor, targets: &TargetTensors) -> Result<Tensor> {
    qloss_of_label(
        &gather_class_channels(quaternion, &targets.label, 4)?,
        targets,
    )
}

/// [`qloss`] on the `[B, 4, H, W]` quaternions of each pixel's own class.
fn qloss_of_label(q: &Tensor, targets: &TargetTensors) -> Result<Tensor> {
    let dtype = q.dtype();
    let q = normalise_dim1(q)?;
    let dot = (q * &targets.quaternion)?.sum_keepdim(1)?.abs()?;
    let per_pixel = (dot.neg()? + (1.0 + QLOSS_EPSILON))?.log()?;
    masked_mean(&per_pixel, &object_mask(&targets.label, dtype)?)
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

/// Per-point squared distances `[N]` between `points` `[N, 3]` rotated by `r_pred` and by `r_gt`
/// (`[3, 3]`): `‖R̂x − Rx‖²`, or for `symmetric` the SLoss matching `min_x₂ ‖R̂x − Rx₂‖²`.
fn shape_match_sq_distances(
    r_pred: &Tensor,
    r_gt: &Tensor,
    points: &Tensor,
    symmetric: bool,
) -> Result<Tensor> {
    let pred = points.matmul(&r_pred.t()?)?;
    let gt = points.matmul(&r_gt.t()?)?;
    if symmetric {
        let pred_sq = pred.sqr()?.sum_keepdim(1)?;
        let gt_sq = gt.sqr()?.sum_keepdim(1)?.t()?;
        let cross = pred.matmul(&gt.t()?)?;
        (pred_sq.broadcast_add(&gt_sq)? - (cross * 2.0)?)?.min(D::Minus1)
    } else {
        (pred - gt)?.sqr()?.sum(D::Minus1)
    }
}

/// The paper's PLoss, or SLoss when `symmetric`, between rotations `r_pred` and `r_gt` (`[3, 3]`)
/// over `points` `[N, 3]` in metres: `(1/2N) Σ_x ‖R̂x − Rx‖²`, SLoss with the min over x₂
/// ("Losses and Training", PLoss and SLoss equations); no margin.
pub fn shape_match_distance(
    r_pred: &Tensor,
    r_gt: &Tensor,
    points: &Tensor,
    symmetric: bool,
) -> Result<Tensor> {
    let (n, _) = points.dims2()?;
    shape_match_sq_distances(r_pred, r_gt, points, symmetric)?.sum_all()? / (2.0 * n as f64)
}

/// PoseCNN-TF's PLoss/SLoss between rotations `r_pred` and `r_gt` (`[3, 3]`) over `points` `[N, 3]`
/// as given (already rescaled): `Σ_x max(0, d² − margin) / (2N)`, margin
/// [`POSECNN_SHAPE_MATCH_MARGIN`] (`average_distance_loss_op_gpu.cu.cc:152-181`).
pub fn posecnn_shape_match_distance(
    r_pred: &Tensor,
    r_gt: &Tensor,
    points: &Tensor,
    symmetric: bool,
) -> Result<Tensor> {
    let (n, _) = points.dims2()?;
    let d2 = shape_match_sq_distances(r_pred, r_gt, points, symmetric)?;
    (d2 - POSECNN_SHAPE_MATCH_MARGIN)?.relu()?.sum_all()? / (2.0 * n as f64)
}

/// The paper's naive average of one object's dense predictions, "the normalized sum of all
/// quaternions": the raw outputs `class_q` `[4, H, W]` are summed over the pixels where `mask`
/// `[1, H, W]` is 1 and the sum is normalised once → `[4]`.
///
/// Summing before normalising lets longer predictions count more and gives the norms a gradient;
/// normalising every pixel first would not.
fn naive_object_average(class_q: &Tensor, mask: &Tensor) -> Result<Tensor> {
    let sum = class_q.broadcast_mul(mask)?.sum((1, 2))?;
    sum.broadcast_div(&(sum.sqr()?.sum_all()? + NORM_EPSILON)?.sqrt()?)
}

/// Which ShapeMatch form [`shape_match_objects`] computes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum ShapeMatchForm {
    Paper,
    Posecnn,
}

/// The paper's ShapeMatch ([`RotationLoss::ShapeMatch`]) on the naive per-object average, averaged
/// over the objects that have at least one GT pixel; 0 when there is none.
///
/// `quaternion` `[B, 4C, H, W]` raw outputs, `label` `[B, H, W]` u32.
pub fn shape_match_loss(
    quaternion: &Tensor,
    label: &Tensor,
    objects: &[ShapeMatchObject],
) -> Result<Tensor> {
    shape_match_objects(quaternion, label, objects, ShapeMatchForm::Paper)
}

/// PoseCNN's ShapeMatch ([`RotationLoss::ShapeMatchPosecnn`]): each object's points rescaled by
/// [`posecnn_point_scale`] of its `max_extent_m`, the hinge margin
/// [`POSECNN_SHAPE_MATCH_MARGIN`], on the same naive per-object average as [`shape_match_loss`],
/// averaged over the objects that have at least one GT pixel; 0 when there is none.
///
/// Fails when an object with pixels has a `max_extent_m` that is not positive and finite.
pub fn posecnn_shape_match_loss(
    quaternion: &Tensor,
    label: &Tensor,
    objects: &[ShapeMatchObject],
) -> Result<Tensor> {
    shape_match_objects(quaternion, label, objects, ShapeMatchForm::Posecnn)
}

fn shape_match_objects(
    quaternion: &Tensor,
    label: &Tensor,
    objects: &[ShapeMatchObject],
    form: ShapeMatchForm,
) -> Result<Tensor> {
    Ok(shape_match_objects_counted(quaternion, &ClassChannels::All, label, objects, form)?.0)
}

/// [`shape_match_objects`] and the number of objects it averaged over.
///
/// With [`ClassChannels::OfLabel`], `quaternion` holds each pixel's own class: masked by an
/// object's pixels it is that object's class channels.
fn shape_match_objects_counted(
    quaternion: &Tensor,
    class_channels: &ClassChannels,
    label: &Tensor,
    objects: &[ShapeMatchObject],
    form: ShapeMatchForm,
) -> Result<(Tensor, f64)> {
    let (b, channels, _, _) = quaternion.dims4()?;
    let own_class = matches!(class_channels, ClassChannels::OfLabel(_));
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
        let first_channel = if own_class {
            0
        } else {
            4 * object.class_id as usize
        };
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
        let mean = naive_object_average(&class_q, &mask)?;
        per_object.push(shape_match_term(&mean, object, form)?);
    }
    if per_object.is_empty() {
        return Ok((
            Tensor::new(0f32, device)?.to_dtype(quaternion.dtype())?,
            0.0,
        ));
    }
    let n = per_object.len() as f64;
    Ok((Tensor::stack(&per_object, 0)?.mean_all()?, n))
}

/// One object's ShapeMatch term between the prediction `pred` (`[4]`, any norm) and its ground
/// truth, in `form`.
fn shape_match_term(
    pred: &Tensor,
    object: &ShapeMatchObject,
    form: ShapeMatchForm,
) -> Result<Tensor> {
    let device = pred.device();
    let gt_norm = object
        .gt_wxyz
        .iter()
        .map(|v| v * v)
        .sum::<f32>()
        .sqrt()
        .max(f32::MIN_POSITIVE);
    let gt = Tensor::new(&object.gt_wxyz.map(|v| v / gt_norm), device)?.to_dtype(pred.dtype())?;
    let points = object.points.to_dtype(pred.dtype())?;
    let (r_pred, r_gt) = (rotation_from_wxyz(pred)?, rotation_from_wxyz(&gt)?);
    match form {
        ShapeMatchForm::Paper => shape_match_distance(&r_pred, &r_gt, &points, object.symmetric),
        ShapeMatchForm::Posecnn => {
            let extent = object.max_extent_m;
            if !(extent.is_finite() && extent > 0.0) {
                bail!(
                    "shape_match_loss: class {} has max extent {extent} m, not positive",
                    object.class_id
                )
            }
            let scale = f64::from(posecnn_point_scale(extent, object.symmetric));
            posecnn_shape_match_distance(&r_pred, &r_gt, &(points * scale)?, object.symmetric)
        }
    }
}

/// PoseCNN's ShapeMatch on its RoI quaternions (`posecnn-facts.md` §1.4, §3.5): each object's
/// RoI row `roi_quaternion[roi, 4c..4c+4]` (its class's four outputs, the others masked
/// out as `poses_weight` does) is normalised and compared with the ground truth, in the paper's
/// form or PoseCNN's (rescaled points, margin); the mean over the objects with a RoI, which is
/// PoseCNN's division by the RoI count when every RoI has a target (ground-truth RoIs in
/// training). 0 when no object has a RoI.
pub fn roi_shape_match_loss(
    roi_quaternion: &Tensor,
    objects: &[ShapeMatchObject],
    rotation: RotationLoss,
) -> Result<Tensor> {
    Ok(roi_shape_match_loss_counted(roi_quaternion, objects, rotation)?.0)
}

/// [`roi_shape_match_loss`] and the number of objects it averaged over.
fn roi_shape_match_loss_counted(
    roi_quaternion: &Tensor,
    objects: &[ShapeMatchObject],
    rotation: RotationLoss,
) -> Result<(Tensor, f64)> {
    let form = match rotation {
        RotationLoss::ShapeMatch => ShapeMatchForm::Paper,
        RotationLoss::ShapeMatchPosecnn => ShapeMatchForm::Posecnn,
        other => bail!(
            "PoseCNN's RoI head trains with ShapeMatch (paper or PoseCNN form), not {other:?}"
        ),
    };
    let (rois, channels) = roi_quaternion.dims2()?;
    let mut terms = Vec::new();
    for object in objects {
        let Some(roi) = object.roi else { continue };
        let first = 4 * object.class_id as usize;
        if roi >= rois || first + 4 > channels {
            bail!(
                "roi_shape_match_loss: RoI {roi} of class {} is outside {:?}",
                object.class_id,
                roi_quaternion.shape()
            )
        }
        let raw = roi_quaternion.get(roi)?.narrow(0, first, 4)?;
        let unit = raw.broadcast_div(&(raw.sqr()?.sum_all()? + NORM_EPSILON)?.sqrt()?)?;
        terms.push(shape_match_term(&unit, object, form)?);
    }
    if terms.is_empty() {
        let zero = Tensor::new(0f32, roi_quaternion.device())?.to_dtype(roi_quaternion.dtype())?;
        return Ok((zero, 0.0));
    }
    let n = terms.len() as f64;
    Ok((Tensor::stack(&terms, 0)?.mean_all()?, n))
}

/// What each loss term of a batch divides its sum by, without the `1e-10` some add: the pixels
/// (or hard pixels) of the segmentation, `Σ w·3` of the vertex field, and the object pixels (L2,
/// Qloss) or objects with pixels (ShapeMatch) of the rotation.
///
/// Data-parallel training sums these over the processes before the terms are formed, so that
/// each process's term is its share of the global batch's mean and the shares' gradients add up
/// to the gradient of one process training on the whole batch.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct LossCounts {
    /// Pixels of the segmentation mean (every pixel, or the hard ones).
    pub segmentation: f64,
    /// `Σ w·3` of the vertex loss.
    pub vertex: f64,
    /// Object pixels (L2, Qloss) or objects with at least one pixel (ShapeMatch).
    pub rotation: f64,
}

impl LossCounts {
    /// The counts as a flat buffer, in field order, for a reduction.
    pub fn to_array(self) -> [f64; 3] {
        [self.segmentation, self.vertex, self.rotation]
    }

    /// The counts from [`LossCounts::to_array`]'s buffer.
    pub fn from_array([segmentation, vertex, rotation]: [f64; 3]) -> Self {
        Self {
            segmentation,
            vertex,
            rotation,
        }
    }
}

/// The loss terms of one batch, each divided by this batch's own count, before they are put on
/// the counts of a larger batch with [`PartialLosses::over`].
#[derive(Debug, Clone)]
pub struct PartialLosses {
    segmentation: Tensor,
    vertex: Tensor,
    rotation: Tensor,
    counts: LossCounts,
    /// The ε each term added to its count.
    epsilons: [f64; 3],
}

impl PartialLosses {
    /// This batch's counts.
    pub fn counts(&self) -> LossCounts {
        self.counts
    }

    /// The terms as shares of a batch whose counts are `total` (this batch's counts plus those of
    /// the batch's other parts): each term's sum divided by the total count, and the weighted
    /// total. With `total` equal to [`PartialLosses::counts`] the terms are returned unchanged,
    /// bit for bit.
    pub fn over(self, total: &LossCounts, cfg: &LossConfig) -> Result<LossTerms> {
        let local = self.counts.to_array();
        let global = total.to_array();
        let [segmentation, vertex, rotation] = [self.segmentation, self.vertex, self.rotation];
        let mut terms = [segmentation, vertex, rotation];
        for (k, term) in terms.iter_mut().enumerate() {
            if local[k] == global[k] {
                continue;
            }
            let denominator = global[k] + self.epsilons[k];
            if denominator <= 0.0 {
                // Nothing anywhere to average over: every part's term is 0.
                continue;
            }
            *term = (&*term * ((local[k] + self.epsilons[k]) / denominator))?;
        }
        let [segmentation, vertex, rotation] = terms;
        let total = (((&segmentation * cfg.alpha_seg)? + (&vertex * cfg.alpha_trans)?)?
            + (&rotation * cfg.alpha_rot)?)?;
        Ok(LossTerms {
            total,
            segmentation,
            vertex,
            rotation,
        })
    }
}

/// The `k` channels of each pixel's class in `label` of `pred`, which holds the channels
/// `class_channels` says; an own-class `pred` must come from this very label map.
fn own_class_channels(
    pred: &Tensor,
    class_channels: &ClassChannels,
    label: &Tensor,
    k: usize,
) -> Result<Tensor> {
    match class_channels {
        ClassChannels::All => gather_class_channels(pred, label, k),
        ClassChannels::OfLabel(of) => {
            let same = of.id() == label.id()
                || (of.dims() == label.dims()
                    && of.to_dtype(DType::U32)?.flatten_all()?.to_vec1::<u32>()?
                        == label
                            .to_dtype(DType::U32)?
                            .flatten_all()?
                            .to_vec1::<u32>()?);
            if !same {
                bail!(
                    "compute_losses: the output holds the channels of another label map than \
                     the targets'"
                )
            }
            Ok(pred.clone())
        }
    }
}

/// All terms and their weighted total for one batch.
pub fn compute_losses(
    output: &ModelOutput,
    targets: &TargetTensors,
    objects: &[ShapeMatchObject],
    cfg: &LossConfig,
) -> Result<LossTerms> {
    let partial = partial_losses(output, targets, objects, cfg)?;
    let counts = partial.counts();
    partial.over(&counts, cfg)
}

/// The terms of one batch with their counts, for [`PartialLosses::over`]; [`compute_losses`] is
/// `partial_losses` over its own counts.
pub fn partial_losses(
    output: &ModelOutput,
    targets: &TargetTensors,
    objects: &[ShapeMatchObject],
    cfg: &LossConfig,
) -> Result<PartialLosses> {
    let (segmentation, seg_count, seg_epsilon) = match cfg.hard_pixel_threshold {
        Some(threshold) => {
            let (loss, hard) = hard_pixel_segmentation_loss_counted(
                &output.seg_logits,
                &targets.label,
                threshold,
            )?;
            (loss, hard, DENOMINATOR_EPSILON)
        }
        None => (
            segmentation_loss(&output.seg_logits, &targets.label)?,
            targets.label.elem_count() as f64,
            0.0,
        ),
    };
    let own = |pred: &Tensor, k: usize| {
        own_class_channels(pred, &output.class_channels, &targets.label, k)
    };
    let vertex = vertex_loss_of_label(&own(&output.vertex, 3)?, targets, cfg.depth_scale)?;
    let vertex_count = scalar_f64(&(targets.vertex_weight.sum_all()? * 3.0)?)?;
    let object_pixels =
        || -> Result<f64> { scalar_f64(&object_mask(&targets.label, DType::F32)?.sum_all()?) };
    let (rotation, rotation_count, rotation_epsilon) =
        match (&output.quaternion, &output.roi_quaternion) {
            (Some(quaternion), _) => match cfg.rotation {
                RotationLoss::L2 => (
                    l2_rotation_loss_of_label(&own(quaternion, 4)?, targets)?,
                    object_pixels()?,
                    DENOMINATOR_EPSILON,
                ),
                RotationLoss::Qloss => (
                    qloss_of_label(&own(quaternion, 4)?, targets)?,
                    object_pixels()?,
                    DENOMINATOR_EPSILON,
                ),
                RotationLoss::ShapeMatch => {
                    let (loss, n) = shape_match_objects_counted(
                        quaternion,
                        &output.class_channels,
                        &targets.label,
                        objects,
                        ShapeMatchForm::Paper,
                    )?;
                    (loss, n, 0.0)
                }
                RotationLoss::ShapeMatchPosecnn => {
                    let (loss, n) = shape_match_objects_counted(
                        quaternion,
                        &output.class_channels,
                        &targets.label,
                        objects,
                        ShapeMatchForm::Posecnn,
                    )?;
                    (loss, n, 0.0)
                }
            },
            (None, Some(roi_quaternion)) => {
                let (loss, n) =
                    roi_shape_match_loss_counted(roi_quaternion, objects, cfg.rotation)?;
                (loss, n, 0.0)
            }
            (None, None) => bail!(
                "compute_losses: the output has neither dense nor RoI quaternions (set \
                 ModelOutput::roi_quaternion for PoseCNN)"
            ),
        };
    Ok(PartialLosses {
        segmentation,
        vertex,
        rotation,
        counts: LossCounts {
            segmentation: seg_count,
            vertex: vertex_count,
            rotation: rotation_count,
        },
        epsilons: [seg_epsilon, DENOMINATOR_EPSILON, rotation_epsilon],
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::{Device, Var};

    #[test]
    fn rotation_loss_names_parse_print_and_serialise_alike_and_only_shapematch_needs_points() {
        for (loss, name, points) in [
            (RotationLoss::L2, "l2", false),
            (RotationLoss::Qloss, "qloss", false),
            (RotationLoss::ShapeMatch, "shape", true),
            (RotationLoss::ShapeMatchPosecnn, "shape-posecnn", true),
        ] {
            assert_eq!(name.parse::<RotationLoss>().ok(), Some(loss));
            assert_eq!(loss.to_string(), name);
            assert_eq!(
                serde_json::to_string(&loss).ok(),
                Some(format!("\"{name}\""))
            );
            assert_eq!(loss.needs_model_points(), points, "{name}");
        }
        let refused = "Shape".parse::<RotationLoss>().map_err(|e| e.to_string());
        assert!(refused.is_err_and(|e| e.contains("`Shape`") && e.contains("shape-posecnn")));
    }

    /// Two pixels: q_a = 3·(1, 0, 0, 0), the identity, and q_b = (cos 45°, 0, 0, sin 45°), a
    /// quarter turn about z; a third pixel, outside the mask, is far off.
    fn two_pixels() -> Result<(Tensor, Tensor)> {
        let h = std::f64::consts::FRAC_1_SQRT_2;
        // [4, 1, 3]: channel-major, pixels (a, b, outside).
        let q = Tensor::from_vec(
            vec![3.0, h, 5.0, 0.0, 0.0, 5.0, 0.0, 0.0, 0.0, 0.0, h, 5.0],
            (4, 1, 3),
            &Device::Cpu,
        )?;
        let mask = Tensor::from_vec(vec![1.0f64, 1.0, 0.0], (1, 1, 3), &Device::Cpu)?;
        Ok((q, mask))
    }

    #[test]
    fn naive_average_sums_raw_outputs_then_normalises_once() -> Result<()> {
        let (q, mask) = two_pixels()?;
        let got: Vec<f64> = naive_object_average(&q, &mask)?.to_vec1()?;
        // By hand: the raw sum is (3 + 1/√2, 0, 0, 1/√2), normalised once.
        let h = std::f64::consts::FRAC_1_SQRT_2;
        let n = ((3.0 + h) * (3.0 + h) + h * h).sqrt();
        let expected = [(3.0 + h) / n, 0.0, 0.0, h / n];
        for (g, e) in got.iter().zip(expected) {
            assert!((g - e).abs() < 1e-9, "{got:?} vs {expected:?}");
        }
        // It leans to the longer sample: a rotation of 2·atan(h / (3 + h)) ≈ 21.6° about z, less than
        // half of the 45° that normalising every pixel first would give.
        let angle_deg = 2.0 * got[3].atan2(got[0]).to_degrees();
        assert!(
            (angle_deg - 21.598).abs() < 1e-3 && angle_deg < 22.5,
            "{angle_deg}°"
        );
        Ok(())
    }

    #[test]
    fn naive_average_passes_a_gradient_to_the_norms() -> Result<()> {
        let (q, mask) = two_pixels()?;
        let q = Var::from_tensor(&q)?;
        // The z component of the average falls as the identity sample grows: d/d(w_a) < 0.
        let z = naive_object_average(q.as_tensor(), &mask)?.get(3)?;
        let grad = z.backward()?;
        let g: Vec<f64> = grad
            .get(q.as_tensor())
            .expect("the average depends on q")
            .flatten_all()?
            .to_vec1()?;
        assert!(g[0] < -1e-3, "d z / d w_a = {}", g[0]);
        // The masked-out pixel gets no gradient.
        assert!(g[2] == 0.0 && g[11] == 0.0, "{g:?}");
        Ok(())
    }
}
