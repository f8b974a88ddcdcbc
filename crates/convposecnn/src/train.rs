//! `convposecnn train`: the training loop with a JSONL log, periodic validation, early stopping and
//! atomic checkpoints that resume exactly.
//!
//! Resuming is exact because every source of randomness is a function of the seed and the step:
//! the frames of step s are drawn from a generator seeded by (seed, s), the dropout masks are counted
//! and restored, and the optimiser's momentum is part of the checkpoint.

use crate::atomic::{write_atomic, write_json_atomic};
use crate::error::{Error, Result};
use crate::frames::{load_frame, target_tensors};
use crate::network::{
    BEST_FILE, CHECKPOINT_FILE, Network, device, fields_from_output, model_config, model_err,
    padded,
};
use crate::options::{Preset, RotLoss, TrainOptions};
use crate::progress::Progress;
use candle_core::backprop::GradStore;
use candle_core::{Tensor, Var};
use convposecnn_model::{
    LossConfig, ModelOutput, RotationLoss, SgdConfig, SgdMomentum, ShapeMatchObject,
};
use image::RgbImage;
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use serde::{Deserialize, Serialize};
use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::Instant;
use ycb_data::{Dataset, FrameId, TrainingTargets};

/// The run's configuration, `run.json`; a resumed run takes everything but `iters` from here.
pub const RUN_FILE: &str = "run.json";
/// The training state besides the checkpoint: dropout counter, best validation loss, patience.
pub const STATE_FILE: &str = "train_state.json";
/// The state of the checkpoint before the current one, so that a run killed between writing the
/// state and writing its checkpoint still finds the state that matches the checkpoint on disk.
pub const PREVIOUS_STATE_FILE: &str = "train_state.prev.json";
/// One JSON object per logged iteration and per validation.
pub const LOG_FILE: &str = "train.jsonl";
/// Momentum of SGD (PoseCNN: 0.9).
const MOMENTUM: f64 = 0.9;
/// L2 weight decay (PoseCNN `WEIGHT_REG`: 1e-4).
const WEIGHT_DECAY: f64 = 1e-4;
/// The learning rate falls by this factor every `lr_step` steps (PoseCNN: 0.1 every 80k of 160k).
const LR_GAMMA: f64 = 0.1;
/// Steps over which the gradient scale rises linearly to 1: a learning-rate warm-up, without which the
/// first updates from random initialisation are large enough to kill the segmentation score's ReLU.
const WARMUP_STEPS: u64 = 100;
/// The global gradient norm is clipped to this before each update: a guard against rare spikes, well
/// above the norms of ordinary steps (about 1 to 10 for the small preset from random initialisation).
const MAX_GRAD_NORM: f64 = 100.0;
/// Model points used by ShapeMatch per object; PoseCNN uses all 2620, fewer keep CPU steps short.
const SHAPE_MATCH_POINTS: usize = 500;

/// `run.json`: what a run was started with.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RunConfig {
    /// The dataset root trained on.
    pub data: PathBuf,
    /// Network size.
    pub preset: Preset,
    /// Integer downsampling factor of the frames.
    pub downsample: u32,
    /// Orientation loss.
    pub rot_loss: RotLoss,
    /// Base learning rate.
    pub lr: f64,
    /// Hard-pixel threshold of the segmentation loss (`None`: every pixel, as PoseCNN-TF).
    #[serde(default)]
    pub seg_hard_threshold: Option<f64>,
    /// Steps between learning-rate drops by a factor 0.1 (`u64::MAX`: never).
    pub lr_step: u64,
    /// Images per batch.
    pub batch: usize,
    /// Seed of everything random.
    pub seed: u64,
    /// Training image set.
    pub train_split: String,
    /// Validation image set.
    pub val_split: String,
    /// Probability of a `data_syn/` frame.
    pub syn_ratio: f64,
    /// Validation period in steps (0: at the end only).
    pub val_every: u64,
    /// Validation frames.
    pub val_frames: usize,
    /// Validations without improvement before stopping (0: never).
    pub patience: u32,
    /// Checkpoint period in steps.
    pub checkpoint_every: u64,
}

