//! `convposecnn train`: the training loop with a JSONL log, periodic validation, early stopping and
//! atomic checkpoints that resume exactly.
//!
//! Batches come from `frames`' seeded prefetching [`Loader`]: frame sampling (synthetic with
//! probability `syn_ratio`), background compositing of synthetic frames, downsampling and PoseCNN's
//! colour augmentation all happen there, in one place.
//!
//! Resuming is exact because every source of randomness is a function of the seed and the step:
//! the batch of step s + 1 is the loader's batch s, which depends only on (seed, s) and the files,
//! the dropout masks are counted and restored, and the optimiser's momentum is part of the checkpoint.

use crate::atomic::{write_atomic, write_json_atomic};
use crate::distributed::{Collective, SingleProcess, local_batch};
use crate::error::{Error, Result};
use crate::frames::load_frame;
use crate::network::{Network, device, fields_from_output};
use crate::options::{HELD_OUT_SHARE, HELD_OUT_SPLIT, TrainOptions};
use crate::progress::Progress;
use crate::run_folder::{
    BEST_FILE, CHECKPOINT_FILE, LOG_FILE, LogLine, RUN_FILE, RunConfig, RunLock, SAMPLER_VERSION,
    Selection, TrainState, append_log, keep_dataset_camera, read_run_config, refuse_existing_run,
    save_progress, state_for_checkpoint, truncate_log,
};
use crate::step::{Example, Losses, StepOutcome, Trainer, shape_points};
use candle_core::Device;
use convposecnn_model::heads::DropoutKeying;
use convposecnn_model::{Architecture, LossConfig, SgdConfig, SgdMomentum};
use frames::augment::{AugmentConfig, BackgroundSource};
use frames::{
    BadFramePolicy, Batch, BatchSampler, FrameId, FrameSource, Loader, LoaderConfig,
    held_out_frames,
};
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::{Duration, Instant};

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
    /// The highest validation IoU and its step.
    pub best_val_iou: Option<(f64, u64)>,
    /// What `best.safetensors` followed.
    pub select_on: Selection,
    /// Whether early stopping ended the run.
    pub stopped_early: bool,
    /// Whether the time limit ended this invocation before `iters` (resume to continue).
    pub timed_out: bool,
    /// Seconds spent in this invocation's steps.
    pub seconds: f64,
    /// Size of the checkpoint file in bytes.
    pub checkpoint_bytes: u64,
    /// The number of processes that trained.
    pub processes: usize,
    /// With several processes: the FNV-1a hash of the weights and momentum, which every rank
    /// found bit-identical at the end (a difference is an error).
    pub state_hash: Option<u64>,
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
        if let Some((iou, s)) = self.best_val_iou {
            write!(f, ", best validation IoU {iou:.3} at step {s}")?;
        }
        let selected = match self.select_on {
            Selection::ValLoss => self.best_val_loss.map(|(_, s)| s),
            Selection::ValIou => self.best_val_iou.map(|(_, s)| s),
        };
        if let Some(s) = selected {
            write!(f, " (best.safetensors: step {s}, by {})", self.select_on)?;
        }
        if self.stopped_early {
            write!(f, ", stopped early")?;
        }
        if self.timed_out {
            write!(f, ", stopped at the time limit (--resume continues)")?;
        }
        if let Some(hash) = self.state_hash {
            write!(
                f,
                "\n{} processes; weights and momentum bit-identical on every rank (FNV-1a {hash:016x})",
                self.processes
            )?;
        }
        write!(
            f,
            "\ncheckpoint: {} ({:.1} MiB)",
            self.out.join(CHECKPOINT_FILE).display(),
            self.checkpoint_bytes as f64 / (1024.0 * 1024.0)
        )
    }
}

