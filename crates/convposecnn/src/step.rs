//! One training step, shared by `train` and `bench` so that the benchmark times the step that
//! trains: the forward pass, the loss terms, the gradients with the run's warm-up and clipping, and
//! the momentum-SGD update.

use crate::distributed::Collective;
use crate::error::{Error, Result};
use crate::frames::target_tensors;
use crate::network::{Network, model_err, padded};
use candle_core::backprop::GradStore;
use candle_core::{Tensor, Var};
use convposecnn_model::heads::DropoutKeying;
use convposecnn_model::ops::roi_pool::Roi;
use convposecnn_model::{
    Architecture, LossConfig, LossCounts, ModelOutput, SgdMomentum, ShapeMatchObject,
};
use frames::{FrameSource, Sample, TrainingTargets};
use image::RgbImage;

/// Model points used by ShapeMatch per object; PoseCNN uses all 2620, fewer keep CPU steps short.
const SHAPE_MATCH_POINTS: usize = 500;

/// One training or validation example: the network's input image and its targets.
pub(crate) struct Example {
    pub(crate) color: RgbImage,
    pub(crate) targets: TrainingTargets,
}

impl From<Sample> for Example {
    fn from(sample: Sample) -> Self {
        Self {
            color: sample.image,
            targets: sample.targets,
        }
    }
}

/// Loss terms as numbers.
#[derive(Debug, Clone, Copy, Default)]
pub(crate) struct Losses {
    pub(crate) total: f64,
    pub(crate) seg: f64,
    pub(crate) vertex: f64,
    pub(crate) rot: f64,
}

fn scalar(t: &Tensor) -> Result<f64> {
    t.to_dtype(candle_core::DType::F64)
        .and_then(|t| t.to_scalar::<f64>())
        .map_err(model_err("reading a loss"))
}

/// Everything a step needs besides the batch: the network, its losses and its optimiser.
pub(crate) struct Trainer {
    pub(crate) net: Network,
    loss: LossConfig,
    /// Per class id: the ShapeMatch model; empty unless a ShapeMatch loss is used.
    shape_points: Vec<Option<ShapeModel>>,
    /// The trained variables, whose gradients are scaled and clipped together.
    vars: Vec<(String, Var)>,
    pub(crate) optimizer: SgdMomentum,
    /// Steps of linear learning-rate warm-up (0: none).
    warmup_steps: u64,
    /// The global gradient norm is clipped to this (`None`: never).
    max_grad_norm: Option<f64>,
    /// Seed of PoseCNN's RoI jitter in training.
    jitter_seed: u64,
}

/// What one step did.
#[derive(Debug, Clone, Copy)]
pub(crate) struct StepOutcome {
    /// The loss terms of the batch, before the update.
    pub(crate) losses: Losses,
    /// The learning rate of the update.
    pub(crate) lr: f64,
    /// The global gradient norm before warm-up scaling and clipping.
    pub(crate) grad_norm: f64,
}

impl Trainer {
    /// A trainer of `net` with `loss`, updating every trainable variable with `optimizer`.
    pub(crate) fn new(
        net: Network,
        loss: LossConfig,
        shape_points: Vec<Option<ShapeModel>>,
        optimizer: SgdMomentum,
        warmup_steps: u64,
        max_grad_norm: Option<f64>,
        jitter_seed: u64,
    ) -> Self {
        Self {
            vars: convposecnn_model::trainable_vars(&net.varmap, &[]),
            net,
            loss,
            shape_points,
            optimizer,
            warmup_steps,
            max_grad_norm,
            jitter_seed,
        }
    }