/// `train_state.json`: everything besides weights and optimiser that an exact resume needs.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TrainState {
    /// Steps taken; equals the checkpoint's step.
    pub step: u64,
    /// Dropout masks drawn so far.
    pub dropout_calls: u64,
    /// The lowest validation loss so far and its step.
    pub best_val_loss: Option<(f64, u64)>,
    /// Validations in a row without improvement.
    pub bad_validations: u32,
    /// Whether early stopping ended the run.
    pub stopped_early: bool,
}

/// One line of `train.jsonl`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "lowercase")]
pub enum LogLine {
    /// A training step (after the update).
    Train {
        /// The step just completed (1-based).
        step: u64,
        /// Total loss.
        loss: f64,
        /// Segmentation term.
        seg: f64,
        /// Vertex term.
        vertex: f64,
        /// Rotation term.
        rot: f64,
        /// Learning rate used.
        lr: f64,
        /// Global gradient norm before warm-up scaling and clipping.
        grad_norm: f64,
    },
    /// A validation pass.
    Val {
        /// Steps completed when it ran.
        step: u64,
        /// Mean total loss over the validation frames.
        loss: f64,
        /// Mean segmentation term.
        seg: f64,
        /// Mean vertex term.
        vertex: f64,
        /// Mean rotation term.
        rot: f64,
        /// Class-wise mean IoU of the predicted segmentation over the object classes in the
        /// validation frames (`None` when they show no object).
        #[serde(default)]
        seg_iou: Option<f64>,
    },
}

/// What a training run did.
#[derive(Debug, Clone)]
pub struct TrainSummary {
    /// The run folder.
    pub out: PathBuf,
    /// The step the run started from (0 unless resumed).
    pub start_step: u64,
    /// The step reached.
    pub step: u64,
    /// The last training loss, if any step ran.
    pub last_loss: Option<f64>,
    /// The lowest validation loss and its step.
    pub best_val_loss: Option<(f64, u64)>,
    /// Whether early stopping ended the run.
    pub stopped_early: bool,
    /// Whether the time limit ended this invocation before `iters` (resume to continue).
    pub timed_out: bool,
    /// Seconds spent in this invocation's steps.
    pub seconds: f64,
    /// Size of the checkpoint file in bytes.
    pub checkpoint_bytes: u64,
}

impl std::fmt::Display for TrainSummary {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let steps = self.step - self.start_step;
        write!(
            f,
            "trained steps {}..{} in {:.1} s",
            self.start_step, self.step, self.seconds
        )?;
        if steps > 0 && self.seconds > 0.0 {
            write!(f, " ({:.2} it/s)", steps as f64 / self.seconds)?;
        }
        if let Some(l) = self.last_loss {
            write!(f, ", last loss {l:.4}")?;
        }
        if let Some((l, s)) = self.best_val_loss {
            write!(f, ", best validation loss {l:.4} at step {s}")?;
        }
        if self.stopped_early {
            write!(f, ", stopped early")?;
        }
        if self.timed_out {
            write!(f, ", stopped at the time limit (--resume continues)")?;
        }
        write!(
            f,
            "\ncheckpoint: {} ({:.1} MiB)",
            self.out.join(CHECKPOINT_FILE).display(),
            self.checkpoint_bytes as f64 / (1024.0 * 1024.0)
        )
    }
}

/// Reads a run folder's `run.json`.
pub fn read_run_config(run: &Path) -> Result<RunConfig> {
    read_json(&run.join(RUN_FILE))
}

fn read_json<T: serde::de::DeserializeOwned>(path: &Path) -> Result<T> {
    let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
    serde_json::from_str(&text).map_err(|source| Error::Json {
        path: path.to_path_buf(),
        source,
    })
}

fn rotation_loss(r: RotLoss) -> RotationLoss {
    match r {
        RotLoss::L2 => RotationLoss::L2,
        RotLoss::Qloss => RotationLoss::Qloss,
        RotLoss::Shape => RotationLoss::ShapeMatch,
    }
}

/// The generator of step `step`: independent of every other step, so that a resumed run draws the same frames.
fn step_rng(seed: u64, step: u64) -> StdRng {
    StdRng::seed_from_u64(seed ^ step.wrapping_mul(0x9e37_79b9_7f4a_7c15).rotate_left(17))
}

/// One loaded training example.
struct Example {
    color: RgbImage,
    targets: TrainingTargets,
}

