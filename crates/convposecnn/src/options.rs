//! The options of each command, as plain structs that the command-line program fills in.

use crate::bop19::BopError;
use crate::error::{Error, Result};
use crate::estimate::QuaternionSelection;
use crate::run_folder::RunConfig;
/// How the CPU computes the 3×3 convolutions, as `bench --conv` takes it.
pub use convposecnn_model::conv::ConvAlgorithm;
/// A Hough centre refinement, as `--refine-centre` takes it ([`parse_refinement`]).
pub use hough_vote::SubpixelRefinement;
/// An aggregation spec, as `--agg` takes it (`AggSpec::parse_list` parses a list of them).
pub use quat_agg::AggSpec;
use std::path::PathBuf;
use std::str::FromStr;

/// The rotation branch, `convposecnn` or `posecnn` (the model crate's one spelling).
pub use convposecnn_model::Architecture;
/// The network size, `small` or `full` (the model crate's one spelling).
pub use convposecnn_model::Preset;
/// The segmentation scores' activation, `relu` or `linear` (the model crate's one spelling).
pub use convposecnn_model::SegmentationScore;

/// The orientation loss, `l2`, `qloss`, `shape` or `shape-posecnn` (the model crate's one
/// spelling).
pub use convposecnn_model::RotationLoss;

/// The dataset layouts, split purposes and the held-out validation split (`dataset`'s).
pub use crate::dataset::{DatasetFormat, HELD_OUT_SHARE, HELD_OUT_SPLIT, SplitPurpose};
/// Where the network runs (`network`'s).
pub use crate::network::DeviceKind;
/// The batch limit (`run_folder`'s, where a run's settings are checked).
pub use crate::run_folder::{MAX_BATCH, check_batch};

/// Parses `--refine-centre`: `rays` (the least-squares intersection of the inliers' rays) or
/// `centroid:R` (the vote-weighted centroid within R cells).
pub fn parse_refinement(text: &str) -> Result<SubpixelRefinement> {
    let bad = || {
        Error::invalid(
            "centre refinement",
            text,
            "expected `rays` or `centroid:R` with R a whole number of cells",
        )
    };
    match text.trim() {
        "rays" => Ok(SubpixelRefinement::RayIntersection),
        other => {
            let radius = other.strip_prefix("centroid:").ok_or_else(bad)?;
            let radius_px = radius.parse().map_err(|_| bad())?;
            Ok(SubpixelRefinement::Centroid { radius_px })
        }
    }
}

/// The most pixels `infer` decodes from one image: 100 megapixels, 300 MB as 8-bit RGB. The image's
/// header is checked against it before any pixel is decoded.
pub const MAX_IMAGE_PIXELS: u64 = 100_000_000;
/// The longest side, in pixels, of a network input that `bench --width/--height` and `infer --max-size`
/// accept. One 4096×4096 image through the full preset already needs tens of GB.
pub const MAX_NETWORK_SIDE_PX: u32 = 4096;
/// The network input size `infer` shrinks images to by default: YCB-Video's 640×480, the resolution of
/// the frames the paper trains on.
pub const INFER_INPUT_PX: ImageSize = ImageSize {
    width: 640,
    height: 480,
};

/// Refuses a network input of `width`×`height` pixels unless both sides are in 1..=[`MAX_NETWORK_SIDE_PX`];
/// `what` names the option in the message.
pub fn check_network_size(what: &'static str, width: u32, height: u32) -> Result<()> {
    if width == 0 || height == 0 || width > MAX_NETWORK_SIDE_PX || height > MAX_NETWORK_SIDE_PX {
        return Err(Error::invalid(
            what,
            format!("{width}x{height}"),
            format!("each side must be 1 to {MAX_NETWORK_SIDE_PX} pixels"),
        ));
    }
    Ok(())
}

/// An image size `WxH` in pixels.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ImageSize {
    /// Width in pixels.
    pub width: u32,
    /// Height in pixels.
    pub height: u32,
}

