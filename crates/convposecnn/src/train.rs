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
use crate::options::TrainOptions;
use crate::progress::Progress;
use crate::run_folder::{
    BEST_FILE, CHECKPOINT_FILE, LOG_FILE, LogLine, RUN_FILE, RunConfig, RunLock, SAMPLER_VERSION,
    Selection, TrainState, append_log, keep_dataset_camera, read_run_config, refuse_existing_run,
    save_progress, state_for_checkpoint, truncate_log,
};
use crate::step::{Example, Losses, StepOutcome, Trainer, shape_points};
use convposecnn_model::heads::DropoutKeying;
use convposecnn_model::{Architecture, LossConfig, SgdConfig, SgdMomentum};
use frames::augment::{AugmentConfig, BackgroundSource};
use frames::{BadFramePolicy, BatchSampler, Loader, LoaderConfig};
use std::path::PathBuf;
use std::time::Instant;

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
fn loader_config(config: &RunConfig, share: (usize, usize)) -> Result<LoaderConfig> {
    Ok(LoaderConfig {
        batch_size: share.1,
        first_position: share.0,
        synthetic_probability: config.syn_ratio,
        real_image_set: config.train_split.clone(),
        synthetic_image_set: config.syn_split.clone(),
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

/// How a resumed run prints one of its settings, for the warning that names ignored options.
type ShowSetting = fn(&RunConfig) -> String;

/// The flags a resumed run's saved settings override, each with how it prints a setting.
const RESUMED_SETTINGS: [(&str, ShowSetting); 24] = [
    ("--preset", |c| c.preset.to_string()),
    ("--arch", |c| c.arch.to_string()),
    ("--format", |c| {
        c.format
            .map_or_else(|| "recognised".to_string(), |f| f.to_string())
    }),
    ("--rot-loss", |c| c.rot_loss.to_string()),
    ("--lr", |c| c.lr.to_string()),
    ("--batch", |c| c.batch.to_string()),
    ("--seed", |c| c.seed.to_string()),
    ("--downsample", |c| c.downsample.to_string()),
    ("--syn-ratio", |c| c.syn_ratio.to_string()),
    ("--syn-split", |c| {
        c.syn_split.clone().unwrap_or_else(|| "none".to_string())
    }),
    ("--select-on", |c| c.select_on.to_string()),
    ("--train-split", |c| c.train_split.clone()),
    ("--val-split", |c| c.val_split.clone()),
    ("--val-every", |c| c.val_every.to_string()),
    ("--val-frames", |c| c.val_frames.to_string()),
    ("--patience", |c| c.patience.to_string()),
    ("--checkpoint-every", |c| c.checkpoint_every.to_string()),
    ("--warmup-steps", |c| c.warmup_steps.to_string()),
    ("--max-grad-norm", |c| optional(c.max_grad_norm)),
    ("--lr-step", |c| {
        if c.lr_step == u64::MAX {
            "none".to_string()
        } else {
            c.lr_step.to_string()
        }
    }),
    ("--seg-hard-threshold", |c| optional(c.seg_hard_threshold)),
    ("--seg-score", |c| c.seg_score.to_string()),
    ("--backgrounds", |c| {
        c.backgrounds
            .as_ref()
            .map_or("none".to_string(), |p| p.display().to_string())
    }),
    ("--no-augment", |c| (!c.augment).to_string()),
];

fn optional(v: Option<f64>) -> String {
    v.map_or("none".to_string(), |v| v.to_string())
}

/// The options of a resumed run's command line that differ from its saved settings, which win.
fn ignored_on_resume(opts: &TrainOptions, saved: &RunConfig) -> Vec<String> {
    let typed = |flag: &str| {
        let id = flag.trim_start_matches('-').replace('-', "_");
        opts.typed_options
            .as_ref()
            .is_none_or(|typed| typed.contains(&id))
    };
    RESUMED_SETTINGS
        .iter()
        .filter_map(|(flag, show)| {
            let (given, kept) = (show(&opts.run), show(saved));
            (given != kept && typed(flag)).then(|| format!("{flag} {given} (the run has {kept})"))
        })
        .collect()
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
        if root {
            lock = Some(RunLock::acquire(run)?);
        }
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
        c
    } else {
        if root {
            // A folder another process trains into is named as in use, before it is named as a run.
            RunLock::refuse_if_held(run)?;
            refuse_existing_run(run)?;
        }
        opts.run.check()?;
        RunConfig {
            world_size: world,
            sampler_version: SAMPLER_VERSION,
            ..opts.run.clone()
        }
    };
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
    let dataset = crate::dataset::open_dataset(&config.data, config.format)?;
    let mut config = config;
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
        None if opts.resume && dataset.objects() != &ycb_data::ycb_video_objects() => {
            return Err(Error::Run {
                path: run.join(RUN_FILE),
                reason: "the run trains YCB-Video's 21 classes; the dataset has other objects"
                    .to_string(),
            });
        }
        None => config.objects = Some(dataset.objects().clone()),
    }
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
    // Rank 0 alone validates.
    let val_ids = if root {
        evenly_spaced(&dataset.image_set(&config.val_split)?, config.val_frames)
    } else {
        Vec::new()
    };

    // Loaded before anything is written: a bad validation frame leaves no run folder behind.
    let val_batches: Vec<Example> = val_ids
        .iter()
        .map(|id| {
            let frame = load_frame(dataset.as_ref(), id, config.downsample)?;
            Ok(Example {
                targets: frame.targets()?,
                color: frame.color,
            })
        })
        .collect::<Result<_>>()?;
    // The background folder is listed before anything is written, too.
    let share = (comm.rank() * local, local);
    let sampler = BatchSampler::new(dataset.clone(), loader_config(&config, share)?)?;

    let dev = device(opts.device)?;
    // On GPUs in an `nccl` build, NCCL sums the gradients; MPI does everything else.
    let device_group = comm.for_device(&dev)?;
    let comm: &dyn Collective = device_group.as_deref().unwrap_or(comm);
    let net = Network::new(&config.model_config(), &dev, config.seed)?;
    let sgd = SgdConfig {
        learning_rate: config.lr,
        lr_step: config.lr_step,
        ..SgdConfig::posecnn()
    };
    let mut optimizer = SgdMomentum::new(convposecnn_model::trainable_vars(&net.varmap, &[]), sgd);
    let log_path = run.join(LOG_FILE);
    if config.sampler_version < SAMPLER_VERSION {
        net.model.dropout().set_keying(DropoutKeying::WholeBatch);
    }
    let mut state = if opts.resume {
        let step = net.load_checkpoint(&checkpoint_path, Some(&mut optimizer))?;
        let state = state_for_checkpoint(run, step)?;
        // Every rank has read the checkpoint and its state before rank 0 rewrites them.
        comm.broadcast_u64(&mut [0])?;
        if root {
            crate::atomic::remove_interrupted_writes(run)?;
            truncate_log(&log_path, step)?;
        }
        net.model.dropout().set_calls(state.dropout_calls);
        if world != config.world_size && root {
            log::info!(
                "resuming a run started with {} process(es) with {world}",
                config.world_size
            );
        }
        state
    } else {
        if let Some(path) = &opts.vgg16 {
            net.load_vgg16(path)?;
        }
        if root {
            std::fs::create_dir_all(run).map_err(|e| Error::io(run, e))?;
            lock = Some(RunLock::acquire(run)?);
            // Another process may have started a run here between the first check and the lock.
            refuse_existing_run(run)?;
            write_json_atomic(&run.join(RUN_FILE), &config)?;
            keep_dataset_camera(dataset.root(), run)?;
            write_atomic(&log_path, b"")?;
        }
        TrainState {
            step: 0,
            dropout_calls: 0,
            best_val_loss: None,
            best_val_iou: None,
            bad_validations: 0,
            stopped_early: false,
        }
    };
    let start_step = state.step;
    let points = if config.rot_loss.needs_model_points() {
        shape_points(dataset.as_ref(), &net)?
    } else {
        Vec::new()
    };
    let loss = LossConfig {
        hard_pixel_threshold: config.seg_hard_threshold,
        ..LossConfig::paper(config.rot_loss)
    };
    let mut trainer = Trainer::new(
        net,
        loss,
        points,
        optimizer,
        config.warmup_steps,
        config.max_grad_norm,
        config.seed,
    );
    let mut checkpoint_bytes = if root {
        save_progress(run, &mut state, &trainer.net, &trainer.optimizer)?
    } else {
        0
    };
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
            let StepOutcome {
                losses,
                lr,
                grad_norm,
            } = trainer.step(&batch, state.step, comm)?;
            state.step += 1;
            last_loss = Some(losses.total);
            let out_of_time = opts
                .time_limit
                .is_some_and(|limit| started.elapsed() >= limit);
            let last = state.step == end;
            if !root {
                // Rank 0's decision: [stopped early, out of time].
                let mut decision = [0u64; 2];
                comm.broadcast_u64(&mut decision)?;
                state.stopped_early = decision[0] != 0;
                if state.stopped_early || last || decision[1] != 0 {
                    timed_out = decision[1] != 0 && state.step < end;
                    break;
                }
                continue;
            }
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
            let last = last || out_of_time;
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
                let lower_loss = state.best_val_loss.is_none_or(|(best, _)| v.total < best);
                // Frames whose objects no pixel shows or predicts have no IoU: 0 here.
                let iou = seg_iou.unwrap_or(0.0);
                let higher_iou = state.best_val_iou.is_none_or(|(best, _)| iou > best);
                if lower_loss {
                    state.best_val_loss = Some((v.total, state.step));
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
            comm.broadcast_u64(&mut [u64::from(state.stopped_early), u64::from(out_of_time)])?;
            if state.stopped_early || last || state.step % config.checkpoint_every.max(1) == 0 {
                checkpoint_bytes =
                    save_progress(run, &mut state, &trainer.net, &trainer.optimizer)?;
            }
            if state.stopped_early || last {
                timed_out = out_of_time && state.step < end;
                break;
            }
        }
        progress.finish();
    }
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
        seconds: started.elapsed().as_secs_f64(),
        checkpoint_bytes,
        processes: world,
        state_hash,
    })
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