/// The frame ids a run samples from.
#[derive(Clone)]
struct Sampler {
    dataset: Dataset,
    train: Vec<FrameId>,
    synthetic: Vec<FrameId>,
    syn_ratio: f64,
    batch: usize,
    seed: u64,
    downsample: u32,
    /// Pictures composited behind synthetic frames; a random solid colour when empty.
    backgrounds: std::sync::Arc<Vec<RgbImage>>,
}

/// Decodes every JPG/PNG picture of a folder, in name order.
fn load_backgrounds(dir: &Path) -> Result<Vec<RgbImage>> {
    let mut paths: Vec<PathBuf> = std::fs::read_dir(dir)
        .map_err(|e| Error::io(dir, e))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| {
            p.extension()
                .and_then(|e| e.to_str())
                .is_some_and(|e| matches!(e.to_ascii_lowercase().as_str(), "png" | "jpg" | "jpeg"))
        })
        .collect();
    paths.sort();
    if paths.is_empty() {
        return Err(Error::Run {
            path: dir.to_path_buf(),
            reason: "holds no .png, .jpg or .jpeg background pictures".into(),
        });
    }
    paths
        .iter()
        .map(|p| {
            image::open(p)
                .map(|i| i.to_rgb8())
                .map_err(|source| Error::Image {
                    path: p.clone(),
                    source,
                })
        })
        .collect()
}

impl Sampler {
    /// The frames of step `step`: each is synthetic with probability `syn_ratio` (when there are any).
    fn ids(&self, step: u64) -> Vec<FrameId> {
        let mut rng = step_rng(self.seed, step);
        (0..self.batch)
            .map(|_| {
                let synthetic = !self.synthetic.is_empty() && rng.random::<f64>() < self.syn_ratio;
                let pool = if synthetic || self.train.is_empty() {
                    &self.synthetic
                } else {
                    &self.train
                };
                pool[rng.random_range(0..pool.len())]
            })
            .collect()
    }

    /// Loads the batch of `step`; synthetic frames get a random background picture (or a random solid
    /// colour) where their alpha is 0.
    fn load(&self, step: u64) -> Result<Vec<Example>> {
        let mut rng = step_rng(self.seed ^ 0x5bd1_e995, step);
        self.ids(step)
            .iter()
            .map(|id| {
                let frame = load_frame(&self.dataset, id, self.downsample)?;
                let targets = frame.targets()?;
                let mut color = frame.color.clone();
                if let Some(alpha) = &frame.alpha {
                    let background = if self.backgrounds.is_empty() {
                        let fill = image::Rgb([
                            rng.random::<u8>(),
                            rng.random::<u8>(),
                            rng.random::<u8>(),
                        ]);
                        RgbImage::from_pixel(color.width(), color.height(), fill)
                    } else {
                        let pick = &self.backgrounds[rng.random_range(0..self.backgrounds.len())];
                        image::imageops::resize(
                            pick,
                            color.width(),
                            color.height(),
                            image::imageops::FilterType::Triangle,
                        )
                    };
                    for ((p, a), b) in color.pixels_mut().zip(alpha).zip(background.pixels()) {
                        if *a == 0 {
                            *p = *b;
                        }
                    }
                }
                Ok(Example { color, targets })
            })
            .collect()
    }
}

/// Loads batches `start..end` on a background thread, two ahead, so that steps do not wait on PNG decoding.
fn prefetch(
    sampler: Sampler,
    start: u64,
    end: u64,
) -> std::sync::mpsc::Receiver<Result<Vec<Example>>> {
    let (tx, rx) = std::sync::mpsc::sync_channel(2);
    std::thread::spawn(move || {
        for step in start..end {
            if tx.send(sampler.load(step)).is_err() {
                break;
            }
        }
    });
    rx
}

/// Loss terms as numbers.
#[derive(Debug, Clone, Copy, Default)]
struct Losses {
    total: f64,
    seg: f64,
    vertex: f64,
    rot: f64,
}

/// At most `n` of `ids`, evenly spaced through the list, so that a small validation subset
/// spans the split's videos instead of the first frames of the first one.
fn evenly_spaced<T: Clone>(ids: &[T], n: usize) -> Vec<T> {
    if n >= ids.len() {
        return ids.to_vec();
    }
    (0..n).map(|i| ids[i * ids.len() / n].clone()).collect()
}

fn scalar(t: &Tensor) -> Result<f64> {
    t.to_dtype(candle_core::DType::F64)
        .and_then(|t| t.to_scalar::<f64>())
        .map_err(model_err("reading a loss"))
}

