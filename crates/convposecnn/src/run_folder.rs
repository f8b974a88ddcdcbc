//! The run folder of `convposecnn train`, its one home: the names of its files, `run.json`
//! ([`RunConfig`]), `train_state.json` ([`TrainState`]), the `train.jsonl` log ([`LogLine`]), the
//! exclusive lock, which checkpoint a `--checkpoint` path means, and loading a run's network.
//!
//! The training loop (`train`) writes a run folder; `eval`, `infer` and `bench` read one through here.

use crate::atomic::{write_atomic, write_json_atomic};
use crate::dataset::DatasetFormat;
use crate::error::{Error, Result};
use crate::network::DeviceKind;
use crate::network::{Network, device};
use convposecnn_model::SgdMomentum;
use convposecnn_model::{Architecture, ModelConfig, SegmentationScore};
use convposecnn_model::{Preset, RotationLoss};
use frames::ObjectSet;
use serde::{Deserialize, Serialize};
use std::io::Write;
use std::path::{Path, PathBuf};

/// The run's configuration, `run.json`; a resumed run takes everything but `iters` from here.
pub const RUN_FILE: &str = "run.json";
/// The training state besides the checkpoint: dropout counter, best validation loss, patience.
pub const STATE_FILE: &str = "train_state.json";
/// The state of the checkpoint before the current one, so that a run killed between writing the
/// state and writing its checkpoint still finds the state that matches the checkpoint on disk.
pub const PREVIOUS_STATE_FILE: &str = "train_state.prev.json";
/// One JSON object per logged iteration and per validation.
pub const LOG_FILE: &str = "train.jsonl";

/// A run folder's latest state: weights, optimiser momentum and step.
pub const CHECKPOINT_FILE: &str = "checkpoint.safetensors";
/// A run folder's weights with the lowest validation loss.
pub const BEST_FILE: &str = "best.safetensors";
/// The camera of the BOP dataset a run trained on (its `camera.json`, copied when the run
/// starts): `infer`'s default intrinsics for photographs of that camera.
pub const CAMERA_FILE: &str = "camera.json";

/// The warm-up of runs whose `run.json` predates `warmup_steps`: they all warmed up over 100 steps.
const LEGACY_WARMUP_STEPS: u64 = 100;
/// The clipping of runs whose `run.json` predates `max_grad_norm`: they all clipped at 100.
const LEGACY_MAX_GRAD_NORM: f64 = 100.0;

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
    pub rot_loss: RotationLoss,
    /// Base learning rate.
    pub lr: f64,
    /// Hard-pixel threshold of the segmentation loss (`None`: every pixel, as PoseCNN-TF).
    #[serde(default)]
    pub seg_hard_threshold: Option<f64>,
    /// The segmentation scores' activation: PoseCNN's ReLU, or linear (`--seg-score`). Absent
    /// from the run.json of earlier runs, which had the ReLU.
    #[serde(default, skip_serializing_if = "SegmentationScore::is_relu")]
    pub seg_score: SegmentationScore,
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
    /// Probability of a synthetic frame per sample.
    pub syn_ratio: f64,
    /// The image set or BOP split of rendered frames that `syn_ratio` draws from, taken with
    /// their own backgrounds (`train_pbr`); `None`: the dataset's `data_syn/` frames, composited
    /// onto backgrounds.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub syn_split: Option<String>,
    /// The named recipe the run was started with (`paper`), if any.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub recipe: Option<String>,
    /// Where that recipe could not be followed, in words (a `--recipe paper` run without
    /// `--backgrounds`: procedural textures behind the synthetic frames).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub recipe_departures: Vec<String>,
    /// What `best.safetensors` and early stopping follow (runs from before the field: the
    /// validation loss).
    #[serde(default, skip_serializing_if = "Selection::is_val_loss")]
    pub select_on: Selection,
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
    /// The dataset's layout (`None`: recognised from the folder).
    #[serde(default)]
    pub format: Option<DatasetFormat>,
    /// The network's rotation branch: ConvPoseCNN's dense quaternions or PoseCNN's RoI head
    /// (runs from before the field are ConvPoseCNN).
    #[serde(default)]
    pub arch: Architecture,
    /// The objects the network is trained for, taken from the dataset when training starts; the
    /// network has one class per object plus background. `None` in runs from before the object
    /// set was data, which all trained on YCB-Video's 21 classes.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub objects: Option<ObjectSet>,
    /// The number of processes the run was started with (data-parallel training splits `batch`
    /// over them; a resume may use another number). 1 in runs from before the field.
    #[serde(default = "one_process")]
    pub world_size: usize,
    /// How the run draws its randomness per image ([`SAMPLER_VERSION`]); 1 in runs from before
    /// the field.
    #[serde(default = "legacy_sampler_version")]
    pub sampler_version: u32,
}