impl std::fmt::Display for ImageSize {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}x{}", self.width, self.height)
    }
}

impl FromStr for ImageSize {
    type Err = Error;
    fn from_str(s: &str) -> Result<Self> {
        let bad = || {
            Error::invalid(
                "image size",
                s,
                "expected `WxH` in pixels, for example `640x480`",
            )
        };
        let (w, h) = s.split_once(['x', 'X']).ok_or_else(bad)?;
        let width: u32 = w.trim().parse().map_err(|_| bad())?;
        let height: u32 = h.trim().parse().map_err(|_| bad())?;
        check_network_size("image size", width, height)?;
        Ok(Self { width, height })
    }
}

/// Camera intrinsics in pixels (`infer --intrinsics`).
pub use frames::Intrinsics;
/// The inclusive range of objects per frame (`synth --objects-per-frame A..B`).
pub use ycb_synth::ObjectsPerFrame;

/// Parses intrinsics `fx,fy,cx,cy` in pixels: four numbers, finite in the single precision Hough
/// voting and the drawings use them in, with positive focal lengths; principal points may be negative.
pub fn parse_intrinsics(s: &str) -> Result<Intrinsics> {
    let bad = |reason: &str| Error::invalid("intrinsics", s, reason);
    let v: Vec<f64> = s
        .split(',')
        .map(|p| p.trim().parse::<f64>())
        .collect::<std::result::Result<_, _>>()
        .map_err(|_| bad("expected four numbers `fx,fy,cx,cy`"))?;
    let [fx, fy, cx, cy] = v[..] else {
        return Err(bad("expected four numbers `fx,fy,cx,cy`"));
    };
    let single = [fx, fy, cx, cy].map(|v| v as f32);
    if single.iter().any(|v| !v.is_finite()) {
        return Err(bad(&format!(
            "every value must be finite in single precision (magnitude at most {:e})",
            f32::MAX
        )));
    }
    if !(single[0] > 0.0 && single[1] > 0.0) {
        return Err(bad("focal lengths must be positive"));
    }
    Ok(Intrinsics { fx, fy, cx, cy })
}

/// `convposecnn synth`.
#[derive(Debug, Clone)]
pub struct SynthOptions {
    /// The dataset folder to create.
    pub out: PathBuf,
    /// Frames to render.
    pub frames: usize,
    /// Random seed; the same seed gives byte-identical files.
    pub seed: u64,
    /// Image width in pixels.
    pub width: u32,
    /// Image height in pixels.
    pub height: u32,
    /// Objects per frame.
    pub objects_per_frame: ycb_synth::ObjectsPerFrame,
    /// The object classes scenes are drawn from.
    pub classes: ycb_synth::ClassSubset,
    /// A folder of JPG/PNG backgrounds; procedural backgrounds when `None`.
    pub backgrounds: Option<PathBuf>,
    /// The layout written: YCB-Video's, or BOP's (`ycb_synth::generate_bop`).
    pub format: DatasetFormat,
}

/// `convposecnn train`: the run's settings, saved as `run.json`, and how this invocation runs.
#[derive(Debug, Clone)]
pub struct TrainOptions {
    /// The settings a fresh run saves and a resumed run reads back instead: the dataset, network,
    /// losses, schedule, sampling and validation.
    pub run: RunConfig,
    /// The run folder: checkpoints, the JSONL log and `run.json`.
    pub out: PathBuf,
    /// Training iterations in total (a resumed run continues up to this count).
    pub iters: u64,
    /// torchvision VGG16 weights (`.pth` or `.safetensors`) for the backbone; random init when `None`.
    pub vgg16: Option<PathBuf>,
    /// Where the network runs.
    pub device: DeviceKind,
    /// Continue from the run folder's checkpoint.
    pub resume: bool,
    /// The options typed on the command line, by their flag without dashes and with `_` for `-`
    /// (`lr`, `rot_loss`); a resumed run names those among them that its saved settings override.
    /// `None` when unknown: every option that differs from the saved settings is named.
    pub typed_options: Option<Vec<String>>,
    /// Stop (with a checkpoint and a validation) once this invocation has trained this long.
    pub time_limit: Option<std::time::Duration>,
}

