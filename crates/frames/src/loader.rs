//! Training sampling and the prefetching, deterministic batch `Loader`.
//!
//! Sample k of batch i is drawn from generators of its own, seeded from the loader seed, i and k,
//! so the batch sequence depends only on the seed and the files, never on thread timing (nor on
//! how many processes split the batch: k is the sample's global position). Worker `w`
//! of `W` builds batches `w, w + W, …` into its own bounded queue, and the consumer reads the queues in
//! turn; PNG decoding, compositing, augmentation and target building all happen on the workers.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::{Receiver, SyncSender, sync_channel};
use std::thread::JoinHandle;

use image::RgbImage;
use nalgebra::Matrix3;
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};

use crate::augment::{AugmentConfig, BackgroundSource, augment, composite};
use crate::error::{Error, Result};
use crate::frame::{FrameId, FrameOptions};
use crate::resize::downsample_frame;
use crate::source::FrameSource;
use crate::targets::TrainingTargets;

/// What to do with a frame that fails to load or check.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum BadFramePolicy {
    /// The batch is an error naming the file.
    Fail,
    /// `log::warn!` the error and draw another frame (at most `max_draws_per_sample` draws).
    SkipWithWarning,
}

/// Loader settings.
#[derive(Clone, Debug, PartialEq)]
pub struct LoaderConfig {
    /// Frames per batch (PoseCNN: 2).
    pub batch_size: usize,
    /// The global batch position of this loader's first sample: a data-parallel process that
    /// computes positions `p .. p + batch_size` of a larger global batch draws exactly the
    /// samples a single process of the whole batch draws there (0 for a single process).
    pub first_position: usize,
    /// Probability that a sample is a synthetic frame (the paper's 0.8); only real frames are
    /// drawn when there are no synthetic ones, only synthetic ones when the real set is empty.
    pub synthetic_probability: f64,
    /// Image set of the real frames (`train`).
    pub real_image_set: String,
    /// Where the synthetic frames come from: `None`, the dataset's `data_syn/` frames, composited
    /// onto backgrounds; `Some(set)`, the frames of an image set or BOP split of rendered images
    /// (`train_pbr`), taken with the backgrounds they were rendered with.
    pub synthetic_image_set: Option<String>,
    /// Frames of the real image set that are never drawn: those a run validates on
    /// ([`held_out_frames`]).
    pub held_out: Vec<FrameId>,
    /// Backgrounds pasted behind synthetic frames.
    pub background: BackgroundSource,
    /// Colour augmentation, `None` for none.
    pub augment: Option<AugmentConfig>,
    /// Integer downsampling factor applied after loading (1 = full resolution).
    pub downsample: u32,
    /// Worker threads.
    pub workers: usize,
    /// Batches each worker may have ready ahead of the consumer.
    pub prefetch_per_worker: usize,
    /// Seed of every random choice.
    pub seed: u64,
    /// Handling of unreadable or inconsistent frames.
    pub on_bad_frame: BadFramePolicy,
    /// Frame draws per sample before giving up under [`BadFramePolicy::SkipWithWarning`].
    pub max_draws_per_sample: usize,
}

impl LoaderConfig {
    /// PoseCNN's training setting: batches of 2, synthetic with probability 0.8, procedural
    /// backgrounds, PoseCNN augmentation, full resolution, 2 workers.
    pub fn posecnn(seed: u64) -> Self {
        Self {
            batch_size: 2,
            first_position: 0,
            synthetic_probability: 0.8,
            real_image_set: "train".to_string(),
            synthetic_image_set: None,
            held_out: Vec::new(),
            background: BackgroundSource::Procedural,
            augment: Some(AugmentConfig::posecnn()),
            downsample: 1,
            workers: 2,
            prefetch_per_worker: 2,
            seed,
            on_bad_frame: BadFramePolicy::Fail,
            max_draws_per_sample: 100,
        }
    }
}

/// One training sample.
#[derive(Clone, Debug, PartialEq)]
pub struct Sample {
    /// Which frame.
    pub id: FrameId,
    /// The network input: RGB8 after compositing and augmentation.
    pub image: RgbImage,
    /// Its targets, at the image's resolution.
    pub targets: TrainingTargets,
    /// K at the image's resolution.
    pub intrinsic_matrix: Matrix3<f64>,
}