    /// One update on `batch`; `done` steps came before it (the warm-up counts from them).
    ///
    /// In a data-parallel run, `batch` is this rank's share of the global batch (its images start
    /// at global position `rank · batch.len()`), the loss terms are shares of the global batch's
    /// and are summed for the outcome, and the update uses the gradients summed over the ranks.
    pub(crate) fn step(
        &mut self,
        batch: &[Example],
        done: u64,
        comm: &dyn Collective,
    ) -> Result<StepOutcome> {
        let lr = self.optimizer.current_learning_rate();
        let dropout = self.net.model.dropout();
        if dropout.keying() != DropoutKeying::WholeBatch {
            dropout.set_keying(DropoutKeying::PerImage {
                first_image: (comm.rank() * batch.len()) as u64,
            });
        }
        let (mut losses, terms, _) = self.losses(batch, Some(done), comm)?;
        if comm.world_size() > 1 {
            let mut sums = [losses.total, losses.seg, losses.vertex, losses.rot];
            comm.sum_f64(&mut sums)?;
            let [total, seg, vertex, rot] = sums;
            losses = Losses {
                total,
                seg,
                vertex,
                rot,
            };
        }
        if !losses.total.is_finite() {
            return Err(Error::invalid(
                "training loss",
                losses.total,
                format!("diverged at step {}; lower --lr", done + 1),
            ));
        }
        let mut grads = terms
            .total
            .backward()
            .map_err(model_err("computing the gradients"))?;
        if comm.world_size() > 1 {
            sum_gradients(&mut grads, &self.vars, comm)?;
        }
        let grad_norm = scale_gradients(
            &mut grads,
            &self.vars,
            done,
            self.warmup_steps,
            self.max_grad_norm,
        )
        .map_err(model_err("scaling the gradients"))?;
        self.optimizer
            .step(&grads)
            .map_err(model_err("updating the weights"))?;
        Ok(StepOutcome {
            losses,
            lr,
            grad_norm,
        })
    }

    /// The loss terms of `batch` and the network's output; `training_step` is `Some(step)` in
    /// training (dropout on, and PoseCNN's RoIs jittered by a generator keyed by the step, so a
    /// resumed run draws the same boxes) and `None` in validation.
    ///
    /// Each term divides by its count summed over `comm`'s ranks, so that on each rank it is that
    /// rank's share of the global batch's term.
    pub(crate) fn losses(
        &self,
        batch: &[Example],
        training_step: Option<u64>,
        comm: &dyn Collective,
    ) -> Result<(Losses, convposecnn_model::LossTerms, ModelOutput)> {
        let train = training_step.is_some();
        let images: Vec<&RgbImage> = batch.iter().map(|e| &e.color).collect();
        let (pw, ph) = images.first().map_or((0, 0), |i| {
            (padded(i.width() as usize), padded(i.height() as usize))
        });
        let targets: Vec<&TrainingTargets> = batch.iter().map(|e| &e.targets).collect();
        let tt = target_tensors(&targets, pw, ph, &self.net.device)?;
        // Training computes the vertex and quaternion heads at the ground-truth classes only,
        // all the losses read; validation keeps the dense output for its segmentation IoU.
        let mut out = if train {
            self.net.forward_for_label(&images, &tt.label, train)?
        } else {
            self.net.forward(&images, train)?
        };
        let roi_head = self.net.model.architecture() == Architecture::PoseCnn;
        let mut rois = Vec::new();
        let mut jitter = training_step.map(|step| roi_jitter_rng(self.jitter_seed, step));
        let mut objects = Vec::new();
        if self.loss.rotation.needs_model_points() {
            for (i, e) in batch.iter().enumerate() {
                for o in &e.targets.objects {
                    let Some(Some(model)) = self.shape_points.get(o.class_id.index()) else {
                        continue;
                    };
                    // PoseCNN's prediction is its RoI's: objects without pixels have none.
                    let roi = match (roi_head, o.bbox_px) {
                        (false, _) => None,
                        (true, None) => continue,
                        (true, Some(b)) => {
                            rois.push(training_roi(i, b, jitter.as_mut()));
                            Some(rois.len() - 1)
                        }
                    };
                    objects.push(ShapeMatchObject {
                        batch_index: i,
                        class_id: u32::from(o.class_id.0),
                        gt_wxyz: o.wxyz,
                        points: model.points.clone(),
                        max_extent_m: model.max_extent_m,
                        symmetric: model.symmetric,
                        roi,
                    });
                }
            }
        }
        if roi_head {
            let features = out.features.as_ref().ok_or_else(|| Error::Run {
                path: std::path::PathBuf::from("(network)"),
                reason: "a PoseCNN forward pass returned no features".to_string(),
            })?;
            out.roi_quaternion = Some(
                self.net
                    .model
                    .roi_quaternions(features, &rois, train)
                    .map_err(model_err("running the RoI head"))?,
            );
        }
        let partial = convposecnn_model::partial_losses(&out, &tt, &objects, &self.loss)
            .map_err(model_err("computing the losses"))?;
        let mut counts = partial.counts().to_array();
        comm.sum_f64(&mut counts)?;
        let terms = partial
            .over(&LossCounts::from_array(counts), &self.loss)
            .map_err(model_err("computing the losses"))?;
        let losses = Losses {
            total: scalar(&terms.total)?,
            seg: scalar(&terms.segmentation)?,
            vertex: scalar(&terms.vertex)?,
            rot: scalar(&terms.rotation)?,
        };
        Ok((losses, terms, out))
    }
}

