//! `convposecnn train`: the training loop with a JSONL log, periodic validation, early stopping and
//! atomic checkpoints that resume exactly.
//!
//! Batches come from `ycb_data`'s seeded prefetching [`Loader`]: frame sampling (synthetic with
//! probability `syn_ratio`), background compositing of synthetic frames, downsampling and PoseCNN's
//! colour augmentation all happen there, in one place.
//!
//! Resuming is exact because every source of randomness is a function of the seed and the step:
//! the batch of step s + 1 is the loader's batch s, which depends only on (seed, s) and the files,
//! the dropout masks are counted and restored, and the optimiser's momentum is part of the checkpoint.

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
use serde::{Deserialize, Serialize};
use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::Instant;
use ycb_data::augment::{AugmentConfig, BackgroundSource};
use ycb_data::{BadFramePolicy, BatchSampler, Loader, LoaderConfig, Sample};
use ycb_data::{Dataset, TrainingTargets};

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
/// The learning rate falls by this factor every `lr_step` steps (PoseCNN-TF: 0.1 every 80,000 of its
/// 160,000 steps; the paper trains about 300,000 iterations and names no schedule).
const LR_GAMMA: f64 = 0.1;
/// The warm-up of runs whose `run.json` predates `warmup_steps`: they all warmed up over 100 steps.
const LEGACY_WARMUP_STEPS: u64 = 100;
/// The clipping of runs whose `run.json` predates `max_grad_norm`: they all clipped at 100.
const LEGACY_MAX_GRAD_NORM: f64 = 100.0;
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
    /// Folder of background pictures for synthetic frames; procedural textures when `None`.
    #[serde(default)]
    pub backgrounds: Option<PathBuf>,
    /// PoseCNN's colour augmentation of every training image (runs from before it existed had none).
    #[serde(default)]
    pub augment: bool,
    /// Steps of linear learning-rate warm-up (0: none, as in the paper and PoseCNN).
    #[serde(default = "legacy_warmup_steps")]
    pub warmup_steps: u64,
    /// The global gradient norm is clipped to this before each update (`None`: never, as in the paper).
    #[serde(default = "legacy_max_grad_norm")]
    pub max_grad_norm: Option<f64>,
}

fn legacy_warmup_steps() -> u64 {
    LEGACY_WARMUP_STEPS
}

fn legacy_max_grad_norm() -> Option<f64> {
    Some(LEGACY_MAX_GRAD_NORM)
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
        RotLoss::ShapePosecnn => RotationLoss::ShapeMatchPosecnn,
    }
}

/// One training or validation example: the network's input image and its targets.
struct Example {
    color: RgbImage,
    targets: TrainingTargets,
}

impl From<Sample> for Example {
    fn from(sample: Sample) -> Self {
        Self {
            color: sample.image,
            targets: sample.targets,
        }
    }
}

