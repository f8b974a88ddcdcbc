//! `convposecnn bench`: the paper's timing tables measured here — training it/s, inference time per frame
//! (forward pass, Hough voting, each aggregation) and model size.

use crate::error::{Error, Result};
use crate::estimate::QuaternionSelection;
use crate::estimate::{DenseFields, EstimateConfig, estimate_poses, estimate_roi_poses};
use crate::network::{Network, device, fields_from_output, model_err};
use crate::options::{AggSpec, Architecture};
use crate::options::{BenchOptions, check_batch, check_network_size};
use crate::progress::Progress;
use crate::step::{Example, ShapeModel, Trainer};
use candle_core::{Device, Tensor};
use convposecnn_model::ModelConfig;
use convposecnn_model::{LossConfig, RotationLoss, SgdConfig, SgdMomentum};
use frames::TrainingTargets;
use image::RgbImage;
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use std::time::{Duration, Instant};

/// Share of the dense quaternions replaced by random ones in the aggregation workload (the quat-agg benches use 20 %).
const OUTLIER_FRACTION: f64 = 0.2;
/// Angular noise of the inlier quaternions, radians.
const INLIER_NOISE_RAD: f32 = 0.1;

/// The measured figures.
#[derive(Debug, Clone)]
pub struct BenchReport {
    /// The preset and resolution measured.
    pub preset: String,
    /// The rotation branch: `convposecnn` or `posecnn`.
    pub arch: String,
    /// How the CPU computed the 3×3 convolutions: `auto`, `winograd` or `im2col`.
    pub conv: String,
    /// PoseCNN: seconds of the RoI head on the Hough layer's boxes of the timing frame (pooling,
    /// fc6–fc8, the move to the CPU); `None` for ConvPoseCNN.
    pub roi_head_s: Option<f64>,
    /// Network input width × height.
    pub resolution: (u32, u32),
    /// Images per training batch.
    pub batch: usize,
    /// Training iterations per second.
    pub train_it_per_s: f64,
    /// Median seconds of one training step (forward, losses, backward, SGD update).
    pub train_step_s: f64,
    /// Seconds per forward pass of one image, including the move of its outputs into per-image fields.
    pub forward_s: f64,
    /// Median seconds of the network's forward pass alone, one image, inference mode.
    pub network_forward_s: f64,
    /// Seconds of Hough voting on the 640×480, 5-object frame of `hough_vote::testing`.
    pub hough_s: f64,
    /// Objects and dense samples in that frame.
    pub objects: usize,
    /// Dense samples over all objects.
    pub samples: usize,
    /// Seconds per frame of each aggregation, over all objects.
    pub aggregations: Vec<(String, f64)>,
    /// Scalar parameters.
    pub parameters: usize,
    /// The process's peak resident memory in MiB after the benchmark (the training steps, the
    /// forward passes and everything before them), where the system reports it (Linux).
    pub peak_rss_mib: Option<f64>,
    /// Size of a weights-only checkpoint in bytes (f32).
    pub checkpoint_bytes: usize,
}

impl std::fmt::Display for BenchReport {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let ms = |s: f64| s * 1000.0;
        writeln!(f, "| quantity | value |")?;
        writeln!(f, "| --- | ---: |")?;
        writeln!(
            f,
            "| network | {}, preset {} at {}x{}, {} convolutions |",
            self.arch, self.preset, self.resolution.0, self.resolution.1, self.conv
        )?;
        writeln!(
            f,
            "| training, batch {} | {:.3} it/s |",
            self.batch, self.train_it_per_s
        )?;
        writeln!(
            f,
            "| training step, batch {} (median) | {:.3} s |",
            self.batch, self.train_step_s
        )?;
        writeln!(
            f,
            "| forward pass, 1 image | {:.1} ms |",
            ms(self.forward_s)
        )?;
        writeln!(
            f,
            "| network forward alone, 1 image (median) | {:.1} ms |",
            ms(self.network_forward_s)
        )?;
        writeln!(
            f,
            "| Hough voting, 640x480, {} objects | {:.2} ms |",
            self.objects,
            ms(self.hough_s)
        )?;
        if let Some(roi) = self.roi_head_s {
            writeln!(f, "| RoI head, {} RoIs | {:.2} ms |", self.objects, ms(roi))?;
        }
        for (name, s) in &self.aggregations {
            writeln!(
                f,
                "| aggregation {name}, {} samples | {:.3} ms |",
                self.samples,
                ms(*s)
            )?;
        }
        let rotation = self
            .roi_head_s
            .or_else(|| self.aggregations.first().map(|(_, s)| *s));
        if let Some(rotation) = rotation {
            let what = match (&self.roi_head_s, self.aggregations.first()) {
                (Some(_), _) => "RoI head".to_string(),
                (None, Some((name, _))) => name.clone(),
                (None, None) => String::new(),
            };
            writeln!(
                f,
                "| total per frame: forward, Hough, {what} | {:.1} ms |",
                ms(self.forward_s + self.hough_s + rotation)
            )?;
        }
        writeln!(f, "| parameters | {} |", self.parameters)?;
        if let Some(mib) = self.peak_rss_mib {
            writeln!(f, "| peak resident memory of the process | {mib:.0} MiB |")?;
        }
        write!(
            f,
            "| checkpoint (weights, f32) | {:.2} MiB |",
            self.checkpoint_bytes as f64 / (1024.0 * 1024.0)
        )
    }
}