/// The loader settings of a run: its sampling, backgrounds and augmentation; one worker thread,
/// two batches ahead, so that steps do not wait on PNG decoding and the other core stays with the step.
/// `share` is the part of the global batch this process computes: its first global position and
/// its number of images.
fn loader_config(
    config: &RunConfig,
    share: (usize, usize),
    held_out: &[FrameId],
) -> Result<LoaderConfig> {
    Ok(LoaderConfig {
        batch_size: share.1,
        first_position: share.0,
        synthetic_probability: config.syn_ratio,
        real_image_set: config.train_split.clone(),
        synthetic_image_set: config.syn_split.clone(),
        held_out: held_out.to_vec(),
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

/// At most `n` of `ids`, evenly spaced through the list, so that a small validation subset
/// spans the split's videos instead of the first frames of the first one.
fn evenly_spaced<T: Clone>(ids: &[T], n: usize) -> Vec<T> {
    if n >= ids.len() {
        return ids.to_vec();
    }
    (0..n).map(|i| ids[i * ids.len() / n].clone()).collect()
}

/// The fields of `run.json` that no option of `train` sets: the dataset (a resumed run takes this
/// command line's) and what the start of a run records.
const RECORDED_NOT_OPTIONS: [&str; 5] = [
    "data",
    "objects",
    "world_size",
    "sampler_version",
    "recipe_departures",
];

/// The options of a resumed run's command line that differ from its saved settings, which win.
/// Every field of `run.json` is the option of its name (`rot_loss` is `--rot-loss`), except
/// `augment`, which `--no-augment` turns off, and [`RECORDED_NOT_OPTIONS`]; so a new setting of
/// [`RunConfig`] is covered as soon as it exists.
fn ignored_on_resume(opts: &TrainOptions, saved: &RunConfig) -> Vec<String> {
    let typed = |id: &str| {
        opts.typed_options
            .as_ref()
            .is_none_or(|typed| typed.iter().any(|t| t == id))
    };
    let (given, kept) = (settings(&opts.run), settings(saved));
    let names: std::collections::BTreeSet<&String> = given.keys().chain(kept.keys()).collect();
    names
        .into_iter()
        .filter(|name| !RECORDED_NOT_OPTIONS.contains(&name.as_str()))
        .filter_map(|name| {
            let (g, k) = (given.get(name).cloned(), kept.get(name).cloned());
            if g == k {
                return None;
            }
            let (option, g, k) = match name.as_str() {
                "augment" => ("no_augment", g.map(negated), k.map(negated)),
                _ => (name.as_str(), g, k),
            };
            typed(option).then(|| {
                format!(
                    "--{} {} (the run has {})",
                    option.replace('_', "-"),
                    shown(g),
                    shown(k)
                )
            })
        })
        .collect()
}

/// A run's settings as `run.json` writes them, field by field.
fn settings(config: &RunConfig) -> serde_json::Map<String, serde_json::Value> {
    match serde_json::to_value(config) {
        Ok(serde_json::Value::Object(fields)) => fields,
        _ => serde_json::Map::new(),
    }
}

/// `--no-augment`'s value from `augment`'s.
fn negated(value: serde_json::Value) -> serde_json::Value {
    serde_json::Value::Bool(value.as_bool().is_some_and(|on| !on))
}

/// A setting as the resume warning prints it: `none` for an absent value (and for `--lr-step`'s
/// never, `u64::MAX`), `the default` for a field `run.json` leaves out at its default.
fn shown(value: Option<serde_json::Value>) -> String {
    match value {
        None => "the default".to_string(),
        Some(serde_json::Value::Null) => "none".to_string(),
        Some(serde_json::Value::String(text)) => text,
        Some(number) if number.as_u64() == Some(u64::MAX) => "none".to_string(),
        Some(other) => other.to_string(),
    }
}

/// Trains as `opts` says in this one process; see the module docs for the run folder's files.
pub fn train(opts: &TrainOptions, progress: &mut dyn Progress) -> Result<TrainSummary> {
    train_with(opts, progress, &SingleProcess)
}

/// Trains as `opts` says as one of `comm`'s processes (data-parallel, see
/// [`crate::distributed`]): `--batch` is the global batch, which the processes split evenly;
/// every process reads the dataset and the checkpoint, and rank 0 alone writes the run folder,
/// validates, and decides when the run stops.
pub fn train_with(
    opts: &TrainOptions,
    progress: &mut dyn Progress,
    comm: &dyn Collective,
) -> Result<TrainSummary> {
    let run = opts.out.as_path();
    let root = comm.is_root();
    let world = comm.world_size();
    // A resumed run is locked before anything is read; a fresh one once its folder exists.
    let (mut config, mut lock) = if opts.resume {
        resumed_config(opts, root)?
    } else {
        (fresh_config(opts, root, world)?, None)
    };
    let local = local_batch_of_run(&config, run, world)?;
    let dataset = open_training_dataset(&mut config, run, opts.resume)?;
    check_training_set(dataset.as_ref(), &config)?;
    let held_out = held_out_of_training(dataset.as_ref(), &config)?;
    // Loaded before anything is written: a bad validation frame leaves no run folder behind.
    let val_batches = validation_frames(dataset.as_ref(), &config, &held_out, root)?;
    // The background folder is listed before anything is written, too.
    let share = (comm.rank() * local, local);
    let sampler = BatchSampler::new(dataset.clone(), loader_config(&config, share, &held_out)?)?;

    let dev = device(opts.device)?;
    // On GPUs in an `nccl` build, NCCL sums the gradients; MPI does everything else.
    let device_group = comm.for_device(&dev)?;
    let comm: &dyn Collective = device_group.as_deref().unwrap_or(comm);
    let (net, mut optimizer) = new_network(&config, &dev)?;
    let mut state = if opts.resume {
        resume_state(run, &config, &net, &mut optimizer, comm, root, world)?
    } else {
        lock = start_run_folder(opts, &config, dataset.root(), &net, root)?;
        fresh_state()
    };
    let start_step = state.step;
    let mut trainer = new_trainer(dataset.as_ref(), net, optimizer, &config)?;
    let mut checkpoint_bytes = if root {
        save_progress(run, &mut state, &trainer.net, &trainer.optimizer)?
    } else {
        0
    };
    let steps = Steps {
        run,
        log_path: run.join(LOG_FILE),
        config: &config,
        end: opts.iters,
        time_limit: opts.time_limit,
        started: Instant::now(),
        val_batches: &val_batches,
        root,
        comm,
    };
    let (last_loss, timed_out) = steps.run(
        &mut trainer,
        &mut state,
        &mut checkpoint_bytes,
        sampler,
        progress,
    )?;
    let state_hash = if world > 1 {
        Some(check_ranks_agree(&trainer, comm, state.step)?)
    } else {
        None
    };
    // The folder stays locked until everything of this run is written.
    drop(lock);
    Ok(TrainSummary {
        out: run.to_path_buf(),
        start_step,
        step: state.step,
        last_loss,
        best_val_loss: state.best_val_loss,
        best_val_iou: state.best_val_iou,
        select_on: config.select_on,
        stopped_early: state.stopped_early,
        timed_out,
        seconds: steps.started.elapsed().as_secs_f64(),
        checkpoint_bytes,
        processes: world,
        state_hash,
    })
}

/// A resumed run's saved settings, checked as a fresh run's, with this command line's `--data`;
/// rank 0 locks the folder before reading them and returns the lock.
fn resumed_config(opts: &TrainOptions, root: bool) -> Result<(RunConfig, Option<RunLock>)> {
    let run = opts.out.as_path();
    if !run.join(CHECKPOINT_FILE).is_file() {
        return Err(Error::Run {
            path: run.to_path_buf(),
            reason: format!("--resume needs {CHECKPOINT_FILE} here"),
        });
    }
    let lock = if root {
        Some(RunLock::acquire(run)?)
    } else {
        None
    };
    let mut c = read_run_config(run)?;
    // An edited run.json gets the checks of a fresh run.
    c.check().map_err(|e| Error::Run {
        path: run.join(RUN_FILE),
        reason: e.to_string(),
    })?;
    let ignored = ignored_on_resume(opts, &c);
    if !ignored.is_empty() && root {
        log::warn!(
            "--resume keeps the settings saved in {}; ignoring {}",
            run.join(RUN_FILE).display(),
            ignored.join(", ")
        );
    }
    c.data = opts.run.data.clone();
    Ok((c, lock))
}

/// A fresh run's checked settings from the command line, once rank 0 has found `--out` neither in
/// use nor holding a run.
fn fresh_config(opts: &TrainOptions, root: bool, world: usize) -> Result<RunConfig> {
    let run = opts.out.as_path();
    if root {
        // A folder another process trains into is named as in use, before it is named as a run.
        RunLock::refuse_if_held(run)?;
        refuse_existing_run(run)?;
    }
    opts.run.check()?;
    Ok(RunConfig {
        world_size: world,
        sampler_version: SAMPLER_VERSION,
        ..opts.run.clone()
    })
}

/// This process's images of the global batch, after refusing the runs that `world` processes
/// cannot train exactly.
fn local_batch_of_run(config: &RunConfig, run: &Path, world: usize) -> Result<usize> {
    let local = local_batch(config.batch, world)?;
    if world > 1 && config.arch == Architecture::PoseCnn {
        return Err(Error::invalid(
            "arch",
            config.arch,
            "trains in one process only: the RoI head's dropout masks and jitter are keyed by \
             the RoIs of the local batch, not by global batch positions",
        ));
    }
    if world > 1 && config.sampler_version < SAMPLER_VERSION {
        return Err(Error::Run {
            path: run.join(RUN_FILE),
            reason: format!(
                "the run was started with sampler version {} (dropout masks drawn over the whole \
                 batch), which only one process can continue exactly; resume it without \
                 --distributed, or start a new run",
                config.sampler_version
            ),
        });
    }
    Ok(local)
}

/// Opens the run's dataset and checks that it holds the objects of a resumed run's network; a
/// fresh run takes the dataset's objects into `config`.
fn open_training_dataset(
    config: &mut RunConfig,
    run: &Path,
    resume: bool,
) -> Result<Arc<dyn FrameSource>> {
    let dataset = crate::dataset::open_dataset(&config.data, config.format)?;
    match &config.objects {
        // A resumed run's network has the classes it was built with.
        Some(saved) if saved.objects() != dataset.objects().objects() => {
            return Err(Error::Run {
                path: run.join(RUN_FILE),
                reason: format!(
                    "the run trains for other objects than {} holds",
                    config.data.display()
                ),
            });
        }
        Some(_) => {}
        None if resume && dataset.objects() != &ycb_data::ycb_video_objects() => {
            return Err(Error::Run {
                path: run.join(RUN_FILE),
                reason: "the run trains YCB-Video's 21 classes; the dataset has other objects"
                    .to_string(),
            });
        }
        None => config.objects = Some(dataset.objects().clone()),
    }
    Ok(dataset)
}

/// Refuses a run with neither real nor synthetic training frames.
fn check_training_set(dataset: &dyn FrameSource, config: &RunConfig) -> Result<()> {
    let train_ids = dataset.image_set(&config.train_split)?;
    let synthetic = match &config.syn_split {
        _ if config.syn_ratio == 0.0 => Vec::new(),
        Some(split) => dataset.image_set(split)?,
        None => dataset.synthetic_frames()?,
    };
    if train_ids.is_empty() && synthetic.is_empty() {
        return Err(Error::invalid(
            "training set",
            &config.train_split,
            match &config.syn_split {
                Some(_) => "lists no frames and neither does --syn-split",
                None => "lists no frames and there is no data_syn/",
            },
        ));
    }
    Ok(())
}

/// The frames `--val-split held-out` validates on and training never draws: the last tenth of
/// the training split's videos or scenes (`frames::held_out_frames`); none for another split.
fn held_out_of_training(dataset: &dyn FrameSource, config: &RunConfig) -> Result<Vec<FrameId>> {
    if config.val_split != HELD_OUT_SPLIT {
        return Ok(Vec::new());
    }
    let held_out = held_out_frames(&dataset.image_set(&config.train_split)?, HELD_OUT_SHARE);
    if held_out.is_empty() {
        return Err(Error::invalid(
            "val-split",
            HELD_OUT_SPLIT,
            format!(
                "training split `{}` has too few frames to hold any out; name a split with --val-split",
                config.train_split
            ),
        ));
    }
    log::info!(
        "validating on {} frames held out of `{}` (its last tenth of videos or scenes), which training does not draw",
        held_out.len(),
        config.train_split
    );
    Ok(held_out)
}

/// The validation frames, loaded: on rank 0, which alone validates; none on the other ranks.
fn validation_frames(
    dataset: &dyn FrameSource,
    config: &RunConfig,
    held_out: &[FrameId],
    root: bool,
) -> Result<Vec<Example>> {
    let val_ids = match () {
        _ if !root => Vec::new(),
        _ if config.val_split == HELD_OUT_SPLIT => evenly_spaced(held_out, config.val_frames),
        _ => evenly_spaced(&dataset.image_set(&config.val_split)?, config.val_frames),
    };
    val_ids
        .iter()
        .map(|id| {
            let frame = load_frame(dataset, id, config.downsample)?;
            Ok(Example {
                targets: frame.targets()?,
                color: frame.color,
            })
        })
        .collect()
}

/// The run's network, initialised from its seed, and its momentum SGD; a run of an older sampler
/// draws its dropout masks over the whole batch.
fn new_network(config: &RunConfig, dev: &Device) -> Result<(Network, SgdMomentum)> {
    let net = Network::new(&config.model_config(), dev, config.seed)?;
    let sgd = SgdConfig {
        learning_rate: config.lr,
        lr_step: config.lr_step,
        ..SgdConfig::posecnn()
    };
    let optimizer = SgdMomentum::new(convposecnn_model::trainable_vars(&net.varmap, &[]), sgd);
    if config.sampler_version < SAMPLER_VERSION {
        net.model.dropout().set_keying(DropoutKeying::WholeBatch);
    }
    Ok((net, optimizer))
}

/// Loads a resumed run's checkpoint into `net` and `optimizer` and returns the training state saved
/// with it; once every rank has read both, rank 0 clears interrupted writes and later log lines.
fn resume_state(
    run: &Path,
    config: &RunConfig,
    net: &Network,
    optimizer: &mut SgdMomentum,
    comm: &dyn Collective,
    root: bool,
    world: usize,
) -> Result<TrainState> {
    let step = net.load_checkpoint(&run.join(CHECKPOINT_FILE), Some(optimizer))?;
    let state = state_for_checkpoint(run, step)?;
    // Every rank has read the checkpoint and its state before rank 0 rewrites them.
    comm.broadcast_u64(&mut [0])?;
    if root {
        crate::atomic::remove_interrupted_writes(run)?;
        truncate_log(&run.join(LOG_FILE), step)?;
    }
    net.model.dropout().set_calls(state.dropout_calls);
    if world != config.world_size && root {
        log::info!(
            "resuming a run started with {} process(es) with {world}",
            config.world_size
        );
    }
    Ok(state)
}

/// Starts a fresh run: the `--vgg16` backbone, if given, then on rank 0 the locked run folder
/// with `run.json`, the dataset's camera and an empty log; returns rank 0's lock.
fn start_run_folder(
    opts: &TrainOptions,
    config: &RunConfig,
    dataset_root: &Path,
    net: &Network,
    root: bool,
) -> Result<Option<RunLock>> {
    if let Some(path) = &opts.vgg16 {
        net.load_vgg16(path)?;
    }
    if !root {
        return Ok(None);
    }
    let run = opts.out.as_path();
    std::fs::create_dir_all(run).map_err(|e| Error::io(run, e))?;
    let lock = RunLock::acquire(run)?;
    // Another process may have started a run here between the first check and the lock.
    refuse_existing_run(run)?;
    write_json_atomic(&run.join(RUN_FILE), config)?;
    keep_dataset_camera(dataset_root, run)?;
    write_atomic(&run.join(LOG_FILE), b"")?;
    Ok(Some(lock))
}

/// The training state of a fresh run.
fn fresh_state() -> TrainState {
    TrainState {
        step: 0,
        dropout_calls: 0,
        best_val_loss: None,
        best_val_iou: None,
        bad_validations: 0,
        stopped_early: false,
    }
}

/// The trainer of `net` and `optimizer` with the run's losses (and the model points they need).
fn new_trainer(
    dataset: &dyn FrameSource,
    net: Network,
    optimizer: SgdMomentum,
    config: &RunConfig,
) -> Result<Trainer> {
    let points = if config.rot_loss.needs_model_points() {
        shape_points(dataset, &net)?
    } else {
        Vec::new()
    };
    let loss = LossConfig {
        hard_pixel_threshold: config.seg_hard_threshold,
        ..LossConfig::paper(config.rot_loss)
    };
    Ok(Trainer::new(
        net,
        loss,
        points,
        optimizer,
        config.warmup_steps,
        config.max_grad_norm,
        config.seed,
    ))
}

/// What the training steps of one invocation read: the run, its end, its clock and validation
/// frames, and this process's place among `comm`'s.
struct Steps<'a> {
    run: &'a Path,
    log_path: PathBuf,
    config: &'a RunConfig,
    /// The step to train up to (`--iters`).
    end: u64,
    time_limit: Option<Duration>,
    /// When this invocation's steps began: after its first checkpoint.
    started: Instant,
    /// Empty on ranks other than 0.
    val_batches: &'a [Example],
    root: bool,
    comm: &'a dyn Collective,
}

impl Steps<'_> {
    /// Trains from `state.step` up to the end, early stopping or the time limit; rank 0 logs,
    /// validates, checkpoints and broadcasts its decision after each step. Returns the last loss
    /// and whether the time limit ended the run before its end.
    fn run(
        &self,
        trainer: &mut Trainer,
        state: &mut TrainState,
        checkpoint_bytes: &mut u64,
        sampler: BatchSampler,
        progress: &mut dyn Progress,
    ) -> Result<(Option<f64>, bool)> {
        let mut last_loss = None;
        let mut timed_out = false;
        if state.step >= self.end || state.stopped_early {
            return Ok((last_loss, timed_out));
        }
        let batches = Loader::start_at(sampler, state.step)?;
        progress.start("train", self.end);
        progress.update(state.step, "");
        let mut val_note = String::new();
        for batch in batches {
            let batch = self.training_batch(batch, state.step)?;
            let outcome = trainer.step(&batch, state.step, self.comm)?;
            state.step += 1;
            last_loss = Some(outcome.losses.total);
            let out_of_time = self
                .time_limit
                .is_some_and(|limit| self.started.elapsed() >= limit);
            let last = state.step == self.end;
            if !self.root {
                match self.follow_root(state, last)? {
                    Some(out_of_time) => {
                        timed_out = out_of_time;
                        break;
                    }
                    None => continue,
                }
            }
            self.log_step(state.step, &outcome, progress, &val_note)?;
            let last = last || out_of_time;
            let val_every = self.config.val_every;
            let validate_now = last || (val_every > 0 && state.step.is_multiple_of(val_every));
            if validate_now && !self.val_batches.is_empty() {
                val_note = self.validate_and_keep_best(trainer, state)?;
            }
            self.comm
                .broadcast_u64(&mut [u64::from(state.stopped_early), u64::from(out_of_time)])?;
            let checkpoint_every = self.config.checkpoint_every.max(1);
            if state.stopped_early || last || state.step.is_multiple_of(checkpoint_every) {
                *checkpoint_bytes =
                    save_progress(self.run, state, &trainer.net, &trainer.optimizer)?;
            }
            if state.stopped_early || last {
                timed_out = out_of_time && state.step < self.end;
                break;
            }
        }
        progress.finish();
        Ok((last_loss, timed_out))
    }

    /// The loader's batch as examples; a frame that failed to load stops the run at `step`.
    fn training_batch(&self, batch: frames::Result<Batch>, step: u64) -> Result<Vec<Example>> {
        let batch = batch.map_err(|e| Error::Run {
            path: self.run.to_path_buf(),
            reason: format!(
                "training stopped after step {step}: {e}; its last checkpoint is kept, so fix the \
                 frame and pass --resume to continue, or remove the folder to start over"
            ),
        })?;
        Ok(batch.samples.into_iter().map(Example::from).collect())
    }

    /// On ranks other than 0: takes rank 0's decision after a step; `Some(timed out)` when the run
    /// ends here.
    fn follow_root(&self, state: &mut TrainState, last: bool) -> Result<Option<bool>> {
        // Rank 0's decision: [stopped early, out of time].
        let mut decision = [0u64; 2];
        self.comm.broadcast_u64(&mut decision)?;
        state.stopped_early = decision[0] != 0;
        let ends = state.stopped_early || last || decision[1] != 0;
        Ok(ends.then(|| decision[1] != 0 && state.step < self.end))
    }

    /// Rank 0's record of a step: its `train.jsonl` line and the progress line.
    fn log_step(
        &self,
        step: u64,
        outcome: &StepOutcome,
        progress: &mut dyn Progress,
        val_note: &str,
    ) -> Result<()> {
        let StepOutcome {
            losses,
            lr,
            grad_norm,
        } = *outcome;
        append_log(
            &self.log_path,
            &LogLine::Train {
                step,
                loss: losses.total,
                seg: losses.seg,
                vertex: losses.vertex,
                rot: losses.rot,
                lr,
                grad_norm,
            },
        )?;
        progress.update(
            step,
            &format!(
                "loss {:.4} seg {:.4} vertex {:.4} rot {:.4}{val_note}",
                losses.total, losses.seg, losses.vertex, losses.rot
            ),
        );
        Ok(())
    }

    /// Rank 0's validation after a step: its `train.jsonl` line, the bests and early stopping in
    /// `state`, and `best.safetensors` when the selected metric improved; returns the progress note.
    fn validate_and_keep_best(&self, trainer: &Trainer, state: &mut TrainState) -> Result<String> {
        let (v, seg_iou) = validate(trainer, self.val_batches)?;
        append_log(
            &self.log_path,
            &LogLine::Val {
                step: state.step,
                loss: v.total,
                seg: v.seg,
                vertex: v.vertex,
                rot: v.rot,
                seg_iou,
            },
        )?;
        let note = format!(
            " | val loss {:.4} IoU {}",
            v.total,
            seg_iou.map_or("-".to_string(), |i| format!("{i:.3}"))
        );
        if record_validation(state, self.config, v.total, seg_iou) {
            trainer
                .net
                .save_checkpoint(&self.run.join(BEST_FILE), None, state.step)?;
        }
        Ok(note)
    }
}

/// Records a validation's loss and segmentation IoU in `state`: the bests, the validations without
/// improvement and early stopping; returns whether the metric `best.safetensors` follows improved.
fn record_validation(
    state: &mut TrainState,
    config: &RunConfig,
    loss: f64,
    seg_iou: Option<f64>,
) -> bool {
    let lower_loss = state.best_val_loss.is_none_or(|(best, _)| loss < best);
    // Frames whose objects no pixel shows or predicts have no IoU: 0 here.
    let iou = seg_iou.unwrap_or(0.0);
    let higher_iou = state.best_val_iou.is_none_or(|(best, _)| iou > best);
    if lower_loss {
        state.best_val_loss = Some((loss, state.step));
    }
    if higher_iou {
        state.best_val_iou = Some((iou, state.step));
    }
    let improved = match config.select_on {
        Selection::ValLoss => lower_loss,
        Selection::ValIou => higher_iou,
    };
    if improved {
        state.bad_validations = 0;
    } else {
        state.bad_validations += 1;
        if config.patience > 0 && state.bad_validations >= config.patience {
            state.stopped_early = true;
        }
    }
    improved
}

/// FNV-1a over the bytes of every trained variable and momentum buffer, in name order.
fn state_hash(trainer: &Trainer) -> Result<u64> {
    let mut hash = 0xcbf2_9ce4_8422_2325u64;
    let mut add = |t: &candle_core::Tensor| -> Result<()> {
        let values = t
            .flatten_all()
            .and_then(|t| t.to_dtype(candle_core::DType::F32))
            .and_then(|t| t.to_vec1::<f32>())
            .map_err(crate::network::model_err("hashing the weights"))?;
        for b in values.iter().flat_map(|v| v.to_bits().to_le_bytes()) {
            hash = (hash ^ u64::from(b)).wrapping_mul(0x100_0000_01b3);
        }
        Ok(())
    };
    for (_, var) in convposecnn_model::trainable_vars(&trainer.net.varmap, &[]) {
        add(var.as_tensor())?;
    }
    for velocity in trainer.optimizer.velocity().values() {
        add(velocity)?;
    }
    Ok(hash)
}

/// Checks that every rank holds the same weights and momentum, bit for bit, after `step`; returns
/// their hash.
fn check_ranks_agree(trainer: &Trainer, comm: &dyn Collective, step: u64) -> Result<u64> {
    let mine = state_hash(trainer)?;
    let mut agreed = [0u64];
    if let Some(all) = comm.gather_bytes(&mine.to_le_bytes())? {
        let hashes: Vec<u64> = all
            .iter()
            .map(|b| u64::from_le_bytes(b.as_slice().try_into().unwrap_or([0; 8])))
            .collect();
        agreed[0] = u64::from(hashes.iter().all(|&h| h == mine));
        if agreed[0] == 0 {
            log::error!("weight hashes by rank after step {step}: {hashes:016x?}");
        }
    }
    comm.broadcast_u64(&mut agreed)?;
    if agreed[0] == 0 {
        return Err(crate::distributed::collective_error(
            "training",
            format!("the ranks' weights or momentum differ after step {step}"),
        ));
    }
    Ok(mine)
}

/// Mean losses over the validation frames, one at a time, without dropout, and the class-wise mean
/// IoU of their predicted segmentation.
fn validate(trainer: &Trainer, frames: &[Example]) -> Result<(Losses, Option<f64>)> {
    let mut sum = Losses::default();
    let mut segmentation = adds_metrics::SegmentationCounts::new();
    for e in frames {
        let (l, _, out) = trainer.losses(std::slice::from_ref(e), None, &SingleProcess)?;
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

#[cfg(test)]
mod tests {
    use super::{evenly_spaced, ignored_on_resume};
    use crate::options::{DeviceKind, TrainOptions};
    use crate::run_folder::RunConfig;

    #[test]
    fn a_resume_names_every_typed_setting_it_ignores_and_no_other() {
        let saved: RunConfig =
            serde_json::from_str(include_str!("../../../models/lmo-small/run.json"))
                .expect("the shipped run.json");
        let mut given = saved.clone();
        given.data = "elsewhere".into();
        given.lr = 0.5;
        given.seg_score = convposecnn_model::SegmentationScore::Relu;
        given.augment = !saved.augment;
        given.lr_step = 80_000;
        given.val_every = 7;
        let opts = |typed: &[&str]| TrainOptions {
            run: given.clone(),
            out: "run".into(),
            iters: 1,
            vgg16: None,
            device: DeviceKind::Cpu,
            resume: true,
            typed_options: Some(typed.iter().map(|t| t.to_string()).collect()),
            time_limit: None,
        };
        let typed = ["data", "lr", "seg_score", "no_augment", "lr_step"];
        assert_eq!(
            ignored_on_resume(&opts(&typed), &saved),
            [
                format!(
                    "--no-augment {} (the run has {})",
                    saved.augment, !saved.augment
                ),
                "--lr 0.5 (the run has 0.01)".to_string(),
                "--lr-step 80000 (the run has none)".to_string(),
                "--seg-score the default (the run has linear)".to_string(),
            ]
        );
        // A setting that differs only by its default, not typed, is not named.
        assert!(ignored_on_resume(&opts(&[]), &saved).is_empty());
    }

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