/// The frames a run validates on when it holds them out of its training split: every frame of
/// the last `share` of its videos (YCB-Video) or scenes (BOP), at least one, in the split's
/// order; a split of a single video or scene gives its last `share` of frames, one block, as
/// neighbouring frames are nearly the same view. Empty for an empty split.
pub fn held_out_frames(ids: &[FrameId], share: f64) -> Vec<FrameId> {
    let group = |id: &FrameId| match *id {
        FrameId::Video { video, .. } => Some(video),
        FrameId::Bop { scene, .. } => Some(scene),
        FrameId::Synthetic { .. } => None,
    };
    let mut groups: Vec<Option<u32>> = ids.iter().map(group).collect();
    groups.sort_unstable();
    groups.dedup();
    let keep_back = |n: usize| ((n as f64 * share).ceil() as usize).clamp(1, n.max(1));
    if groups.len() > 1 {
        let held: Vec<Option<u32>> = groups.split_off(groups.len() - keep_back(groups.len()));
        ids.iter()
            .filter(|id| held.contains(&group(id)))
            .copied()
            .collect()
    } else if ids.len() > 1 {
        ids[ids.len() - keep_back(ids.len())..].to_vec()
    } else {
        Vec::new()
    }
}

/// One batch; `index` counts from 0 in loader order.
#[derive(Clone, Debug, PartialEq)]
pub struct Batch {
    /// Position in the sequence.
    pub index: u64,
    /// `batch_size` samples.
    pub samples: Vec<Sample>,
}

/// Draws samples and batches synchronously; the [`Loader`] runs one on each worker.
#[derive(Clone, Debug)]
pub struct BatchSampler {
    dataset: Arc<dyn FrameSource>,
    real: Vec<FrameId>,
    synthetic: Vec<FrameId>,
    config: LoaderConfig,
}

impl BatchSampler {
    /// Lists the real image set and `data_syn/`; fails when both are empty or a knob is out of range.
    pub fn new(dataset: Arc<dyn FrameSource>, config: LoaderConfig) -> Result<Self> {
        if config.batch_size == 0 || config.workers == 0 || config.downsample == 0 {
            return Err(Error::Config {
                reason: "batch_size, workers and downsample must be at least 1".to_string(),
            });
        }
        if !(0.0..=1.0).contains(&config.synthetic_probability) {
            return Err(Error::Config {
                reason: format!(
                    "synthetic_probability {} is outside 0..=1",
                    config.synthetic_probability
                ),
            });
        }
        let real = match dataset.image_set(&config.real_image_set) {
            Ok(ids) => ids,
            Err(Error::Io { path, source }) if source.kind() == std::io::ErrorKind::NotFound => {
                log::warn!(
                    "{}: no real image set, training on synthetic frames only",
                    path.display()
                );
                Vec::new()
            }
            Err(e) => return Err(e),
        };
        let real = if config.held_out.is_empty() {
            real
        } else {
            let held_out: std::collections::HashSet<&FrameId> = config.held_out.iter().collect();
            real.into_iter()
                .filter(|id| !held_out.contains(id))
                .collect()
        };
        let synthetic = match &config.synthetic_image_set {
            Some(set) => dataset.image_set(set)?,
            None => dataset.synthetic_frames()?,
        };
        if real.is_empty() && synthetic.is_empty() {
            let synthetic_source = match &config.synthetic_image_set {
                Some(set) => format!("image set `{set}`"),
                None => "data_syn/".to_string(),
            };
            return Err(Error::Config {
                reason: format!(
                    "{}: neither image set `{}` nor {synthetic_source} has frames",
                    dataset.root().display(),
                    config.real_image_set
                ),
            });
        }
        Ok(Self {
            dataset,
            real,
            synthetic,
            config,
        })
    }

    /// The settings.
    pub fn config(&self) -> &LoaderConfig {
        &self.config
    }

    /// Batch `index` of the sequence for this sampler's seed: the samples at global positions
    /// `first_position .. first_position + batch_size`.
    pub fn batch(&self, index: u64) -> Result<Batch> {
        let first = self.config.first_position;
        let samples = (first..first + self.config.batch_size)
            .map(|position| self.sample_at(index, position))
            .collect::<Result<_>>()?;
        Ok(Batch { index, samples })
    }

    /// Sample `position` of batch `index`. Each has two generators of its own, seeded from
    /// (seed, index, position): one picks the frame, the other draws its background and its
    /// augmentation. So the frames do not depend on the augmentation settings, nor a sample on
    /// the others of its batch.
    pub fn sample_at(&self, index: u64, position: usize) -> Result<Sample> {
        let stream = |purpose: u64| {
            let key = index
                .wrapping_mul(0x9E37_79B9_7F4A_7C15)
                .wrapping_add((position as u64).wrapping_mul(0xBF58_476D_1CE4_E5B9))
                .wrapping_add(purpose.wrapping_mul(0x94D0_49BB_1331_11EB));
            StdRng::seed_from_u64(self.config.seed ^ key)
        };
        self.sample(&mut stream(0), &mut stream(1))
    }