impl BenchReport {
    /// The report as one JSON object, with the same field names as the struct.
    pub fn to_json(&self) -> serde_json::Value {
        serde_json::json!({
            "preset": self.preset,
            "arch": self.arch,
            "conv": self.conv,
            "roi_head_s": self.roi_head_s,
            "width": self.resolution.0,
            "height": self.resolution.1,
            "batch": self.batch,
            "train_it_per_s": self.train_it_per_s,
            "train_step_s": self.train_step_s,
            "forward_s": self.forward_s,
            "network_forward_s": self.network_forward_s,
            "hough_s": self.hough_s,
            "objects": self.objects,
            "samples": self.samples,
            "aggregations": self.aggregations
                .iter()
                .map(|(name, s)| serde_json::json!({ "name": name, "s": s }))
                .collect::<Vec<_>>(),
            "parameters": self.parameters,
            "checkpoint_bytes": self.checkpoint_bytes,
            "peak_rss_mib": self.peak_rss_mib,
        })
    }
}

/// The process's peak resident set (`VmHWM` of `/proc/self/status`) in MiB; `None` where there
/// is no such file.
fn peak_rss_mib() -> Option<f64> {
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = status.lines().find(|l| l.starts_with("VmHWM:"))?;
    let kib: f64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kib / 1024.0)
}

/// The median of `samples` in seconds; 0 for none.
fn median_s(mut samples: Vec<Duration>) -> f64 {
    samples.sort();
    match samples.len() {
        0 => 0.0,
        n if n % 2 == 1 => samples[n / 2].as_secs_f64(),
        n => (samples[n / 2 - 1] + samples[n / 2]).as_secs_f64() / 2.0,
    }
}

/// Random targets for a `w`×`h` frame: two rectangles of two classes with unit directions and rotations.
fn bench_targets(w: usize, h: usize) -> TrainingTargets {
    let area = w * h;
    let mut label = vec![0u8; area];
    for v in h / 4..h / 2 {
        for u in w / 4..w / 2 {
            label[v * w + u] = 1;
        }
        for u in w / 2..3 * w / 4 {
            label[v * w + u] = 2;
        }
    }
    let fg: Vec<bool> = label.iter().map(|l| *l != 0).collect();
    let on = |x: f32| -> Vec<f32> { fg.iter().map(|f| if *f { x } else { 0.0 }).collect() };
    let mut vertex = on(0.6);
    vertex.extend(on(0.8));
    vertex.extend(on(0.0));
    let mut quaternion = on(1.0);
    quaternion.extend(vec![0.0; 3 * area]);
    TrainingTargets {
        width: w,
        height: h,
        vertex_weight: on(10.0),
        label,
        vertex,
        quaternion,
        objects: Vec::new(),
    }
}

/// A random quaternion near `base` (inlier) or uniformly random (outlier), not normalised.
fn noisy_quaternion(base: [f32; 4], rng: &mut StdRng) -> [f32; 4] {
    let scale = rng.random_range(0.5f32..1.5);
    if rng.random::<f64>() < OUTLIER_FRACTION {
        return [0; 4].map(|_: i32| rng.random_range(-1.0f32..1.0) * scale);
    }
    base.map(|b| (b + rng.random_range(-INLIER_NOISE_RAD..INLIER_NOISE_RAD) / 2.0) * scale)
}