/// What produces the dense fields an evaluation scores.
#[derive(Debug, Clone, PartialEq)]
pub enum EvalSource {
    /// A trained network: a run folder of `convposecnn train` or one of its checkpoint files.
    Network {
        /// The run folder or checkpoint file.
        checkpoint: PathBuf,
    },
    /// Each frame's ground-truth fields (labels, directions, ln z, quaternions) in place of the
    /// network, which checks the geometry end to end.
    Oracle {
        /// Standard deviation in degrees of the random rotation added to each quaternion; finite
        /// and at least 0.
        noise_deg: f64,
    },
}

impl EvalSource {
    /// The oracle with `noise_deg` degrees of rotation noise; refused unless finite and at least 0.
    pub fn oracle(noise_deg: f64) -> Result<Self> {
        if !(noise_deg.is_finite() && noise_deg >= 0.0) {
            return Err(Error::invalid(
                "oracle noise",
                noise_deg,
                "must be a non-negative number of degrees",
            ));
        }
        Ok(Self::Oracle { noise_deg })
    }
}

/// `convposecnn eval`.
#[derive(Debug, Clone)]
pub struct EvalOptions {
    /// The dataset root.
    pub data: PathBuf,
    /// Its layout; recognised from the folder when `None`.
    pub format: Option<DatasetFormat>,
    /// The image set (YCB-Video) or split folder (BOP) evaluated.
    pub split: String,
    /// BOP: the BOP19 targets whose images are evaluated; the dataset's
    /// `test_targets_bop19.json` (split `test`) when `None`.
    pub targets: Option<PathBuf>,
    /// Find every instance of a class (Hough voting's local maxima), for datasets with several
    /// instances of one object per image (IC-BIN, T-LESS); each instance's dense quaternions are
    /// then its Hough inliers (the segmentation does not tell instances apart, so `selection` is
    /// not used), and instances are matched to the estimates of their class by the nearest
    /// translation. Off: one estimate per class, as PoseCNN and the YCB-Video evaluation.
    pub multi_instance: bool,
    /// The fewest labelled pixels a class needs to be voted for (Hough voting's label threshold);
    /// `None`: PoseCNN's 500 pixels at 640×480, scaled to the image area. LM-O's heavily occluded
    /// objects show fewer.
    pub min_pixels: Option<usize>,
    /// How each Hough centre is refined below a pixel ([`SubpixelRefinement`]; not part of
    /// PoseCNN, whose centre is the first cell of most votes in raster order). `None`: PoseCNN's
    /// integer centre.
    pub refine_centre: Option<SubpixelRefinement>,
    /// BOP: the BOP19 errors whose average recalls are computed on the results CSV and added to
    /// the report (all three for the BOP19 score; empty: none).
    pub bop_errors: Vec<BopError>,
    /// What produces the dense fields: a trained network, or the ground truth.
    pub source: EvalSource,
    /// The aggregations compared, each fed by the same forward pass.
    pub aggs: Vec<AggSpec>,
    /// Use the ground-truth segmentation instead of the predicted one.
    pub gt_seg: bool,
    /// How an object's dense quaternions are selected.
    pub selection: QuaternionSelection,
    /// The report folder.
    pub out: PathBuf,
    /// Evaluate at most this many frames of the split.
    pub max_frames: Option<usize>,
    /// Where the network runs.
    pub device: DeviceKind,
    /// Seed of the RANSAC aggregations and the oracle noise.
    pub seed: u64,
    /// Write each image's measured wall time into the BOP19 `time` column; when false it is −1,
    /// BOP's "not measured", and every report file is a function of the inputs and the seed alone.
    pub timings: bool,
}