    /// Draws one sample with `pick` choosing frames and `look` their background and augmentation,
    /// retrying bad frames as the policy says.
    pub fn sample(&self, pick: &mut impl Rng, look: &mut impl Rng) -> Result<Sample> {
        let rng = pick;
        let mut last_error = None;
        for _ in 0..self.config.max_draws_per_sample.max(1) {
            let synthetic = if self.real.is_empty() {
                true
            } else if self.synthetic.is_empty() {
                false
            } else {
                rng.random_bool(self.config.synthetic_probability)
            };
            let pool = if synthetic {
                &self.synthetic
            } else {
                &self.real
            };
            let id = pool[rng.random_range(0..pool.len())];
            match self.build_sample(&id, synthetic, look) {
                Ok(sample) => return Ok(sample),
                Err(e) if self.config.on_bad_frame == BadFramePolicy::SkipWithWarning => {
                    log::warn!("skipping frame {id}: {e}");
                    last_error = Some(e);
                }
                Err(e) => return Err(e),
            }
        }
        Err(last_error.unwrap_or_else(|| Error::Config {
            reason: "max_draws_per_sample is 0".to_string(),
        }))
    }

    /// Loads, composites (`data_syn/` frames), downsamples, augments and builds the targets of
    /// one frame.
    pub fn build_sample(
        &self,
        id: &FrameId,
        synthetic: bool,
        rng: &mut impl Rng,
    ) -> Result<Sample> {
        let frame = self.dataset.frame_with(id, &FrameOptions::for_training())?;
        let frame = downsample_frame(&frame, self.config.downsample)?;
        let mut image = frame.color.clone();
        if synthetic && self.config.synthetic_image_set.is_none() {
            let background = self
                .config
                .background
                .draw(frame.width, frame.height, rng)?;
            composite(&mut image, &frame.background_mask(), &background)?;
        }
        if let Some(config) = &self.config.augment {
            augment(&mut image, rng, config);
        }
        Ok(Sample {
            id: *id,
            image,
            targets: frame.targets()?,
            intrinsic_matrix: frame.meta.intrinsic_matrix,
        })
    }
}

/// Prefetches batches on background threads into bounded queues; yields them in index order.
pub struct Loader {
    queues: Vec<Receiver<Result<Batch>>>,
    next: u64,
    stop: Arc<AtomicBool>,
    workers: Vec<JoinHandle<()>>,
}

impl Loader {
    /// Starts `config.workers` threads, each running a copy of the sampler, from batch 0.
    pub fn start(sampler: BatchSampler) -> Result<Loader> {
        Self::start_at(sampler, 0)
    }

    /// Starts the sequence at batch `first`: a resumed run gets exactly the batches an uninterrupted
    /// one would have had, because batch `i` depends only on the seed, `i` and the files.
    pub fn start_at(sampler: BatchSampler, first: u64) -> Result<Loader> {
        let workers = sampler.config.workers;
        let depth = sampler.config.prefetch_per_worker.max(1);
        let stop = Arc::new(AtomicBool::new(false));
        let mut queues = Vec::with_capacity(workers);
        let mut handles = Vec::with_capacity(workers);
        for w in 0..workers {
            let (tx, rx) = sync_channel(depth);
            let sampler = sampler.clone();
            let stop = Arc::clone(&stop);
            let handle = std::thread::Builder::new()
                .name(format!("ycb-loader-{w}"))
                .spawn(move || worker(sampler, first + w as u64, workers as u64, tx, stop))
                .map_err(|e| Error::LoaderStopped {
                    reason: format!("cannot spawn worker {w}: {e}"),
                })?;
            queues.push(rx);
            handles.push(handle);
        }
        Ok(Loader {
            queues,
            next: 0,
            stop,
            workers: handles,
        })
    }

    /// The next batch in index order (an `Err` for a batch that failed; later batches still come).
    pub fn next_batch(&mut self) -> Result<Batch> {
        let queue = &self.queues[(self.next % self.queues.len() as u64) as usize];
        self.next += 1;
        queue.recv().map_err(|_| Error::LoaderStopped {
            reason: "a worker thread ended".to_string(),
        })?
    }
}

impl Iterator for Loader {
    type Item = Result<Batch>;

    fn next(&mut self) -> Option<Self::Item> {
        Some(self.next_batch())
    }
}

impl Drop for Loader {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        // Dropping the receivers makes any blocked `send` fail, so every worker ends.
        self.queues.clear();
        for handle in self.workers.drain(..) {
            if handle.join().is_err() {
                log::warn!("a loader worker panicked");
            }
        }
    }
}

fn worker(
    sampler: BatchSampler,
    first: u64,
    stride: u64,
    tx: SyncSender<Result<Batch>>,
    stop: Arc<AtomicBool>,
) {
    let mut index = first;
    while !stop.load(Ordering::Relaxed) {
        if tx.send(sampler.batch(index)).is_err() {
            return;
        }
        index += stride;
    }
}