/// The sampler version of new runs. Version 1 drew each step's frames by (seed, step, position
/// in the batch) and each dropout mask over the whole batch's tensor; version 2 draws the frames
/// as before and each image's dropout mask by its position in the global batch, so that a run
/// is the same whatever the number of processes it is split over. A version 1 run resumes in one
/// process with version 1's masks.
pub const SAMPLER_VERSION: u32 = 2;

fn one_process() -> usize {
    1
}

fn legacy_sampler_version() -> u32 {
    1
}

impl RunConfig {
    /// The objects of the run's network: the saved set, else YCB-Video's 21 classes.
    pub fn object_set(&self) -> ObjectSet {
        self.objects
            .clone()
            .unwrap_or_else(ycb_data::ycb_video_objects)
    }

    /// The network configuration of the run: the preset and architecture with one class per
    /// object.
    pub fn model_config(&self) -> ModelConfig {
        ModelConfig {
            num_classes: self.object_set().num_classes(),
            seg_score: self.seg_score,
            ..ModelConfig::for_architecture(self.preset, self.arch)
        }
    }
}

fn legacy_warmup_steps() -> u64 {
    LEGACY_WARMUP_STEPS
}

fn legacy_max_grad_norm() -> Option<f64> {
    Some(LEGACY_MAX_GRAD_NORM)
}

/// What a run's model selection (`best.safetensors`) and early stopping follow.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Selection {
    /// The lowest validation loss (the weighted sum the run trains on).
    #[default]
    ValLoss,
    /// The highest mean segmentation IoU over the validation frames' objects: on the real
    /// LM-O photographs the validation loss reached its lowest long before the IoU stopped
    /// rising (`docs/real-images.md`).
    ValIou,
}

impl Selection {
    /// The user-facing name, `val-loss` or `val-iou`.
    pub fn name(self) -> &'static str {
        match self {
            Selection::ValLoss => "val-loss",
            Selection::ValIou => "val-iou",
        }
    }

    /// Whether this is the validation loss (what run.json leaves unwritten).
    pub fn is_val_loss(&self) -> bool {
        *self == Selection::ValLoss
    }
}

impl std::fmt::Display for Selection {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

impl std::str::FromStr for Selection {
    type Err = String;