/// Runs the benchmark.
pub fn bench(opts: &BenchOptions, progress: &mut dyn Progress) -> Result<BenchReport> {
    check_bench_size(opts)?;
    convposecnn_model::conv::set_conv_algorithm(opts.conv);
    let dev = device(opts.device)?;
    let net = Network::new(
        &ModelConfig::for_architecture(opts.preset, opts.arch),
        &dev,
        opts.seed,
    )?;
    let mut rng = StdRng::seed_from_u64(opts.seed);
    let image = RgbImage::from_fn(opts.resolution.0, opts.resolution.1, |_, _| {
        image::Rgb([rng.random(), rng.random(), rng.random()])
    });
    let batch = training_batch(opts, &image);
    let mut trainer = bench_trainer(opts, net, &dev, &mut rng)?;
    let mut steps = Steps::start(progress, u64::from(opts.train_iters + opts.frames + 2));
    let step_times = time_training(opts, &mut trainer, &batch, &dev, &mut steps)?;
    let net = trainer.net;
    let forward = time_forward(opts, &net, &image, &dev, &mut steps)?;
    steps.finish();
    let (frame, fields, samples) = timing_frame(opts.seed, &mut rng);
    let pipeline = time_pipeline(opts, &net, &image, &dev, &frame, &fields, &mut rng)?;
    bench_report(
        opts,
        &net,
        Measured {
            step_times,
            forward,
            pipeline,
            samples,
        },
    )
}

/// Refuses a benchmark with a zero size, and one too large to allocate before anything is.
fn check_bench_size(opts: &BenchOptions) -> Result<()> {
    let (w, h) = (opts.resolution.0 as usize, opts.resolution.1 as usize);
    if w == 0 || h == 0 || opts.batch == 0 || opts.train_iters == 0 || opts.frames == 0 {
        return Err(Error::invalid(
            "benchmark size",
            format!(
                "{w}x{h}, batch {}, {} iterations, {} frames",
                opts.batch, opts.train_iters, opts.frames
            ),
            "every size must be at least 1",
        ));
    }
    // Before anything is allocated: a 100000-pixel side or a batch of a million is refused here.
    check_network_size("benchmark resolution", opts.resolution.0, opts.resolution.1)?;
    check_batch(opts.batch)
}

/// The training batch: `opts.batch` copies of `image` with [`bench_targets`].
fn training_batch(opts: &BenchOptions, image: &RgbImage) -> Vec<Example> {
    let targets = bench_targets(opts.resolution.0 as usize, opts.resolution.1 as usize);
    (0..opts.batch)
        .map(|_| Example {
            color: image.clone(),
            targets: targets.clone(),
        })
        .collect()
}

/// The step `train` takes, with the paper's loss and PoseCNN's optimiser, no warm-up or clipping.
/// The PoseCNN baseline trains its RoI head with ShapeMatch on the two objects' ground-truth
/// boxes (as `train` does; PoseCNN itself trains on the Hough layer's RoIs), whose model points
/// are drawn from `rng`.
fn bench_trainer(
    opts: &BenchOptions,
    net: Network,
    dev: &Device,
    rng: &mut StdRng,
) -> Result<Trainer> {
    let (loss, shape_models) = if opts.arch == Architecture::PoseCnn {
        let models = (0..3)
            .map(|class| {
                (class > 0)
                    .then(|| {
                        let points: Vec<f32> = (0..3 * 200)
                            .map(|_| rng.random_range(-0.05f32..0.05))
                            .collect();
                        Tensor::from_vec(points, (200, 3), dev)
                            .map(|t| ShapeModel::new(t, 0.1, false))
                            .map_err(model_err("building model points"))
                    })
                    .transpose()
            })
            .collect::<Result<Vec<_>>>()?;
        (LossConfig::paper(RotationLoss::ShapeMatchPosecnn), models)
    } else {
        (LossConfig::paper(RotationLoss::Qloss), Vec::new())
    };
    let optimizer = SgdMomentum::new(
        convposecnn_model::trainable_vars(&net.varmap, &[]),
        SgdConfig::posecnn(),
    );
    Ok(Trainer::new(
        net,
        loss,
        shape_models,
        optimizer,
        0,
        None,
        opts.seed,
    ))
}

/// The benchmark's progress: one step per training iteration and timed frame, and per warm-up.
struct Steps<'a> {
    progress: &'a mut dyn Progress,
    done: u64,
}