/// Everything a step needs besides the batch.
struct Trainer {
    net: Network,
    loss: LossConfig,
    /// Per class id: ShapeMatch points `[N, 3]`, scaled; empty unless ShapeMatch is used.
    shape_points: Vec<Option<Tensor>>,
}

impl Trainer {
    fn losses(
        &self,
        batch: &[Example],
        train: bool,
    ) -> Result<(Losses, convposecnn_model::LossTerms, ModelOutput)> {
        let images: Vec<&RgbImage> = batch.iter().map(|e| &e.color).collect();
        let out = self.net.forward(&images, train)?;
        let (pw, ph) = images.first().map_or((0, 0), |i| {
            (padded(i.width() as usize), padded(i.height() as usize))
        });
        let targets: Vec<&TrainingTargets> = batch.iter().map(|e| &e.targets).collect();
        let tt = target_tensors(&targets, pw, ph, &self.net.device)?;
        let mut objects = Vec::new();
        if self.loss.rotation == RotationLoss::ShapeMatch {
            for (i, e) in batch.iter().enumerate() {
                for o in &e.targets.objects {
                    if let Some(Some(points)) = self.shape_points.get(o.class_id.index()) {
                        objects.push(ShapeMatchObject {
                            batch_index: i,
                            class_id: u32::from(o.class_id.0),
                            gt_wxyz: o.wxyz,
                            points: points.clone(),
                            symmetric: o.class_id.is_symmetric(),
                        });
                    }
                }
            }
        }
        let terms = convposecnn_model::compute_losses(&out, &tt, &objects, &self.loss)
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

/// The ShapeMatch point tensors of every class: up to [`SHAPE_MATCH_POINTS`] evenly spaced model points, scaled as PoseCNN does.
fn shape_points(dataset: &Dataset, net: &Network) -> Result<Vec<Option<Tensor>>> {
    let mut out = vec![None];
    for model in dataset.models()? {
        let stride = model.points.len().div_ceil(SHAPE_MATCH_POINTS).max(1);
        let max_extent = model.extents_m.iter().copied().fold(0.0f32, f32::max);
        let scale =
            convposecnn_model::loss::posecnn_point_scale(max_extent, model.class_id.is_symmetric());
        let flat: Vec<f32> = model
            .points
            .iter()
            .step_by(stride)
            .flat_map(|p| [p.x * scale, p.y * scale, p.z * scale])
            .collect();
        let n = flat.len() / 3;
        out.push(Some(
            Tensor::from_vec(flat, (n, 3), &net.device)
                .map_err(model_err("building model points"))?,
        ));
    }
    Ok(out)
}

/// Appends lines to the JSONL log (each line is complete before the next is written).
fn append_log(path: &Path, line: &LogLine) -> Result<()> {
    let mut file = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(path)
        .map_err(|e| Error::io(path, e))?;
    let mut text = serde_json::to_string(line).map_err(|source| Error::Json {
        path: path.to_path_buf(),
        source,
    })?;
    text.push('\n');
    file.write_all(text.as_bytes())
        .map_err(|e| Error::io(path, e))
}

/// Reads the JSONL log.
pub fn read_log(path: &Path) -> Result<Vec<LogLine>> {
    let text = match std::fs::read_to_string(path) {
        Ok(t) => t,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(Vec::new()),
        Err(e) => return Err(Error::io(path, e)),
    };
    text.lines()
        .filter(|l| !l.trim().is_empty())
        .map(|l| {
            serde_json::from_str(l).map_err(|source| Error::Json {
                path: path.to_path_buf(),
                source,
            })
        })
        .collect()
}

/// Drops log lines written after the checkpoint's step (an interrupted run logs ahead of its last checkpoint).
fn truncate_log(path: &Path, step: u64) -> Result<()> {
    let kept: Vec<LogLine> = read_log(path)?
        .into_iter()
        .filter(|l| match l {
            LogLine::Train { step: s, .. } | LogLine::Val { step: s, .. } => *s <= step,
        })
        .collect();
    let mut text = String::new();
    for l in &kept {
        text.push_str(&serde_json::to_string(l).map_err(|source| Error::Json {
            path: path.to_path_buf(),
            source,
        })?);
        text.push('\n');
    }
    write_atomic(path, text.as_bytes())
}

/// Trains as `opts` says; see the module docs for the run folder's files.
pub fn train(opts: &TrainOptions, progress: &mut dyn Progress) -> Result<TrainSummary> {
    let run = opts.out.as_path();
    let checkpoint_path = run.join(CHECKPOINT_FILE);
    let config = if opts.resume {
        let mut c = read_run_config(run)?;
        if !checkpoint_path.is_file() {
            return Err(Error::Run {
                path: run.to_path_buf(),
                reason: format!("--resume needs {CHECKPOINT_FILE} here"),
            });
        }
        c.data = opts.data.clone();
        c
    } else {
        if checkpoint_path.exists() {
            return Err(Error::Run {
                path: run.to_path_buf(),
                reason: "already holds a run; pass --resume to continue it or choose another --out"
                    .into(),
            });
        }
        check_options(opts)?;
        RunConfig {
            data: opts.data.clone(),
            preset: opts.preset,
            downsample: opts.downsample,
            rot_loss: opts.rot_loss,
            lr: opts.lr,
            seg_hard_threshold: opts.seg_hard_threshold,
            lr_step: opts.lr_step.unwrap_or(u64::MAX),
            batch: opts.batch,
            seed: opts.seed,
            train_split: opts.train_split.clone(),
            val_split: opts.val_split.clone(),
            syn_ratio: opts.syn_ratio,
            val_every: opts.val_every,
            val_frames: opts.val_frames,
            patience: opts.patience,
            checkpoint_every: opts.checkpoint_every,
        }
    };
    let dataset = Dataset::open(&config.data)?;
    let train_ids = dataset.image_set(&config.train_split)?;
    let synthetic = if config.syn_ratio > 0.0 {
        dataset.synthetic_frames()?
    } else {
        Vec::new()
    };
    if train_ids.is_empty() && synthetic.is_empty() {
        return Err(Error::invalid(
            "training set",
            &config.train_split,
            "lists no frames and there is no data_syn/",
        ));
    }
    let val_ids = evenly_spaced(&dataset.image_set(&config.val_split)?, config.val_frames);

    // Loaded before anything is written: a bad validation frame leaves no run folder behind.
    let val_batches: Vec<Example> = {
        let sampler_val = Sampler {
            dataset: dataset.clone(),
            train: Vec::new(),
            synthetic: Vec::new(),
            syn_ratio: 0.0,
            batch: 1,
            seed: config.seed,
            downsample: config.downsample,
            backgrounds: std::sync::Arc::new(Vec::new()),
        };
        val_ids
            .iter()
            .map(|id| {
                let frame = load_frame(&sampler_val.dataset, id, config.downsample)?;
                Ok(Example {
                    targets: frame.targets()?,
                    color: frame.color,
                })
            })
            .collect::<Result<_>>()?
    };

    let dev = device(opts.device)?;
    let net = Network::new(&model_config(config.preset), &dev, config.seed)?;
    let sgd = SgdConfig {
        learning_rate: config.lr,
        momentum: MOMENTUM,
        weight_decay: WEIGHT_DECAY,
        lr_step: config.lr_step,
        lr_gamma: LR_GAMMA,
    };
    let vars = convposecnn_model::trainable_vars(&net.varmap, &[]);
    let mut optimizer = SgdMomentum::new(vars.clone(), sgd);
    let log_path = run.join(LOG_FILE);
    let state_path = run.join(STATE_FILE);
    let mut state = if opts.resume {
        let step = net.load_checkpoint(&checkpoint_path, Some(&mut optimizer))?;
        crate::atomic::remove_interrupted_writes(run)?;
        let previous_path = run.join(PREVIOUS_STATE_FILE);
        let matching = [&state_path, &previous_path]
            .into_iter()
            .filter(|p| p.is_file())
            .map(|p| read_json::<TrainState>(p))
            .collect::<Result<Vec<_>>>()?
            .into_iter()
            .find(|s| s.step == step);
        let Some(state) = matching else {
            return Err(Error::Run {
                path: state_path,
                reason: format!("holds no training state for the checkpoint's step {step}"),
            });
        };
        net.model.dropout().set_calls(state.dropout_calls);
        truncate_log(&log_path, step)?;
        state
    } else {
        if let Some(path) = &opts.vgg16 {
            net.load_vgg16(path)?;
        }
        std::fs::create_dir_all(run).map_err(|e| Error::io(run, e))?;
        write_json_atomic(&run.join(RUN_FILE), &config)?;
        write_atomic(&log_path, b"")?;
        TrainState {
            step: 0,
            dropout_calls: 0,
            best_val_loss: None,
            bad_validations: 0,
            stopped_early: false,
        }
    };
    let start_step = state.step;
    let trainer = Trainer {
        shape_points: if config.rot_loss == RotLoss::Shape {
            shape_points(&dataset, &net)?
        } else {
            Vec::new()
        },
        loss: LossConfig {
            hard_pixel_threshold: config.seg_hard_threshold,
            ..LossConfig::paper(rotation_loss(config.rot_loss))
        },
        net,
    };
    let save =
        |state: &mut TrainState, trainer: &Trainer, optimizer: &SgdMomentum| -> Result<u64> {
            state.dropout_calls = trainer.net.model.dropout().calls();
            // Order matters for a kill at any point: the old state moves aside, the new state is
            // written, then the checkpoint; the state matching the checkpoint on disk always exists.
            if state_path.is_file() {
                let previous = run.join(PREVIOUS_STATE_FILE);
                std::fs::rename(&state_path, &previous).map_err(|e| Error::io(&previous, e))?;
            }
            write_json_atomic(&state_path, state)?;
            trainer
                .net
                .save_checkpoint(&checkpoint_path, Some(optimizer), state.step)
        };
    let mut checkpoint_bytes = save(&mut state, &trainer, &optimizer)?;
    let end = opts.iters;
    let sampler = Sampler {
        dataset,
        train: train_ids,
        synthetic,
        syn_ratio: config.syn_ratio,
        batch: config.batch,
        seed: config.seed,
        downsample: config.downsample,
        backgrounds: std::sync::Arc::new(match &opts.backgrounds {
            Some(dir) => load_backgrounds(dir)?,
            None => Vec::new(),
        }),
    };
    let started = Instant::now();
    let mut last_loss = None;
    let mut timed_out = false;
    let mut val_note = String::new();
    if state.step < end && !state.stopped_early {
        let batches = prefetch(sampler, state.step, end);
        progress.start("train", end);
        progress.update(state.step, "");
        for batch in batches.iter() {
            let batch = batch?;
            let lr = optimizer.current_learning_rate();
            let (losses, terms, _) = trainer.losses(&batch, true)?;
            if !losses.total.is_finite() {
                return Err(Error::invalid(
                    "training loss",
                    losses.total,
                    format!("diverged at step {}; lower --lr", state.step + 1),
                ));
            }
            let (grads, grad_norm) = scaled_gradients(&terms.total, &vars, state.step)
                .map_err(model_err("computing the gradients"))?;
            optimizer
                .step(&grads)
                .map_err(model_err("updating the weights"))?;
            state.step += 1;
            last_loss = Some(losses.total);
            append_log(
                &log_path,
                &LogLine::Train {
                    step: state.step,
                    loss: losses.total,
                    seg: losses.seg,
                    vertex: losses.vertex,
                    rot: losses.rot,
                    lr,
                    grad_norm,
                },
            )?;
            progress.update(
                state.step,
                &format!(
                    "loss {:.4} seg {:.4} vertex {:.4} rot {:.4}{val_note}",
                    losses.total, losses.seg, losses.vertex, losses.rot
                ),
            );
            let out_of_time = opts
                .time_limit
                .is_some_and(|limit| started.elapsed() >= limit);
            let last = state.step == end || out_of_time;
            let validate_now = last || (config.val_every > 0 && state.step % config.val_every == 0);
            if validate_now && !val_batches.is_empty() {
                let (v, seg_iou) = validate(&trainer, &val_batches)?;
                append_log(
                    &log_path,
                    &LogLine::Val {
                        step: state.step,
                        loss: v.total,
                        seg: v.seg,
                        vertex: v.vertex,
                        rot: v.rot,
                        seg_iou,
                    },
                )?;
                val_note = format!(
                    " | val loss {:.4} IoU {}",
                    v.total,
                    seg_iou.map_or("-".to_string(), |i| format!("{i:.3}"))
                );
                if state.best_val_loss.is_none_or(|(best, _)| v.total < best) {
                    state.best_val_loss = Some((v.total, state.step));
                    state.bad_validations = 0;
                    trainer
                        .net
                        .save_checkpoint(&run.join(BEST_FILE), None, state.step)?;
                } else {
                    state.bad_validations += 1;
                    if config.patience > 0 && state.bad_validations >= config.patience {
                        state.stopped_early = true;
                    }
                }
            }
            if state.stopped_early || last || state.step % config.checkpoint_every.max(1) == 0 {
                checkpoint_bytes = save(&mut state, &trainer, &optimizer)?;
            }
            if state.stopped_early || last {
                timed_out = out_of_time && state.step < end;
                break;
            }
        }
        progress.finish();
    }
    Ok(TrainSummary {
        out: run.to_path_buf(),
        start_step,
        step: state.step,
        last_loss,
        best_val_loss: state.best_val_loss,
        stopped_early: state.stopped_early,
        timed_out,
        seconds: started.elapsed().as_secs_f64(),
        checkpoint_bytes,
    })
}

/// The gradients of `loss`, scaled by the warm-up factor of `step` and clipped to [`MAX_GRAD_NORM`];
/// also returns the unscaled global norm.
fn scaled_gradients(
    loss: &Tensor,
    vars: &[(String, Var)],
    step: u64,
) -> candle_core::Result<(GradStore, f64)> {
    let mut grads = loss.backward()?;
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
    let warm_up = ((step + 1) as f64 / WARMUP_STEPS as f64).min(1.0);
    let clip = if norm > MAX_GRAD_NORM {
        MAX_GRAD_NORM / norm
    } else {
        1.0
    };
    let factor = warm_up * clip;
    if factor < 1.0 {
        for (_, var) in vars {
            if let Some(g) = grads.remove(var.as_tensor()) {
                grads.insert(var.as_tensor(), (g * factor)?);
            }
        }
    }
    Ok((grads, norm))
}

/// Mean losses over the validation frames, one at a time, without dropout, and the class-wise mean
/// IoU of their predicted segmentation.
fn validate(trainer: &Trainer, frames: &[Example]) -> Result<(Losses, Option<f64>)> {
    let mut sum = Losses::default();
    let mut segmentation = adds_metrics::SegmentationCounts::new();
    for e in frames {
        let (l, _, out) = trainer.losses(std::slice::from_ref(e), false)?;
        let fields = fields_from_output(&out, e.targets.width, e.targets.height)?;
        for f in &fields {
            segmentation
                .add_frame(&f.labels, &e.targets.label)
                .map_err(|source| Error::invalid("validation labels", f.labels.len(), source))?;
        }
        sum.total += l.total;
        sum.seg += l.seg;
        sum.vertex += l.vertex;
        sum.rot += l.rot;
    }
    let n = frames.len().max(1) as f64;
    let mean = Losses {
        total: sum.total / n,
        seg: sum.seg / n,
        vertex: sum.vertex / n,
        rot: sum.rot / n,
    };
    Ok((mean, segmentation.mean_iou()))
}

fn check_options(opts: &TrainOptions) -> Result<()> {
    if opts.batch == 0 {
        return Err(Error::invalid("batch", opts.batch, "must be at least 1"));
    }
    if !(opts.lr.is_finite() && opts.lr > 0.0) {
        return Err(Error::invalid("learning rate", opts.lr, "must be positive"));
    }
    if opts.downsample == 0 {
        return Err(Error::invalid(
            "downsample",
            opts.downsample,
            "must be at least 1",
        ));
    }
    if !(0.0..=1.0).contains(&opts.syn_ratio) {
        return Err(Error::invalid(
            "syn-ratio",
            opts.syn_ratio,
            "must lie in [0, 1]",
        ));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::evenly_spaced;

    #[test]
    fn evenly_spaced_spans_the_list_without_repeats() {
        let ids: Vec<u32> = (0..100).collect();
        assert_eq!(evenly_spaced(&ids, 4), [0, 25, 50, 75]);
        assert_eq!(evenly_spaced(&ids, 0), Vec::<u32>::new());
        assert_eq!(evenly_spaced(&ids[..3], 8), [0, 1, 2]);
        let picked = evenly_spaced(&ids[..7], 6);
        assert_eq!(picked.len(), 6);
        assert!(picked.windows(2).all(|w| w[0] < w[1]), "{picked:?}");
    }
}