/// The loader settings of a run: its sampling, backgrounds and augmentation; one worker thread,
/// two batches ahead, so that steps do not wait on PNG decoding and the other core stays with the step.
fn loader_config(config: &RunConfig) -> Result<LoaderConfig> {
    Ok(LoaderConfig {
        batch_size: config.batch,
        synthetic_probability: config.syn_ratio,
        real_image_set: config.train_split.clone(),
        background: match &config.backgrounds {
            Some(dir) => BackgroundSource::from_folder(dir)?,
            None => BackgroundSource::Procedural,
        },
        augment: config.augment.then(AugmentConfig::posecnn),
        downsample: config.downsample,
        workers: 1,
        prefetch_per_worker: 2,
        seed: config.seed,
        on_bad_frame: BadFramePolicy::Fail,
        max_draws_per_sample: 1,
    })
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
    /// Per class id: ShapeMatch points `[N, 3]` in metres; empty unless a ShapeMatch loss is used.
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
        if matches!(
            self.loss.rotation,
            RotationLoss::ShapeMatch | RotationLoss::ShapeMatchPosecnn
        ) {
            for (i, e) in batch.iter().enumerate() {
                for o in &e.targets.objects {
                    if let Some(Some(points)) = self.shape_points.get(o.class_id.index()) {
                        objects.push(ShapeMatchObject {
                            batch_index: i,
                            class_id: u32::from(o.class_id.0),
                            gt_wxyz: o.wxyz,
                            points: points.clone(),
                            // YCB-Video's extents.txt; `None` (not a model class) gives 0, which
                            // the PoseCNN variant refuses and the paper's ignores.
                            max_extent_m: o
                                .class_id
                                .extents_m()
                                .map_or(0.0, |e| e.into_iter().fold(0.0f64, f64::max) as f32),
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

/// The ShapeMatch point tensors of every class: up to [`SHAPE_MATCH_POINTS`] evenly spaced model
/// points, in metres (the PoseCNN variant of the loss rescales them itself).
fn shape_points(dataset: &Dataset, net: &Network) -> Result<Vec<Option<Tensor>>> {
    let mut out = vec![None];
    for model in dataset.models()? {
        let stride = model.points.len().div_ceil(SHAPE_MATCH_POINTS).max(1);
        let flat: Vec<f32> = model
            .points
            .iter()
            .step_by(stride)
            .flat_map(|p| [p.x, p.y, p.z])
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

/// Drops log lines written after the checkpoint's step (an interrupted run logs ahead of its last
/// checkpoint). The kept lines are written back byte for byte, never re-serialised, so a resume
/// leaves the log's history exactly as it was.
fn truncate_log(path: &Path, step: u64) -> Result<()> {
    let text = match std::fs::read_to_string(path) {
        Ok(t) => t,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => String::new(),
        Err(e) => return Err(Error::io(path, e)),
    };
    let mut kept = String::with_capacity(text.len());
    for line in text.lines().filter(|l| !l.trim().is_empty()) {
        let parsed: LogLine = serde_json::from_str(line).map_err(|source| Error::Json {
            path: path.to_path_buf(),
            source,
        })?;
        let (LogLine::Train { step: s, .. } | LogLine::Val { step: s, .. }) = parsed;
        if s <= step {
            kept.push_str(line);
            kept.push('\n');
        }
    }
    if kept.len() == text.len() {
        return Ok(());
    }
    write_atomic(path, kept.as_bytes())
}

/// The exclusive lock on a run folder, held for the whole run, so that two processes can never
/// train into one folder; the OS releases it when the process ends, however it ends.
struct RunLock {
    file: std::fs::File,
}

/// The lock file of a run folder; while a run holds it, it names the holder's process, for the error
/// message of a second one.
pub const LOCK_FILE: &str = "run.lock";

impl RunLock {
    /// Takes the lock of `run` (which must exist), or fails naming the process that holds it.
    fn acquire(run: &Path) -> Result<Self> {
        let path = run.join(LOCK_FILE);
        let mut file = std::fs::OpenOptions::new()
            .read(true)
            .write(true)
            .create(true)
            .truncate(false)
            .open(&path)
            .map_err(|e| Error::io(&path, e))?;
        match file.try_lock() {
            Ok(()) => {}
            Err(std::fs::TryLockError::WouldBlock) => {
                let holder = std::fs::read_to_string(&path).unwrap_or_default();
                return Err(Error::Run {
                    path: run.to_path_buf(),
                    reason: format!(
                        "is in use by another training process ({}); wait for it to end or choose another --out",
                        holder.trim()
                    ),
                });
            }
            Err(std::fs::TryLockError::Error(e)) => return Err(Error::io(&path, e)),
        }
        use std::io::{Seek, Write as _};
        let holder = format!("process {}", std::process::id());
        file.set_len(0)
            .and_then(|()| file.rewind())
            .and_then(|()| file.write_all(holder.as_bytes()))
            .map_err(|e| Error::io(&path, e))?;
        Ok(Self { file })
    }
}

impl Drop for RunLock {
    /// Empties the holder's name before the OS releases the lock, so that a finished run's folder
    /// names no process and two runs with one seed leave identical folders.
    fn drop(&mut self) {
        if let Err(e) = self.file.set_len(0) {
            log::warn!("could not clear the run's lock file: {e}");
        }
    }
}

/// The options of a resumed run's command line that differ from its saved settings, which win.
fn ignored_on_resume(opts: &TrainOptions, config: &RunConfig) -> Vec<String> {
    let mut ignored = Vec::new();
    let typed = |flag: &str| {
        let id = flag.trim_start_matches('-').replace('-', "_");
        opts.typed_options
            .as_ref()
            .is_none_or(|typed| typed.contains(&id))
    };
    let mut check = |flag: &str, given: String, saved: String| {
        if given != saved && typed(flag) {
            ignored.push(format!("{flag} {given} (the run has {saved})"));
        }
    };
    let optional = |v: Option<f64>| v.map_or("none".to_string(), |v| v.to_string());
    check(
        "--preset",
        opts.preset.to_string(),
        config.preset.to_string(),
    );
    check(
        "--rot-loss",
        opts.rot_loss.to_string(),
        config.rot_loss.to_string(),
    );
    check("--lr", opts.lr.to_string(), config.lr.to_string());
    check("--batch", opts.batch.to_string(), config.batch.to_string());
    check("--seed", opts.seed.to_string(), config.seed.to_string());
    check(
        "--downsample",
        opts.downsample.to_string(),
        config.downsample.to_string(),
    );
    check(
        "--syn-ratio",
        opts.syn_ratio.to_string(),
        config.syn_ratio.to_string(),
    );
    check(
        "--train-split",
        opts.train_split.clone(),
        config.train_split.clone(),
    );
    check(
        "--val-split",
        opts.val_split.clone(),
        config.val_split.clone(),
    );
    check(
        "--val-every",
        opts.val_every.to_string(),
        config.val_every.to_string(),
    );
    check(
        "--val-frames",
        opts.val_frames.to_string(),
        config.val_frames.to_string(),
    );
    check(
        "--patience",
        opts.patience.to_string(),
        config.patience.to_string(),
    );
    check(
        "--checkpoint-every",
        opts.checkpoint_every.to_string(),
        config.checkpoint_every.to_string(),
    );
    check(
        "--warmup-steps",
        opts.warmup_steps.to_string(),
        config.warmup_steps.to_string(),
    );
    check(
        "--max-grad-norm",
        optional(opts.max_grad_norm),
        optional(config.max_grad_norm),
    );
    let step = |s: u64| {
        if s == u64::MAX {
            "none".to_string()
        } else {
            s.to_string()
        }
    };
    check(
        "--lr-step",
        step(opts.lr_step.unwrap_or(u64::MAX)),
        step(config.lr_step),
    );
    check(
        "--seg-hard-threshold",
        optional(opts.seg_hard_threshold),
        optional(config.seg_hard_threshold),
    );
    let folder = |p: &Option<PathBuf>| {
        p.as_ref()
            .map_or("none".to_string(), |p| p.display().to_string())
    };
    check(
        "--backgrounds",
        folder(&opts.backgrounds),
        folder(&config.backgrounds),
    );
    check(
        "--no-augment",
        (!opts.augment).to_string(),
        (!config.augment).to_string(),
    );
    ignored
}

/// Trains as `opts` says; see the module docs for the run folder's files.
pub fn train(opts: &TrainOptions, progress: &mut dyn Progress) -> Result<TrainSummary> {
    let run = opts.out.as_path();
    let checkpoint_path = run.join(CHECKPOINT_FILE);
    // A resumed run is locked before anything is read; a fresh one once its folder exists.
    let mut lock = None;
    let config = if opts.resume {
        if !checkpoint_path.is_file() {
            return Err(Error::Run {
                path: run.to_path_buf(),
                reason: format!("--resume needs {CHECKPOINT_FILE} here"),
            });
        }
        lock = Some(RunLock::acquire(run)?);
        let mut c = read_run_config(run)?;
        // An edited run.json gets the checks of a fresh run.
        check_config(&c).map_err(|e| Error::Run {
            path: run.join(RUN_FILE),
            reason: e.to_string(),
        })?;
        let ignored = ignored_on_resume(opts, &c);
        if !ignored.is_empty() {
            log::warn!(
                "--resume keeps the settings saved in {}; ignoring {}",
                run.join(RUN_FILE).display(),
                ignored.join(", ")
            );
        }
        c.data = opts.data.clone();
        c
    } else {
        refuse_existing_run(run)?;
        let c = RunConfig {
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
            backgrounds: opts.backgrounds.clone(),
            augment: opts.augment,
            warmup_steps: opts.warmup_steps,
            max_grad_norm: opts.max_grad_norm,
        };
        check_config(&c)?;
        c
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
    let val_batches: Vec<Example> = val_ids
        .iter()
        .map(|id| {
            let frame = load_frame(&dataset, id, config.downsample)?;
            Ok(Example {
                targets: frame.targets()?,
                color: frame.color,
            })
        })
        .collect::<Result<_>>()?;
    // The background folder is listed before anything is written, too.
    let sampler = BatchSampler::new(dataset.clone(), loader_config(&config)?)?;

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
        lock = Some(RunLock::acquire(run)?);
        // Another process may have started a run here between the first check and the lock.
        refuse_existing_run(run)?;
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
        shape_points: if matches!(config.rot_loss, RotLoss::Shape | RotLoss::ShapePosecnn) {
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
    let started = Instant::now();
    let mut last_loss = None;
    let mut timed_out = false;
    let mut val_note = String::new();
    if state.step < end && !state.stopped_early {
        let batches = Loader::start_at(sampler, state.step)?;
        progress.start("train", end);
        progress.update(state.step, "");
        for batch in batches {
            let batch = batch.map_err(|e| Error::Run {
                path: run.to_path_buf(),
                reason: format!(
                    "training stopped after step {}: {e}; its last checkpoint is kept, so fix the frame \
                     and pass --resume to continue, or remove the folder to start over",
                    state.step
                ),
            })?;
            let batch: Vec<Example> = batch.samples.into_iter().map(Example::from).collect();
            let lr = optimizer.current_learning_rate();
            let (losses, terms, _) = trainer.losses(&batch, true)?;
            if !losses.total.is_finite() {
                return Err(Error::invalid(
                    "training loss",
                    losses.total,
                    format!("diverged at step {}; lower --lr", state.step + 1),
                ));
            }
            let (grads, grad_norm) = scaled_gradients(&terms.total, &vars, state.step, &config)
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
    // The folder stays locked until everything of this run is written.
    drop(lock);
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

/// The gradients of `loss`, scaled by the run's warm-up factor at `step` and clipped to its
/// `max_grad_norm`, when it has them; also returns the unscaled global norm.
fn scaled_gradients(
    loss: &Tensor,
    vars: &[(String, Var)],
    step: u64,
    config: &RunConfig,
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
    let warm_up = if config.warmup_steps > 0 {
        ((step + 1) as f64 / config.warmup_steps as f64).min(1.0)
    } else {
        1.0
    };
    let clip = match config.max_grad_norm {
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

/// Fails when `run` already holds a run, saying how far it got and how to go on.
fn refuse_existing_run(run: &Path) -> Result<()> {
    if !run.join(CHECKPOINT_FILE).exists() {
        return Ok(());
    }
    let step = read_json::<TrainState>(&run.join(STATE_FILE))
        .map(|s| format!(" (it reached step {})", s.step))
        .unwrap_or_default();
    Err(Error::Run {
        path: run.to_path_buf(),
        reason: format!(
            "already holds a run{step}; pass --resume to continue it, or remove the folder or choose another --out to start over"
        ),
    })
}

/// The checks every run's settings pass, fresh or read back from `run.json`.
fn check_config(opts: &RunConfig) -> Result<()> {
    crate::options::check_batch(opts.batch)?;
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
    if let Some(max) = opts.max_grad_norm
        && !(max.is_finite() && max > 0.0)
    {
        return Err(Error::invalid(
            "max-grad-norm",
            max,
            "must be a positive number",
        ));
    }
    if let Some(p) = opts.seg_hard_threshold
        && !(p > 0.0 && p <= 1.0)
    {
        return Err(Error::invalid(
            "seg-hard-threshold",
            p,
            "must lie in (0, 1]: a probability below which a pixel counts as hard",
        ));
    }
    if opts.lr_step == 0 {
        return Err(Error::invalid("lr-step", 0, "must be at least 1"));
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