/// `convposecnn infer`.
#[derive(Debug, Clone)]
pub struct InferOptions {
    /// A run folder or checkpoint file.
    pub checkpoint: PathBuf,
    /// The colour image.
    pub image: PathBuf,
    /// Intrinsics of the image as given, at its own size; from the image's `-meta.mat` sibling, else
    /// YCB-Video's first camera scaled to the image.
    pub intrinsics: Option<Intrinsics>,
    /// The image is shrunk, keeping its aspect ratio, until its long side is at most the longer and its
    /// short side at most the shorter of these two sides, then downsampled by the run's factor as its
    /// training frames were; the intrinsics are scaled with it, so the poses are in the image's camera.
    /// Smaller images are never enlarged. [`INFER_INPUT_PX`] by default.
    pub max_input: ImageSize,
    /// The aggregation of each object's dense quaternions.
    pub agg: AggSpec,
    /// How an object's dense quaternions are selected.
    pub selection: QuaternionSelection,
    /// The output folder.
    pub out: PathBuf,
    /// Where the network runs.
    pub device: DeviceKind,
}

/// `convposecnn bench`.
#[derive(Debug, Clone)]
pub struct BenchOptions {
    /// The network size.
    pub preset: Preset,
    /// The rotation branch timed: ConvPoseCNN's aggregations or PoseCNN's RoI head.
    pub arch: Architecture,
    /// Input resolution (width, height), divisible by 16.
    pub resolution: (u32, u32),
    /// Images per training batch.
    pub batch: usize,
    /// Timed training iterations.
    pub train_iters: u32,
    /// Timed inference frames.
    pub frames: u32,
    /// The aggregations timed.
    pub aggs: Vec<AggSpec>,
    /// Where the network runs.
    pub device: DeviceKind,
    /// Seed of the inputs and the weights.
    pub seed: u64,
    /// How the CPU computes the 3×3 convolutions.
    pub conv: ConvAlgorithm,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn intrinsics_parse_and_reject_malformed_values() {
        let k = parse_intrinsics("1066.778, 1067.487,312.9869,241.3109").unwrap();
        assert_eq!(k.fx, 1066.778);
        assert_eq!(k.cy, 241.3109);
        for bad in [
            "1,2,3",
            "a,b,c,d",
            "0,1,2,3",
            "1,2,3,4,5",
            "1,2,nan,4",
            "-100,100,80,64",
        ] {
            let err = parse_intrinsics(bad).unwrap_err().to_string();
            assert!(err.contains(bad), "{err}");
        }
        let k = parse_intrinsics("100,100,-80,-64").unwrap();
        assert_eq!(
            (k.cx, k.cy),
            (-80.0, -64.0),
            "a principal point outside the image is allowed"
        );
    }

    #[test]
    fn intrinsics_are_checked_in_the_single_precision_they_are_used_in() {
        // Finite in f64, infinite or zero in f32.
        for bad in ["1e308,1e308,80,64", "100,100,1e39,64", "1e-50,100,80,64"] {
            let err = parse_intrinsics(bad).unwrap_err().to_string();
            assert!(err.contains(bad), "{err}");
        }
        assert!(parse_intrinsics("1e30,1e30,80,64").is_ok());
    }

    #[test]
    fn sizes_and_batches_beyond_the_limits_are_refused_stating_the_limit() {
        assert_eq!(
            "640x480".parse::<ImageSize>().unwrap(),
            ImageSize {
                width: 640,
                height: 480
            }
        );
        for bad in ["640", "0x480", "100000x48", "ax4"] {
            let err = bad.parse::<ImageSize>().unwrap_err().to_string();
            assert!(err.contains(bad), "{err}");
        }
        let err = check_network_size("benchmark resolution", 100_000, 48)
            .unwrap_err()
            .to_string();
        assert!(err.contains("100000x48") && err.contains("4096"), "{err}");
        assert!(check_network_size("benchmark resolution", 4096, 4096).is_ok());
        let err = check_batch(65).unwrap_err().to_string();
        assert!(err.contains("65") && err.contains("64"), "{err}");
        assert!(check_batch(0).is_err());
        assert!(check_batch(64).is_ok());
    }
}