/// The largest shift of a ground-truth RoI's corner in training, as a fraction of the box's
/// width (x) or height (y). PoseCNN-TF trains its RoI head on the Hough layer's RoIs
/// (`posecnn-facts.md` §1.4); training on ground-truth boxes is this project's departure, and
/// the jitter (uniform, independent per corner) keeps the head from learning exact boxes that
/// the Hough layer's boxes never are.
pub(crate) const ROI_JITTER_FRACTION: f32 = 0.05;

/// The generator of one training step's RoI jitter.
fn roi_jitter_rng(seed: u64, step: u64) -> rand::rngs::StdRng {
    use rand::SeedableRng;
    rand::rngs::StdRng::seed_from_u64(
        seed ^ step.wrapping_add(1).wrapping_mul(0x9E37_79B9_7F4A_7C15),
    )
}

/// The RoI of image `batch` for the ground-truth box `b` (`[x1, y1, x2, y2]`, inclusive pixel
/// corners), each corner moved by up to [`ROI_JITTER_FRACTION`] of the box's size when `jitter`
/// is given.
fn training_roi(batch: usize, b: [f32; 4], mut jitter: Option<&mut rand::rngs::StdRng>) -> Roi {
    use rand::Rng;
    let [x1, y1, x2, y2] = b;
    let (w, h) = (x2 - x1 + 1.0, y2 - y1 + 1.0);
    let mut shift = |size: f32| -> f32 {
        match jitter.as_deref_mut() {
            Some(rng) => rng.random_range(-ROI_JITTER_FRACTION..=ROI_JITTER_FRACTION) * size,
            None => 0.0,
        }
    };
    let (dx1, dy1, dx2, dy2) = (shift(w), shift(h), shift(w), shift(h));
    Roi {
        batch,
        x1: x1 + dx1,
        y1: y1 + dy1,
        x2: x2 + dx2,
        y2: y2 + dy2,
    }
}

/// What ShapeMatch needs of one object.
pub(crate) struct ShapeModel {
    /// Up to [`SHAPE_MATCH_POINTS`] evenly spaced model points `[N, 3]`, in metres (the PoseCNN
    /// variant of the loss rescales them itself).
    points: Tensor,
    /// The largest of the dataset's extents (YCB-Video's `extents.txt`, BOP's bounding box).
    max_extent_m: f32,
    /// Whether SLoss replaces PLoss (the dataset's symmetric objects).
    symmetric: bool,
}

impl ShapeModel {
    /// A model of `points` (`[N, 3]`, metres).
    pub(crate) fn new(points: Tensor, max_extent_m: f32, symmetric: bool) -> Self {
        Self {
            points,
            max_extent_m,
            symmetric,
        }
    }
}

/// The ShapeMatch models of every class of `dataset`, indexed by class id (0, background, none).
pub(crate) fn shape_points(
    dataset: &dyn FrameSource,
    net: &Network,
) -> Result<Vec<Option<ShapeModel>>> {
    let objects = dataset.objects();
    let mut out = vec![None];
    for model in dataset.models()? {
        let Some(object) = objects.get(model.class_id) else {
            continue;
        };
        let stride = model.points.len().div_ceil(SHAPE_MATCH_POINTS).max(1);
        let flat: Vec<f32> = model
            .points
            .iter()
            .step_by(stride)
            .flat_map(|p| [p.x, p.y, p.z])
            .collect();
        let n = flat.len() / 3;
        out.push(Some(ShapeModel {
            points: Tensor::from_vec(flat, (n, 3), &net.device)
                .map_err(model_err("building model points"))?,
            max_extent_m: object.extents_m.into_iter().fold(0.0f64, f64::max) as f32,
            symmetric: object.symmetric,
        }));
    }
    Ok(out)
}