impl<'a> Steps<'a> {
    /// Starts the progress of `total` steps.
    fn start(progress: &'a mut dyn Progress, total: u64) -> Self {
        progress.start("bench", total);
        Self { progress, done: 0 }
    }

    /// Counts one more step done, reporting `what` it was.
    fn advance(&mut self, what: &str) {
        self.done += 1;
        self.progress.update(self.done, what);
    }

    /// Ends the progress.
    fn finish(&mut self) {
        self.progress.finish();
    }
}

/// The times of `opts.train_iters` training steps on `batch`, after one untimed warm-up.
fn time_training(
    opts: &BenchOptions,
    trainer: &mut Trainer,
    batch: &[Example],
    dev: &Device,
    steps: &mut Steps<'_>,
) -> Result<Vec<Duration>> {
    let mut steps_done = 0;
    let mut train_step = || -> Result<()> {
        trainer.step(batch, steps_done, &crate::distributed::SingleProcess)?;
        steps_done += 1;
        // A GPU queues work asynchronously: wait for it, so the time is the step's.
        dev.synchronize()
            .map_err(model_err("waiting for the device"))
    };
    train_step()?;
    steps.advance("training warm-up");
    let mut step_times = Vec::new();
    for _ in 0..opts.train_iters {
        let started = Instant::now();
        train_step()?;
        step_times.push(started.elapsed());
        steps.advance("training");
    }
    Ok(step_times)
}

/// The times of the forward passes of one image.
struct ForwardTimes {
    /// Each pass of the network alone.
    network: Vec<Duration>,
    /// Mean seconds of a pass with the move of its outputs into fields.
    forward_s: f64,
}

/// Times `opts.frames` forward passes of `image`, after one untimed warm-up.
fn time_forward(
    opts: &BenchOptions,
    net: &Network,
    image: &RgbImage,
    dev: &Device,
    steps: &mut Steps<'_>,
) -> Result<ForwardTimes> {
    let (w, h) = (opts.resolution.0 as usize, opts.resolution.1 as usize);
    net.dense_fields(&[image])?;
    steps.advance("forward warm-up");
    let mut network = Vec::new();
    let mut frame_total = Duration::ZERO;
    for _ in 0..opts.frames {
        let started = Instant::now();
        let out = net.forward(&[image], false)?;
        dev.synchronize()
            .map_err(model_err("waiting for the device"))?;
        network.push(started.elapsed());
        fields_from_output(&out, w, h)?;
        frame_total += started.elapsed();
        steps.advance("forward");
    }
    Ok(ForwardTimes {
        network,
        forward_s: frame_total.as_secs_f64() / f64::from(opts.frames),
    })
}

/// The frame the Hough layer and the aggregations are timed on: `hough_vote::testing`'s, with
/// noisy dense quaternions drawn from `rng`; and the number of its dense samples.
fn timing_frame(
    seed: u64,
    rng: &mut StdRng,
) -> (hough_vote::testing::SyntheticFrame, DenseFields, usize) {
    let frame = hough_vote::testing::synthetic_frame(seed);
    let area = frame.width * frame.height;
    let mut quaternion = vec![0f32; 4 * frame.num_classes * area];
    let mut samples = 0;
    for (p, &class) in frame.labels.iter().enumerate() {
        if class == 0 {
            continue;
        }
        samples += 1;
        let c = f32::from(class);
        let base = [1.0, 0.1 * c, -0.05 * c, 0.02 * c];
        let q = noisy_quaternion(base, rng);
        for (j, v) in q.iter().enumerate() {
            quaternion[(4 * usize::from(class) + j) * area + p] = *v;
        }
    }
    let fields = DenseFields {
        width: frame.width,
        height: frame.height,
        num_classes: frame.num_classes,
        confidence: vec![1.0; area],
        labels: frame.labels.clone(),
        vertex: frame.vertex.clone(),
        quaternion,
    };
    (frame, fields, samples)
}

/// The summed times over the timed frames of the pose estimation's stages.
struct PipelineTimes {
    hough_s: f64,
    /// Per timed aggregation (none for PoseCNN).
    agg_s: Vec<f64>,
    /// PoseCNN's RoI head; 0 for ConvPoseCNN.
    roi_s: f64,
    /// The detections of the last frame.
    objects: usize,
}