/// A named set of training settings, applied over the command line's defaults.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Recipe {
    /// The paper's setting ("Training"): the full network from ImageNet VGG16 weights, SGD with
    /// learning rate 0.001 and momentum 0.9, batches of 2, synthetic frames with probability 0.8,
    /// about 300,000 iterations with early stopping, no warm-up and no clipping. The table with the
    /// paper's line for each value is in `docs/training.md`.
    Paper,
}

/// The paper's settings ("Training"), one constant per value; `docs/training.md` cites each line.
pub mod paper {
    /// "We use SGD with learning rate 0.001 and momentum 0.9."
    pub const LEARNING_RATE: f64 = 0.001;
    /// "We trained our network with a batch size of 2 …"
    pub const BATCH: usize = 2;
    /// "… for approximately 300,000 iterations utilizing the early stopping technique."
    pub const ITERATIONS: u64 = 300_000;
    /// "… we choose a synthetic image with a probability of 80%."
    pub const SYNTHETIC_PROBABILITY: f64 = 0.8;
    /// The paper names early stopping without its schedule; this project validates every 5,000
    /// steps on 100 frames and stops after 6 validations (30,000 steps) without improvement.
    pub const VALIDATE_EVERY: u64 = 5_000;
    /// Validation frames of the paper recipe (the project's choice, see [`VALIDATE_EVERY`]).
    pub const VALIDATION_FRAMES: usize = 100;
    /// Validations without improvement before stopping (the project's choice, see [`VALIDATE_EVERY`]).
    pub const PATIENCE: u32 = 6;
}

/// What a run of the paper's recipe cannot take from the paper, as `run.json` records it.
fn paper_departures(run: &RunConfig) -> Vec<String> {
    let mut departures = Vec::new();
    if run.backgrounds.is_none() {
        departures.push(
            "synthetic frames are composited onto procedural textures, not onto SUN2012 and \
             ObjectNet3D photographs as in the paper (give them with --backgrounds DIR)"
                .to_string(),
        );
    }
    departures
}

impl FromStr for Recipe {
    type Err = Error;
    fn from_str(s: &str) -> Result<Self> {
        match s {
            "paper" => Ok(Self::Paper),
            _ => Err(Error::invalid("recipe", s, "expected `paper`")),
        }
    }
}

impl Recipe {
    /// Sets every value the recipe fixes; the caller has kept the user from also giving them.
    pub fn apply(self, opts: &mut TrainOptions) -> Result<()> {
        match self {
            Self::Paper => {
                if opts.vgg16.is_none() {
                    return Err(Error::invalid(
                        "recipe",
                        "paper",
                        "starts from ImageNet weights: pass torchvision's VGG16 with --vgg16",
                    ));
                }
                let run = &mut opts.run;
                run.preset = Preset::Full;
                run.lr = paper::LEARNING_RATE;
                run.lr_step = u64::MAX;
                run.batch = paper::BATCH;
                run.syn_ratio = paper::SYNTHETIC_PROBABILITY;
                run.val_every = paper::VALIDATE_EVERY;
                run.val_frames = paper::VALIDATION_FRAMES;
                run.patience = paper::PATIENCE;
                run.downsample = 1;
                run.augment = true;
                run.warmup_steps = 0;
                run.max_grad_norm = None;
                opts.iters = paper::ITERATIONS;
                run.recipe = Some("paper".to_string());
                run.recipe_departures = paper_departures(run);
                for departure in &run.recipe_departures {
                    log::warn!("--recipe paper departs from the paper here: {departure}");
                }
            }
        }
        Ok(())
    }
}