/// Replaces every trained variable's gradient by its sum over `comm`'s ranks: the gradients are
/// flattened in `vars`' order into one buffer (zeros for a variable without one), summed in one
/// collective call and split back.
fn sum_gradients(
    grads: &mut GradStore,
    vars: &[(String, Var)],
    comm: &dyn Collective,
) -> Result<()> {
    let err = |e: candle_core::Error| model_err("summing the gradients")(e);
    if vars.first().is_some_and(|(_, v)| !v.device().is_cpu()) {
        // On a GPU: one fused device buffer, summed where it lives when the group can.
        let parts = vars
            .iter()
            .map(|(_, var)| match grads.get(var.as_tensor()) {
                Some(g) => g.to_dtype(candle_core::DType::F32)?.flatten_all(),
                None => Tensor::zeros(var.elem_count(), candle_core::DType::F32, var.device()),
            })
            .collect::<candle_core::Result<Vec<_>>>()
            .map_err(err)?;
        let fused = Tensor::cat(&parts, 0).map_err(err)?;
        if let Some(sum) = comm.sum_device_tensor(&fused)? {
            let mut offset = 0;
            for (_, var) in vars {
                let n = var.elem_count();
                let g = sum
                    .narrow(0, offset, n)
                    .and_then(|g| g.reshape(var.shape()))
                    .and_then(|g| g.to_dtype(var.dtype()))
                    .map_err(err)?;
                grads.insert(var.as_tensor(), g);
                offset += n;
            }
            return Ok(());
        }
    }
    let total: usize = vars.iter().map(|(_, v)| v.elem_count()).sum();
    let mut fused = Vec::with_capacity(total);
    for (_, var) in vars {
        match grads.get(var.as_tensor()) {
            Some(g) => fused.extend(
                g.to_dtype(candle_core::DType::F32)
                    .and_then(|g| g.flatten_all())
                    .and_then(|g| g.to_vec1::<f32>())
                    .map_err(&err)?,
            ),
            None => fused.resize(fused.len() + var.elem_count(), 0.0),
        }
    }
    comm.sum_f32(&mut fused)?;
    let mut offset = 0;
    for (_, var) in vars {
        let n = var.elem_count();
        let g = Tensor::from_slice(&fused[offset..offset + n], var.shape(), var.device())
            .and_then(|g| g.to_dtype(var.dtype()))
            .map_err(&err)?;
        grads.insert(var.as_tensor(), g);
        offset += n;
    }
    Ok(())
}

/// Scales `grads` by the run's warm-up factor at `step` and clips them to its `max_grad_norm`,
/// when it has them; returns the unscaled global norm.
fn scale_gradients(
    grads: &mut GradStore,
    vars: &[(String, Var)],
    step: u64,
    warmup_steps: u64,
    max_grad_norm: Option<f64>,
) -> candle_core::Result<f64> {
    let mut squares = 0.0;
    for (_, var) in vars {
        if let Some(g) = grads.get(var.as_tensor()) {
            squares += g
                .sqr()?
                .sum_all()?
                .to_dtype(candle_core::DType::F64)?
                .to_scalar::<f64>()?;
        }
    }
    let norm = squares.sqrt();
    let warm_up = if warmup_steps > 0 {
        ((step + 1) as f64 / warmup_steps as f64).min(1.0)
    } else {
        1.0
    };
    let clip = match max_grad_norm {
        Some(max) if norm > max => max / norm,
        _ => 1.0,
    };
    let factor = warm_up * clip;
    if factor < 1.0 {
        for (_, var) in vars {
            if let Some(g) = grads.remove(var.as_tensor()) {
                grads.insert(var.as_tensor(), (g * factor)?);
            }
        }
    }
    Ok(norm)
}