    fn from_str(s: &str) -> std::result::Result<Self, String> {
        match s {
            "val-loss" => Ok(Selection::ValLoss),
            "val-iou" => Ok(Selection::ValIou),
            other => Err(format!("`{other}`: expected val-loss or val-iou")),
        }
    }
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
    /// The highest validation segmentation IoU so far and its step (absent in runs from before
    /// the field).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub best_val_iou: Option<(f64, u64)>,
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

/// Reads a run folder's `run.json`.
pub fn read_run_config(run: &Path) -> Result<RunConfig> {
    read_json(&run.join(RUN_FILE))
}

pub(crate) fn read_json<T: serde::de::DeserializeOwned>(path: &Path) -> Result<T> {
    let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
    serde_json::from_str(&text).map_err(|source| Error::Json {
        path: path.to_path_buf(),
        source,
    })
}

/// Appends lines to the JSONL log (each line is complete before the next is written).
pub(crate) fn append_log(path: &Path, line: &LogLine) -> Result<()> {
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
pub(crate) fn truncate_log(path: &Path, step: u64) -> Result<()> {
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
pub(crate) struct RunLock {
    file: std::fs::File,
}

/// The lock file of a run folder; while a run holds it, it names the holder's process, for the error
/// message of a second one.
pub const LOCK_FILE: &str = "run.lock";

impl RunLock {
    /// Fails, naming the holder, when another process holds the lock of `run`; creates nothing, so
    /// that a fresh run checks this before anything else without leaving a lock file in a folder it
    /// then refuses.
    pub(crate) fn refuse_if_held(run: &Path) -> Result<()> {
        let path = run.join(LOCK_FILE);
        let Ok(file) = std::fs::OpenOptions::new().read(true).open(&path) else {
            return Ok(());
        };
        match file.try_lock() {
            Ok(()) => Ok(()),
            Err(std::fs::TryLockError::WouldBlock) => Err(in_use(run, &path)),
            Err(std::fs::TryLockError::Error(e)) => Err(Error::io(&path, e)),
        }
    }

    /// Takes the lock of `run` (which must exist), or fails naming the process that holds it.
    pub(crate) fn acquire(run: &Path) -> Result<Self> {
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
            Err(std::fs::TryLockError::WouldBlock) => return Err(in_use(run, &path)),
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

/// The error of a run folder whose lock file `path` another process holds; it names the holder.
fn in_use(run: &Path, path: &Path) -> Error {
    let holder = std::fs::read_to_string(path).unwrap_or_default();
    Error::Run {
        path: run.to_path_buf(),
        reason: format!(
            "is in use by another training process ({}); wait for it to end or choose another --out",
            holder.trim()
        ),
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

/// Fails when `run` already holds a run, saying how far it got and how to go on.
pub(crate) fn refuse_existing_run(run: &Path) -> Result<()> {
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

impl RunConfig {
    /// The checks every run's settings pass, fresh or read back from `run.json`.
    pub fn check(&self) -> Result<()> {
        let opts = self;
        check_batch(opts.batch)?;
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
        if opts.arch == Architecture::PoseCnn && !opts.rot_loss.needs_model_points() {
            return Err(Error::invalid(
                "rot-loss",
                opts.rot_loss,
                "PoseCNN's RoI head trains with ShapeMatch: use --rot-loss shape-posecnn \
                 (PoseCNN's form) or shape (the paper's)",
            ));
        }
        Ok(())
    }
}

/// The checkpoint file a user's `--checkpoint` names: a file, or a run folder's `best.safetensors`
/// (the lowest validation loss) when present, else its `checkpoint.safetensors`.
pub fn resolve_checkpoint(path: &Path) -> Result<PathBuf> {
    if path.is_file() {
        return Ok(path.to_path_buf());
    }
    if !path.is_dir() {
        return Err(Error::Run {
            path: path.to_path_buf(),
            reason: "no such run folder or checkpoint file".into(),
        });
    }
    for name in [BEST_FILE, CHECKPOINT_FILE] {
        let file = path.join(name);
        if file.is_file() {
            return Ok(file);
        }
    }
    Err(Error::Run {
        path: path.to_path_buf(),
        reason: format!(
            "holds neither {} nor {}; is it a `convposecnn train` run folder?",
            BEST_FILE, CHECKPOINT_FILE
        ),
    })
}

/// A loaded network with the downsampling factor it was trained at.
pub struct LoadedRun {
    /// The network with its weights.
    pub network: Network,
    /// The objects it was trained for (its classes 1..=N).
    pub objects: ObjectSet,
    /// Frames are downsampled by this factor before the network sees them.
    pub downsample: u32,
    /// The checkpoint file loaded.
    pub checkpoint: PathBuf,
    /// Its step.
    pub step: u64,
    /// The camera of the BOP dataset it trained on, where the run folder keeps one
    /// ([`CAMERA_FILE`]).
    pub camera: Option<bop_data::DatasetCamera>,
}

/// Copies the dataset's `camera.json`, where it has one (the BOP layout), into the run folder.
pub(crate) fn keep_dataset_camera(dataset_root: &Path, run: &Path) -> Result<()> {
    let path = dataset_root.join(CAMERA_FILE);
    if path.is_file() {
        let camera = bop_data::read_camera(&path)?;
        bop_data::write_camera(&run.join(CAMERA_FILE), &camera)?;
    }
    Ok(())
}

/// Loads a run folder's (or a checkpoint file's) network; `run.json` must sit beside the checkpoint.
pub fn load_run(path: &Path, kind: DeviceKind) -> Result<LoadedRun> {
    let checkpoint = resolve_checkpoint(path)?;
    let folder = checkpoint.parent().unwrap_or(Path::new("."));
    let config = read_run_config(folder)?;
    let network = Network::new(&config.model_config(), &device(kind)?, config.seed)?;
    let step = network
        .load_checkpoint(&checkpoint, None)
        .map_err(|e| match e {
            Error::Model {
                source:
                    convposecnn_model::Error::PresetMismatch {
                        found,
                        found_config,
                        ..
                    },
                ..
            } => Error::Run {
                path: checkpoint.clone(),
                reason: format!(
                    "holds the `{found}` network ({found_config}), but {} says preset `{}`",
                    folder.join(RUN_FILE).display(),
                    config.preset
                ),
            },
            other => other,
        })?;
    let camera_path = folder.join(CAMERA_FILE);
    let camera = if camera_path.is_file() {
        Some(bop_data::read_camera(&camera_path)?)
    } else {
        None
    };
    Ok(LoadedRun {
        network,
        objects: config.object_set(),
        downsample: config.downsample,
        checkpoint,
        step,
        camera,
    })
}

/// Saves a run's progress: the training state, then the checkpoint of `net` and `optimizer` at
/// `state.step`; returns the checkpoint's size in bytes.
///
/// The order holds for a kill at any point: the old state moves aside, the new state is written,
/// then the checkpoint; the state matching the checkpoint on disk always exists.
pub(crate) fn save_progress(
    run: &Path,
    state: &mut TrainState,
    net: &Network,
    optimizer: &SgdMomentum,
) -> Result<u64> {
    state.dropout_calls = net.model.dropout().calls();
    let state_path = run.join(STATE_FILE);
    if state_path.is_file() {
        let previous = run.join(PREVIOUS_STATE_FILE);
        std::fs::rename(&state_path, &previous).map_err(|e| Error::io(&previous, e))?;
    }
    write_json_atomic(&state_path, state)?;
    net.save_checkpoint(&run.join(CHECKPOINT_FILE), Some(optimizer), state.step)
}

/// The training state saved with the checkpoint of `step`: the current state file, or the previous
/// one when the run was killed between writing a state and its checkpoint.
pub(crate) fn state_for_checkpoint(run: &Path, step: u64) -> Result<TrainState> {
    let state_path = run.join(STATE_FILE);
    let previous_path = run.join(PREVIOUS_STATE_FILE);
    let matching = [&state_path, &previous_path]
        .into_iter()
        .filter(|p| p.is_file())
        .map(|p| read_json::<TrainState>(p))
        .collect::<Result<Vec<_>>>()?
        .into_iter()
        .find(|s| s.step == step);
    matching.ok_or_else(|| Error::Run {
        path: state_path,
        reason: format!("holds no training state for the checkpoint's step {step}"),
    })
}

/// The most images in one batch (`bench --batch`, `train --batch`; the paper trains with 2).
pub const MAX_BATCH: usize = 64;

/// Refuses a batch of `batch` images unless it is in 1..=[`MAX_BATCH`].
pub fn check_batch(batch: usize) -> Result<()> {
    if batch == 0 || batch > MAX_BATCH {
        return Err(Error::invalid(
            "batch",
            batch,
            format!("must be 1 to {MAX_BATCH} images"),
        ));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_held_run_folder_is_reported_in_use_before_anything_else() {
        let dir = tempfile::tempdir().unwrap();
        let run = dir.path();
        assert!(RunLock::refuse_if_held(run).is_ok(), "no lock file yet");
        assert!(!run.join(LOCK_FILE).exists(), "the check creates nothing");
        // A run in progress: its checkpoint exists and it holds the lock.
        std::fs::write(run.join(CHECKPOINT_FILE), b"").unwrap();
        let lock = RunLock::acquire(run).unwrap();
        let err = RunLock::refuse_if_held(run).unwrap_err().to_string();
        assert!(
            err.contains("in use by another training process")
                && err.contains(&format!("process {}", std::process::id())),
            "{err}"
        );
        drop(lock);
        assert!(RunLock::refuse_if_held(run).is_ok());
        assert!(
            refuse_existing_run(run).is_err(),
            "a finished run still holds a run"
        );
    }
}