/// The aggregations timed: `opts.aggs`, none for PoseCNN (its rotations come from the RoI head).
fn timed_aggs(opts: &BenchOptions) -> &[AggSpec] {
    if opts.arch == Architecture::PoseCnn {
        &[]
    } else {
        &opts.aggs
    }
}

/// Estimates the poses of the timing `frame` from `fields` `opts.frames` times and sums the
/// stages' times.
fn time_pipeline(
    opts: &BenchOptions,
    net: &Network,
    image: &RgbImage,
    dev: &Device,
    frame: &hough_vote::testing::SyntheticFrame,
    fields: &DenseFields,
    rng: &mut StdRng,
) -> Result<PipelineTimes> {
    let cfg = EstimateConfig {
        hough: hough_vote::HoughConfig::posecnn(),
        selection: QuaternionSelection::Segmentation,
        aggs: opts.aggs.clone(),
    };
    let mut times = PipelineTimes {
        hough_s: 0.0,
        agg_s: vec![0.0; timed_aggs(opts).len()],
        roi_s: 0.0,
        objects: 0,
    };
    // PoseCNN's RoI head runs on the features of the benchmark image, with the boxes the Hough
    // layer finds in the timing frame (clipped to the image by the pooling).
    let roi_output = if opts.arch == Architecture::PoseCnn {
        Some(net.forward(&[image], false)?)
    } else {
        None
    };
    for _ in 0..opts.frames {
        let r = match &roi_output {
            Some(out) => estimate_roi_poses(
                fields,
                &frame.extents_m,
                &frame.camera,
                &cfg.hough,
                |detections| {
                    let q = net.roi_quaternions(out, detections)?;
                    dev.synchronize()
                        .map_err(model_err("waiting for the device"))?;
                    Ok(q)
                },
            )?,
            None => estimate_poses(fields, &frame.extents_m, &frame.camera, &cfg, rng),
        };
        times.hough_s += r.hough_time.as_secs_f64();
        times.objects = r.detections.len();
        match &roi_output {
            Some(_) => times.roi_s += r.methods.first().map_or(0.0, |m| m.time.as_secs_f64()),
            None => {
                for (s, m) in times.agg_s.iter_mut().zip(&r.methods) {
                    *s += m.time.as_secs_f64();
                }
            }
        }
    }
    Ok(times)
}

/// What the benchmark measured.
struct Measured {
    step_times: Vec<Duration>,
    forward: ForwardTimes,
    pipeline: PipelineTimes,
    /// Dense samples of the timing frame.
    samples: usize,
}

/// The report of the measurements and of `net`'s size.
fn bench_report(opts: &BenchOptions, net: &Network, measured: Measured) -> Result<BenchReport> {
    let Measured {
        step_times,
        forward,
        pipeline,
        samples,
    } = measured;
    let train_it_per_s =
        f64::from(opts.train_iters) / step_times.iter().sum::<Duration>().as_secs_f64();
    let n = f64::from(opts.frames);
    let bytes = convposecnn_model::checkpoint_to_bytes(&net.varmap, None, 0, net.model.config())
        .map_err(|source| Error::Model {
            context: "serialising the weights".into(),
            source,
        })?;
    Ok(BenchReport {
        preset: opts.preset.to_string(),
        arch: opts.arch.to_string(),
        conv: opts.conv.to_string(),
        roi_head_s: (opts.arch == Architecture::PoseCnn).then_some(pipeline.roi_s / n),
        resolution: opts.resolution,
        batch: opts.batch,
        train_it_per_s,
        train_step_s: median_s(step_times),
        forward_s: forward.forward_s,
        network_forward_s: median_s(forward.network),
        hough_s: pipeline.hough_s / n,
        objects: pipeline.objects,
        samples,
        aggregations: timed_aggs(opts)
            .iter()
            .zip(pipeline.agg_s)
            .map(|(a, s)| (a.to_string(), s / n))
            .collect(),
        parameters: net.parameter_count(),
        checkpoint_bytes: bytes.len(),
        peak_rss_mib: peak_rss_mib(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn median_of_odd_even_and_empty_samples() {
        let ms = |v: &[u64]| v.iter().map(|&m| Duration::from_millis(m)).collect();
        assert!((median_s(ms(&[30, 10, 20])) - 0.020).abs() < 1e-12);
        assert!((median_s(ms(&[40, 10, 30, 20])) - 0.025).abs() < 1e-12);
        assert_eq!(median_s(Vec::new()), 0.0);
    }
}
