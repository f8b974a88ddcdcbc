//! The `convposecnn` command-line program: the only place besides xtask that parses arguments and prints.
#![allow(
    clippy::print_stdout,
    clippy::print_stderr,
    reason = "the CLI is the user-facing printer"
)]

mod bars;
mod diagnostics;
mod distributed;
mod memory;
mod threads;

use anyhow::{Context, Result};
use clap::parser::ValueSource;
use clap::{CommandFactory, FromArgMatches, Parser, Subcommand};
use convposecnn::bop_masks::BopMasksOptions;
use convposecnn::bop19::{BopError, BopEvalOptions};
use convposecnn::estimate::QuaternionSelection;
use convposecnn::options::paper;
use convposecnn::options::{
    AggSpec, Architecture, BenchOptions, ConvAlgorithm, DatasetFormat, DeviceKind, EvalOptions,
    EvalSource, ImageSize, InferOptions, Intrinsics, ObjectsPerFrame, Preset, Recipe, RotationLoss,
    SegmentationScore, SplitPurpose, SubpixelRefinement, SynthOptions, TrainOptions,
    parse_intrinsics,
};
use convposecnn::run_folder::RunConfig;
use std::path::PathBuf;
use std::process::ExitCode;

/// ConvPoseCNN: dense convolutional 6D object pose estimation (Capellen, Schwarz and Behnke, VISAPP 2020).
///
/// Generate a synthetic YCB-Video-style dataset, train the network, evaluate it with the YCB-Video
/// toolbox's metrics, run it on single images and time it. Lengths are metres, angles degrees,
/// images are PNG; every output file is written atomically.
#[derive(Debug, Parser)]
#[command(
    name = "convposecnn",
    version,
    propagate_version = true,
    max_term_width = 100
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    Synth(SynthArgs),
    Train(TrainArgs),
    Eval(EvalArgs),
    Infer(InferArgs),
    Bench(BenchArgs),
    BopEval(BopEvalArgs),
    BopMasks(BopMasksArgs),
}

/// Render a synthetic dataset in the YCB-Video layout (data/, models/, image_sets/, classes.txt)
/// or, with `--format bop`, in the BOP layout.
///
/// 21 procedural objects stand in for the YCB-Video classes, with their ids, names and roughly their
/// sizes. Frames are split into train, val and keyframe (the held-out test set) image sets; in the
/// BOP layout the training videos become train_pbr/ scenes and the held-out ones test/ scenes. The
/// same seed gives byte-identical files.
///
/// With `--models-of DATASET`, it renders a BOP dataset's own models instead (its PLY meshes in
/// their vertex colours, through its camera.json), upright on a table, and adds the images to
/// that dataset as a new split (`--split`, train_pbr by default), with masks and annotations.
#[derive(Debug, clap::Args)]
struct SynthArgs {
    /// Folder to create the dataset in (created if missing).
    #[arg(long, value_name = "DIR", required_unless_present = "models_of")]
    out: Option<PathBuf>,
    /// Render the models of this BOP dataset and add the images to it as split `--split`
    /// (`--frames` images; the size and camera are the dataset's).
    #[arg(long, value_name = "DATASET", conflicts_with_all = ["out", "format", "classes", "width", "height"])]
    models_of: Option<PathBuf>,
    /// With `--models-of`: the split folder to write; it must not exist.
    #[arg(
        long,
        value_name = "NAME",
        default_value = "train_pbr",
        requires = "models_of"
    )]
    split: String,
    /// With `--models-of`: the camera's distance to the scene centre, `MIN,MAX` in millimetres
    /// (LM-O's README: 346,1500).
    #[arg(long, value_name = "MIN,MAX", default_value = "346,1500", value_parser = parse_range, requires = "models_of")]
    distance_mm: [f64; 2],
    /// With `--models-of`: the camera's elevation above the table, `MIN,MAX` in degrees
    /// (LM-O's README: -14,89).
    #[arg(long, value_name = "MIN,MAX", default_value = "-14,89", value_parser = parse_range, allow_hyphen_values = true, requires = "models_of")]
    elevation_deg: [f64; 2],
    /// With `--models-of`: images per scene (one arrangement of the objects, seen from new views).
    #[arg(long, value_name = "N", default_value_t = 25, requires = "models_of")]
    images_per_scene: usize,
    /// Number of frames to render.
    #[arg(long, value_name = "N", default_value_t = 200)]
    frames: usize,
    /// Random seed of object choice, poses and textures.
    #[arg(long, value_name = "S", default_value_t = 0)]
    seed: u64,
    /// Image width in pixels (the camera is YCB-Video's first, scaled to this size).
    #[arg(long, value_name = "W", default_value_t = 640)]
    width: u32,
    /// Image height in pixels.
    #[arg(long, value_name = "H", default_value_t = 480)]
    height: u32,
    /// Objects per frame, an inclusive range `A..B`.
    #[arg(long, value_name = "A..B", default_value = "3..6")]
    objects_per_frame: ObjectsPerFrame,
    /// The object classes to draw scenes from: comma-separated ids or names
    /// (`2,004_sugar_box,13`), or `all`. Fewer classes make a dataset that a network learns from
    /// scratch sooner; the models folder still holds all 21 objects.
    #[arg(long, value_name = "LIST", default_value = "all")]
    classes: convposecnn::ClassSubset,
    /// Folder of JPG/PNG background pictures; procedural backgrounds when omitted.
    #[arg(long, value_name = "DIR")]
    backgrounds: Option<PathBuf>,
    /// The layout written: `ycb` (YCB-Video's) or `bop` (camera.json, models/ and models_eval/ in
    /// millimetres, train_pbr/ and test/ scenes with masks and scene_gt*.json,
    /// test_targets_bop19.json; object ids are the YCB-Video class ids).
    #[arg(long, value_name = "ycb|bop", default_value = "ycb")]
    format: DatasetFormat,
}

/// Train ConvPoseCNN on a YCB-Video-style dataset.
///
/// The run folder receives `run.json` (the run's settings), `train.jsonl` (one JSON object per logged iteration and
/// per validation), `checkpoint.safetensors` (the latest state: weights, optimiser and step) and
/// `best.safetensors` (the lowest validation loss). Checkpoints are written atomically, so an
/// interrupted run can always be continued with `--resume`, which reproduces the uninterrupted run
/// exactly. Training stops early when the validation loss has not improved for `--patience`
/// validations. `--iters 0` writes the untrained network.
#[derive(Debug, clap::Args)]
struct TrainArgs {
    /// Dataset root: YCB-Video's layout (data/, models/, image_sets/) or the BOP layout
    /// (models/models_info.json, train_pbr/, test/), recognised by what it holds.
    #[arg(long, value_name = "DIR")]
    data: PathBuf,
    /// The dataset's layout, when recognising it is not wanted.
    #[arg(long, value_name = "ycb|bop")]
    format: Option<DatasetFormat>,
    /// Run folder for checkpoints, the log and the configuration.
    #[arg(long, value_name = "RUN")]
    out: PathBuf,
    /// Network size: `full` is the paper's network, `small` divides every width by 4 for CPU training.
    #[arg(long, value_name = "small|full", default_value = "small")]
    preset: Preset,
    /// Total training iterations; a resumed run continues up to this count.
    #[arg(long, value_name = "N", default_value_t = 2000)]
    iters: u64,
    /// Images per batch (the paper uses 2).
    #[arg(long, value_name = "B", default_value_t = paper::BATCH)]
    batch: usize,
    /// The paper's training setting as one recipe: `paper` sets the full network, lr 0.001 (momentum
    /// 0.9), batches of 2, synthetic probability 0.8, 300,000 iterations with early stopping,
    /// augmentation on, no warm-up and no clipping (docs/training.md cites the paper for each). It
    /// needs --vgg16 and cannot be combined with the options it sets.
    #[arg(
        long,
        value_name = "paper",
        requires = "vgg16",
        conflicts_with_all = [
            "preset", "iters", "batch", "lr", "lr_step", "syn_ratio", "val_every", "val_frames",
            "patience", "downsample", "no_augment", "warmup_steps", "max_grad_norm",
        ]
    )]
    recipe: Option<Recipe>,
    /// Orientation loss: `l2` (pixel-wise on the raw output), `qloss` (pixel-wise log loss),
    /// `shape` (the paper's ShapeMatch on the per-object naive average, in metres, weighted 100) or
    /// `shape-posecnn` (PoseCNN's variant: rescaled points, hinge margin 0.01, weighted 1).
    #[arg(
        long,
        value_name = "l2|qloss|shape|shape-posecnn",
        default_value = "qloss"
    )]
    rot_loss: RotationLoss,
    /// The rotation branch: `convposecnn` (dense quaternions, the paper's) or `posecnn`
    /// (PoseCNN's RoI head on the Hough layer's boxes, trained with ShapeMatch on jittered
    /// ground-truth boxes, where PoseCNN trains on the Hough layer's RoIs; --rot-loss then
    /// defaults to shape-posecnn).
    #[arg(
        long,
        value_name = "convposecnn|posecnn",
        default_value = "convposecnn"
    )]
    arch: Architecture,
    /// Online hard-pixel mining of the segmentation loss, as PoseCNN-PyTorch: only pixels whose
    /// probability of their true class is below P count (PoseCNN-PyTorch uses 0.9). Without it every
    /// pixel counts, as in PoseCNN-TF. It helps a network trained from scratch, where background
    /// pixels dominate.
    #[arg(long, value_name = "P")]
    seg_hard_threshold: Option<f64>,
    /// The segmentation scores before the softmax: `relu` (PoseCNN's) or `linear`. From random
    /// weights a ReLU'd class can die, its scores below zero at every pixel, and is then never
    /// predicted (docs/real-images.md); `linear` cannot.
    #[arg(long, value_name = "relu|linear", default_value = "relu")]
    seg_score: SegmentationScore,
    /// torchvision ImageNet VGG16 weights (`.pth` or `.safetensors`) for the backbone; without it the
    /// backbone starts from random weights.
    #[arg(long, value_name = "PATH")]
    vgg16: Option<PathBuf>,
    /// Device: `cpu`, or `cuda` in a build with the `cuda` feature.
    #[arg(long, value_name = "cpu|cuda", default_value = "cpu")]
    device: DeviceKind,
    /// Continue the run in --out from its checkpoint, with its saved configuration.
    #[arg(long)]
    resume: bool,
    /// Seed of the weight initialisation, frame sampling, augmentation and dropout.
    #[arg(long, value_name = "S", default_value_t = 0)]
    seed: u64,
    /// Base learning rate of momentum SGD (momentum 0.9, weight decay 1e-4).
    #[arg(long, value_name = "LR", default_value_t = paper::LEARNING_RATE)]
    lr: f64,
    /// Warm the learning rate up linearly over the first N steps (neither the paper nor PoseCNN
    /// does; it keeps large rates stable from random weights).
    #[arg(long, value_name = "N", default_value_t = 0)]
    warmup_steps: u64,
    /// Clip the global gradient norm to X before each update (neither the paper nor PoseCNN does);
    /// never when omitted.
    #[arg(long, value_name = "X")]
    max_grad_norm: Option<f64>,
    /// Train without PoseCNN's colour augmentation (HLS jitter, then noise or motion blur), which is
    /// otherwise applied to every training image.
    #[arg(long)]
    no_augment: bool,
    /// Multiply the learning rate by 0.1 every N steps (PoseCNN: 80000 of 160000); never when omitted.
    #[arg(long, value_name = "N")]
    lr_step: Option<u64>,
    /// Integer factor by which frames and their intrinsics are downsampled for training (1 keeps the
    /// dataset's resolution; 2 turns 640x480 into 320x240). Images are zero-padded to multiples of 16.
    #[arg(long, value_name = "F", default_value_t = 1)]
    downsample: u32,
    /// Image set (`image_sets/<NAME>.txt`) or BOP split folder to train on [default: `train`,
    /// BOP `train_pbr`].
    #[arg(long, value_name = "NAME")]
    train_split: Option<String>,
    /// Image set or BOP split folder to validate on [default: `held-out`: the last tenth of the
    /// training split's videos or scenes (of a single video or scene: its last tenth of frames),
    /// which training then never draws and no evaluation scores].
    #[arg(long, value_name = "NAME")]
    val_split: Option<String>,
    /// Validate every N iterations (0: only at the end).
    #[arg(long, value_name = "N", default_value_t = 250)]
    val_every: u64,
    /// Frames of the validation set used per validation, evenly spaced through the split so that
    /// they span its videos.
    #[arg(long, value_name = "N", default_value_t = 16)]
    val_frames: usize,
    /// Stop after this many validations without a lower validation loss (0: never stop early).
    #[arg(long, value_name = "N", default_value_t = 0)]
    patience: u32,
    /// Write the checkpoint every N iterations (and always at the end).
    #[arg(long, value_name = "N", default_value_t = 250)]
    checkpoint_every: u64,
    /// Probability of a synthetic frame per sample (a `data_syn/` frame, or one of --syn-split),
    /// when the dataset has any.
    #[arg(long, value_name = "P", default_value_t = paper::SYNTHETIC_PROBABILITY)]
    syn_ratio: f64,
    /// The synthetic frames are the images of this split or image set (a BOP `train_pbr` of
    /// renders, such as `synth --models-of` writes), taken with the backgrounds they were rendered
    /// with; without it, the dataset's `data_syn/` frames, composited onto backgrounds.
    #[arg(long, value_name = "NAME")]
    syn_split: Option<String>,
    /// What best.safetensors and --patience follow: `val-loss` (the lowest validation loss) or
    /// `val-iou` (the highest validation segmentation IoU).
    #[arg(long, value_name = "val-loss|val-iou", default_value = "val-loss")]
    select_on: convposecnn::run_folder::Selection,
    /// Folder of JPG/PNG pictures composited behind synthetic frames (the paper used SUN2012 and
    /// ObjectNet3D photographs); without it, varied procedural textures. Saved in run.json.
    #[arg(long, value_name = "DIR")]
    backgrounds: Option<PathBuf>,
    /// Stop after this many minutes of training (after a validation and a checkpoint, so that
    /// --resume continues exactly); no limit when omitted.
    #[arg(long, value_name = "MIN")]
    time_limit_min: Option<f64>,
    /// Train data-parallel over the processes of an MPI job (`mpirun -np N convposecnn train
    /// --distributed mpi …`, or Slurm's `srun`): --batch is the global batch, split evenly over the
    /// processes; rank 0 writes the run folder. Needs a build with the `mpi` feature.
    #[arg(long, value_name = "none|mpi", default_value = "none")]
    distributed: distributed::Mode,
}

/// Evaluate a trained network with the YCB-Video toolbox's metrics.
///
/// One forward pass per frame feeds every requested aggregation. Writes to --out: `report.json`
/// (the schema in docs/results.md), `report.md` (the paper's tables), the accuracy–threshold curves
/// `curve_{add,adds,rotation,translation}.png` with their AUCs and `curves.csv`, and the BOP19 results
/// file `convposecnn_<dataset>-<split>.csv`. AUCs are in percent (VOCap, 0.1 m cap; rotation curves
/// up to 90°).
#[derive(Debug, clap::Args)]
struct EvalArgs {
    /// Dataset root, in YCB-Video's layout or the BOP layout (recognised by what it holds).
    #[arg(long, value_name = "DIR")]
    data: PathBuf,
    /// The dataset's layout, when recognising it is not wanted.
    #[arg(long, value_name = "ycb|bop")]
    format: Option<DatasetFormat>,
    /// Image set to evaluate (`image_sets/<NAME>.txt`; keyframe is YCB-Video's test set), or the
    /// BOP split folder [default: `keyframe`, BOP `test`].
    #[arg(long, value_name = "NAME")]
    split: Option<String>,
    /// BOP: the BOP19 targets file whose images are evaluated [default:
    /// `<DIR>/test_targets_bop19.json` for split `test`, else every image of the split].
    #[arg(long, value_name = "FILE")]
    targets: Option<PathBuf>,
    /// Find several instances per class (Hough voting's local maxima), for datasets such as
    /// IC-BIN and T-LESS; each instance's dense quaternions are its Hough inliers (--select is
    /// not used: the segmentation does not tell instances apart), and instances are matched to
    /// estimates of their class by the nearest translation.
    #[arg(long)]
    multi_instance: bool,
    /// The fewest segmented pixels an object needs to be voted for [default: PoseCNN's 500 at
    /// 640×480, scaled to the image area].
    #[arg(long, value_name = "N")]
    min_pixels: Option<usize>,
    /// Refine each Hough centre below a pixel: `rays`, the least-squares intersection of the
    /// inlier pixels' predicted rays, or `centroid:R`, the vote-weighted centroid within R cells.
    /// Not part of PoseCNN, whose centre is the first cell of most votes in raster order: where
    /// an occluded object's visible pixels lie on one side of its centre, that cell sits at one
    /// end of a plateau of tied cells [default: PoseCNN's integer centre].
    #[arg(long, value_name = "rays|centroid:R", value_parser = |s: &str| convposecnn::options::parse_refinement(s).map_err(|e| e.to_string()))]
    refine_centre: Option<SubpixelRefinement>,
    /// BOP: the BOP19 errors whose average recalls are added to the report (VSD needs the test
    /// images' depth): `all`, `none` or a list of vsd, mssd, mspd.
    #[arg(long, value_name = "LIST|all|none", default_value = "all", value_parser = parse_bop_errors)]
    bop_errors: ::std::vec::Vec<BopError>,
    /// Run folder (or checkpoint file) of `convposecnn train`; not needed with --oracle.
    #[arg(long, value_name = "RUN", required_unless_present = "oracle")]
    checkpoint: Option<PathBuf>,
    /// Comma-separated aggregations (naive, markley, markley-norm, markley-segm, pruned(λ), single,
    /// ransac(t), wransac(t); t in radians), or `all` for the paper's set.
    #[arg(long, value_name = "LIST|all", default_value = "all", value_parser = AggSpec::parse_list)]
    agg: ::std::vec::Vec<AggSpec>,
    /// Use the ground-truth segmentation instead of the predicted one (the paper's "GT segm." rows).
    #[arg(long)]
    gt_seg: bool,
    /// Replace the network by each frame's ground-truth fields (labels, directions, ln z, quaternions):
    /// checks the geometry end to end.
    #[arg(long)]
    oracle: bool,
    /// Standard deviation in degrees of the random rotation added to each oracle quaternion.
    #[arg(long, value_name = "DEG", default_value_t = 0.0, requires = "oracle")]
    oracle_noise_deg: f64,
    /// Which dense quaternions belong to an object: `seg` (its segmented pixels) or `inliers`
    /// (the pixels that voted for its Hough centre).
    #[arg(long, value_name = "seg|inliers", default_value = "seg")]
    select: QuaternionSelection,
    /// Report folder (created if missing).
    #[arg(long, value_name = "REPORT")]
    out: PathBuf,
    /// Evaluate at most the first N frames of the split.
    #[arg(long, value_name = "N")]
    max_frames: Option<usize>,
    /// Device: `cpu`, or `cuda` in a build with the `cuda` feature.
    #[arg(long, value_name = "cpu|cuda", default_value = "cpu")]
    device: DeviceKind,
    /// Seed of the RANSAC aggregations and the oracle noise.
    #[arg(long, value_name = "S", default_value_t = 0)]
    seed: u64,
    /// Write -1 (BOP's "not measured") into the BOP19 CSV's `time` column instead of each image's
    /// measured wall time, so that every file of the report depends only on the inputs and the seed.
    #[arg(long)]
    no_timings: bool,
    /// Split the frames over the processes of an MPI job (`mpirun -np N convposecnn eval
    /// --distributed mpi …`): each evaluates a contiguous slice, rank 0 merges them and writes the
    /// same report as one process. Needs a build with the `mpi` feature.
    #[arg(long, value_name = "none|mpi", default_value = "none")]
    distributed: distributed::Mode,
}

/// Estimate the poses in one image and draw them.
///
/// Writes to --out: `poses.json` (class, rotation as w,x,y,z and 3×3 row-major, translation in metres,
/// score), `boxes.png` (the image with projected 3D boxes: prediction green with the object's number,
/// ground truth orange when the image has a `-meta.mat` sibling), `segmentation.png` (the pixels
/// the network gives each object, in one colour per object, named below), `angular_error.png` (per-pixel angle in degrees between each
/// dense quaternion and its object's aggregate, or the ground truth when known, 0 to 45°) and
/// `quat_norm.png` (per-pixel norm of the dense quaternions); a PoseCNN run shows its one RoI
/// quaternion per object on the object's pixels. Each picture has a legend or a colour scale with
/// its unit below it, and one narrower than 480 pixels is enlarged by a whole factor.
///
/// The network sees the image shrunk to fit --max-size (never enlarged) and downsampled by the run's
/// --downsample factor, with the intrinsics scaled to match, so the poses are in the camera of the
/// image as given; the pictures show the network's input. poses.json records both sizes and both
/// sets of intrinsics. Images above 100 megapixels are refused before they are decoded.
#[derive(Debug, clap::Args)]
struct InferArgs {
    /// Run folder (or checkpoint file) of `convposecnn train`.
    #[arg(long, value_name = "RUN")]
    checkpoint: PathBuf,
    /// Colour image (PNG or JPG, at most 100 megapixels); it is resized to the network's resolution
    /// (see --max-size).
    #[arg(long, value_name = "PNG")]
    image: PathBuf,
    /// Camera intrinsics of the image in pixels at its own size, `fx,fy,cx,cy` (negative principal
    /// points are allowed). Defaults to the image's `-meta.mat` sibling; else, for a BOP image
    /// `SCENE/rgb/IMID.png`, its scene's scene_camera.json; else the camera.json of the BOP
    /// dataset the run trained on, which the run folder keeps; else YCB-Video's first camera
    /// scaled to the image size. poses.json says which (`intrinsics_from`).
    #[arg(long, value_name = "fx,fy,cx,cy", allow_hyphen_values = true, value_parser = parse_intrinsics)]
    intrinsics: Option<Intrinsics>,
    /// The largest network input, `WxH`: a larger image is shrunk, keeping its aspect ratio, until
    /// its long side is at most the larger and its short side at most the smaller of W and H. The
    /// default is YCB-Video's resolution, which the paper trains on; each side at most 4096.
    #[arg(long, value_name = "WxH", default_value = "640x480")]
    max_size: ImageSize,
    /// Aggregation of the dense quaternions (any quat-agg spec).
    #[arg(long, value_name = "SPEC", default_value = "markley")]
    agg: AggSpec,
    /// Which dense quaternions belong to an object: `seg` or `inliers`.
    #[arg(long, value_name = "seg|inliers", default_value = "seg")]
    select: QuaternionSelection,
    /// Output folder (created if missing).
    #[arg(long, value_name = "DIR")]
    out: PathBuf,
    /// Device: `cpu`, or `cuda` in a build with the `cuda` feature.
    #[arg(long, value_name = "cpu|cuda", default_value = "cpu")]
    device: DeviceKind,
}

/// Score a BOP19 results file as the BOP challenge does (bop_toolkit's eval_bop19_pose.py).
///
/// Reads the CSV (`METHOD_DATASET-SPLIT.csv`: scene_id,im_id,obj_id,score,R,t,time), the targets
/// and the dataset's annotations, models_eval meshes and (for VSD) test depth images; computes
/// VSD, MSSD and MSPD of the `inst_count` best estimates per target, matches them greedily by
/// score, and prints the average recalls AR_vsd, AR_mssd, AR_mspd and their mean. VSD renders
/// the meshes on the CPU, with OpenGL's sampling rules. Writes `scores_bop19.json` and
/// bop_toolkit's per-estimate error files (`errors/<error>_<scene>.json`) to --out.
#[derive(Debug, clap::Args)]
struct BopEvalArgs {
    /// The BOP dataset folder (camera.json, models_eval/, test/<scene>/).
    #[arg(long, value_name = "DIR")]
    dataset: PathBuf,
    /// The results file, BOP19's CSV format.
    #[arg(long, value_name = "CSV")]
    results: PathBuf,
    /// The targets file; the dataset's test_targets_bop19.json by default.
    #[arg(long, value_name = "JSON")]
    targets: Option<PathBuf>,
    /// The split folder holding the scenes.
    #[arg(long, value_name = "NAME", default_value = "test")]
    split: String,
    /// The errors to compute: `all` (BOP19's score needs the three) or a list of vsd, mssd, mspd.
    #[arg(long, value_name = "LIST|all", default_value = "all", value_parser = BopError::parse_list)]
    errors: ::std::vec::Vec<BopError>,
    /// Folder for scores_bop19.json and the per-estimate errors (created if missing).
    #[arg(long, value_name = "DIR")]
    out: PathBuf,
}

/// Write BOP's mask/ and mask_visib/ for a dataset that has none, from its models and poses.
///
/// Renders each annotated instance's model (models/) at its ground-truth pose with OpenGL's
/// sampling: mask/ is the silhouette, mask_visib/ the visible part, decided as bop_toolkit's
/// calc_gt_masks.py does (BOP19 visibility, delta 15 mm) against the image's depth/ file. An
/// image without depth is decided against the annotated objects rendered together, so an object
/// that is not annotated hides nothing. Prints the visible pixels against scene_gt_info.json's
/// px_count_visib where that file is there, and the instances something unannotated hides.
/// Existing masks are kept unless --overwrite is given; every file is written atomically.
#[derive(Debug, clap::Args)]
struct BopMasksArgs {
    /// The BOP dataset folder (camera.json, models/, <split>/<scene>/).
    #[arg(long, value_name = "DIR")]
    dataset: PathBuf,
    /// The split folder whose scenes get masks.
    #[arg(long, value_name = "NAME", default_value = "test")]
    split: String,
    /// Replace masks that are already there (without it the command refuses, naming the first).
    #[arg(long)]
    overwrite: bool,
    /// Also write every instance's pixel counts, ours and scene_gt_info.json's, to this JSON file.
    #[arg(long, value_name = "JSON")]
    report: Option<PathBuf>,
}

/// Time the pipeline as in the paper's timing tables, on random inputs.
///
/// Reports training iterations per second, the inference time per frame split into the forward
/// pass, Hough voting and each aggregation, and the model size (parameters and checkpoint MiB).
/// Hough voting and the aggregations are timed on a 640x480 frame with 5 objects whose dense
/// quaternions are noisy with 20 % outliers, the same frame as hough-vote's benchmark.
#[derive(Debug, clap::Args)]
struct BenchArgs {
    /// Network size: `small` or `full`.
    #[arg(long, value_name = "small|full", default_value = "small")]
    preset: Preset,
    /// The rotation branch: `convposecnn` times the aggregations, `posecnn` its RoI head on the
    /// Hough layer's boxes (and trains with ShapeMatch on ground-truth RoIs).
    #[arg(
        long,
        value_name = "convposecnn|posecnn",
        default_value = "convposecnn"
    )]
    arch: Architecture,
    /// Input width in pixels, 1 to 4096 (zero-padded to a multiple of 16).
    #[arg(long, value_name = "W", default_value_t = 640)]
    width: u32,
    /// Input height in pixels, 1 to 4096 (zero-padded to a multiple of 16).
    #[arg(long, value_name = "H", default_value_t = 480)]
    height: u32,
    /// Images per training batch, 1 to 64.
    #[arg(long, value_name = "B", default_value_t = paper::BATCH)]
    batch: usize,
    /// Timed training iterations (after one untimed warm-up).
    #[arg(long, value_name = "N", default_value_t = 3)]
    train_iters: u32,
    /// Timed inference frames (after one untimed warm-up).
    #[arg(long, value_name = "N", default_value_t = 3)]
    frames: u32,
    /// Aggregations to time, comma-separated, or `all`.
    #[arg(long, value_name = "LIST|all", default_value = "all", value_parser = AggSpec::parse_list)]
    agg: ::std::vec::Vec<AggSpec>,
    /// Device: `cpu`, or `cuda` in a build with the `cuda` feature.
    #[arg(long, value_name = "cpu|cuda", default_value = "cpu")]
    device: DeviceKind,
    /// Seed of the random weights and inputs.
    #[arg(long, value_name = "S", default_value_t = 0)]
    seed: u64,
    /// How the CPU computes the 3x3 convolutions: `auto` (Winograd F(4x4, 3x3) where a layer
    /// has at least 8 input channels and 128 output tiles of 4x4, im2col elsewhere), `winograd`
    /// (every 3x3 layer) or `im2col` (the direct sum everywhere).
    #[arg(long, value_name = "auto|winograd|im2col", default_value = "auto")]
    conv: ConvAlgorithm,
    /// Print the figures as one JSON object instead of a table.
    #[arg(long)]
    json: bool,
}

/// Set, the binary parses its command line and exits without running it: 0 when clap accepts it.
const PARSE_ONLY_ENV: &str = "CONVPOSECNN_PARSE_ONLY";

fn main() -> ExitCode {
    memory::retain_freed_memory();
    threads::one_candle_thread();
    let matches = Cli::command().get_matches();
    let cli = Cli::from_arg_matches(&matches).unwrap_or_else(|e| e.exit());
    // The options typed on the command line, as clap ids (`lr`, `rot_loss`), not defaults.
    let typed: Vec<String> = matches
        .subcommand()
        .map(|(_, m)| {
            m.ids()
                .filter(|id| m.value_source(id.as_str()) == Some(ValueSource::CommandLine))
                .map(|id| id.to_string())
                .collect()
        })
        .unwrap_or_default();
    if std::env::var_os(PARSE_ONLY_ENV).is_some() {
        // The documentation's command lines are checked against this parser (its tests).
        return ExitCode::SUCCESS;
    }
    diagnostics::init_logging();
    match run(cli.command, typed) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            diagnostics::print_error(&e);
            ExitCode::FAILURE
        }
    }
}

fn run(command: Command, typed: Vec<String>) -> Result<()> {
    match command {
        Command::Synth(a) => synth(a),
        Command::Train(a) => train(a, typed),
        Command::Eval(a) => eval(a),
        Command::Infer(a) => infer(a),
        Command::Bench(a) => bench(a),
        Command::BopEval(a) => bop_eval(a),
        Command::BopMasks(a) => bop_masks(a),
    }
}

/// `MIN,MAX`: two finite numbers.
fn parse_range(text: &str) -> std::result::Result<[f64; 2], String> {
    let numbers: Vec<f64> = text
        .split(',')
        .map(|part| part.trim().parse::<f64>())
        .collect::<std::result::Result<_, _>>()
        .map_err(|e| format!("`{text}`: {e}; expected MIN,MAX"))?;
    match numbers.as_slice() {
        [lo, hi] if lo.is_finite() && hi.is_finite() && lo <= hi => Ok([*lo, *hi]),
        _ => Err(format!("`{text}`: expected MIN,MAX with MIN <= MAX")),
    }
}

fn synth(a: SynthArgs) -> Result<()> {
    if let Some(dataset) = a.models_of {
        let cfg = convposecnn::ModelRenderConfig {
            split: a.split,
            images: a.frames,
            images_per_scene: a.images_per_scene,
            seed: a.seed,
            distance_mm: a.distance_mm,
            elevation_deg: a.elevation_deg,
            objects_per_scene: None,
            backgrounds: a.backgrounds,
            ..convposecnn::ModelRenderConfig::lm_o(&dataset, a.frames)
        };
        let summary = convposecnn::render_dataset_models(&cfg, &mut bars::Bars::default())
            .with_context(|| format!("rendering the models of {}", dataset.display()))?;
        diagnostics::print(&summary)?;
        return Ok(());
    }
    // clap requires --out without --models-of.
    let out = a.out.unwrap_or_default();
    let opts = SynthOptions {
        out,
        frames: a.frames,
        seed: a.seed,
        width: a.width,
        height: a.height,
        objects_per_frame: a.objects_per_frame,
        classes: a.classes,
        backgrounds: a.backgrounds,
        format: a.format,
    };
    let summary = convposecnn::synth(&opts, &mut bars::Bars::default())
        .with_context(|| format!("synthesizing a dataset into {}", opts.out.display()))?;
    diagnostics::print(&summary)?;
    Ok(())
}

fn train(a: TrainArgs, typed: Vec<String>) -> Result<()> {
    let time_limit = a
        .time_limit_min
        .map(|m| {
            std::time::Duration::try_from_secs_f64(m * 60.0).map_err(|_| {
                anyhow::anyhow!(
                    "invalid --time-limit-min `{m}`: expected a non-negative number of minutes"
                )
            })
        })
        .transpose()?;
    let format = layout_for_defaults(&a.data, a.format);
    let mut opts = TrainOptions {
        run: RunConfig {
            data: a.data,
            preset: a.preset,
            downsample: a.downsample,
            // PoseCNN trains with its own ShapeMatch unless another is asked for.
            rot_loss: if a.arch == Architecture::PoseCnn && !typed.iter().any(|t| t == "rot_loss") {
                RotationLoss::ShapeMatchPosecnn
            } else {
                a.rot_loss
            },
            arch: a.arch,
            lr: a.lr,
            seg_hard_threshold: a.seg_hard_threshold,
            seg_score: a.seg_score,
            lr_step: a.lr_step.unwrap_or(u64::MAX),
            batch: a.batch,
            seed: a.seed,
            train_split: a
                .train_split
                .unwrap_or_else(|| format.default_split(SplitPurpose::Train).to_string()),
            val_split: a
                .val_split
                .unwrap_or_else(|| format.default_split(SplitPurpose::Validate).to_string()),
            syn_ratio: a.syn_ratio,
            syn_split: a.syn_split,
            select_on: a.select_on,
            recipe: None,
            recipe_departures: Vec::new(),
            val_every: a.val_every,
            val_frames: a.val_frames,
            patience: a.patience,
            checkpoint_every: a.checkpoint_every,
            backgrounds: a.backgrounds,
            augment: !a.no_augment,
            warmup_steps: a.warmup_steps,
            max_grad_norm: a.max_grad_norm,
            format: a.format,
            objects: None,
            // The processes that start the run set these.
            world_size: 1,
            sampler_version: convposecnn::run_folder::SAMPLER_VERSION,
        },
        out: a.out,
        iters: a.iters,
        vgg16: a.vgg16,
        device: a.device,
        resume: a.resume,
        typed_options: Some(typed),
        time_limit,
    };
    if let Some(recipe) = a.recipe {
        recipe.apply(&mut opts)?;
    }
    let comm = distributed::collective(a.distributed)?;
    let mut bars = distributed::progress(comm.as_ref());
    let summary =
        convposecnn::train::train_with(&opts, bars.as_mut(), comm.as_ref()).with_context(|| {
            format!(
                "training on {} into {}",
                opts.run.data.display(),
                opts.out.display()
            )
        });
    let summary = distributed::settle(comm.as_ref(), summary)?;
    if comm.is_root() {
        diagnostics::print(&summary)?;
    }
    Ok(())
}

/// The layout whose default split names apply: as given, else as recognised; YCB-Video's when
/// the folder is neither (the command then names what it looked for).
fn layout_for_defaults(data: &std::path::Path, format: Option<DatasetFormat>) -> DatasetFormat {
    format
        .or_else(|| convposecnn::dataset::detect_format(data).ok())
        .unwrap_or(DatasetFormat::Ycb)
}

/// `--bop-errors`: `none`, `all` or a list of vsd, mssd, mspd.
fn parse_bop_errors(text: &str) -> Result<Vec<BopError>, String> {
    if text.trim() == "none" {
        return Ok(Vec::new());
    }
    BopError::parse_list(text).map_err(|e| e.to_string())
}

fn eval(a: EvalArgs) -> Result<()> {
    let source = match (a.oracle, a.checkpoint) {
        (true, _) => EvalSource::oracle(a.oracle_noise_deg)?,
        (false, Some(checkpoint)) => EvalSource::Network { checkpoint },
        (false, None) => anyhow::bail!("eval needs --checkpoint RUN or --oracle"),
    };
    let format = layout_for_defaults(&a.data, a.format);
    let opts = EvalOptions {
        split: a
            .split
            .unwrap_or_else(|| format.default_split(SplitPurpose::Test).to_string()),
        data: a.data,
        format: a.format,
        targets: a.targets,
        multi_instance: a.multi_instance,
        min_pixels: a.min_pixels,
        refine_centre: a.refine_centre,
        bop_errors: a.bop_errors,
        source,
        aggs: a.agg,
        gt_seg: a.gt_seg,
        selection: a.select,
        out: a.out,
        max_frames: a.max_frames,
        device: a.device,
        seed: a.seed,
        timings: !a.no_timings,
    };
    let comm = distributed::collective(a.distributed)?;
    let mut bars = distributed::progress(comm.as_ref());
    let outcome = convposecnn::eval::evaluate_with(&opts, bars.as_mut(), comm.as_ref())
        .with_context(|| {
            format!(
                "evaluating on {} split `{}`",
                opts.data.display(),
                opts.split
            )
        });
    if let Some(outcome) = distributed::settle(comm.as_ref(), outcome)? {
        diagnostics::print(&outcome)?;
    }
    Ok(())
}

fn infer(a: InferArgs) -> Result<()> {
    let opts = InferOptions {
        checkpoint: a.checkpoint,
        image: a.image,
        intrinsics: a.intrinsics,
        max_input: a.max_size,
        agg: a.agg,
        selection: a.select,
        out: a.out,
        device: a.device,
    };
    let outcome = convposecnn::infer(&opts)
        .with_context(|| format!("estimating poses in {}", opts.image.display()))?;
    diagnostics::print(&outcome)?;
    Ok(())
}

fn bop_eval(a: BopEvalArgs) -> Result<()> {
    let opts = BopEvalOptions {
        dataset: a.dataset,
        results: a.results,
        targets: a.targets,
        split: a.split,
        errors: a.errors,
        out: a.out,
    };
    let scores = convposecnn::bop_eval(&opts, &mut bars::Bars::default())
        .with_context(|| format!("evaluating {}", opts.results.display()))?;
    diagnostics::print(&scores)?;
    Ok(())
}

fn bop_masks(a: BopMasksArgs) -> Result<()> {
    let opts = BopMasksOptions {
        dataset: a.dataset,
        split: a.split,
        overwrite: a.overwrite,
        report: a.report,
    };
    let summary = convposecnn::bop_masks(&opts, &mut bars::Bars::default())
        .with_context(|| format!("writing the masks of {}", opts.dataset.display()))?;
    diagnostics::print(&summary)?;
    Ok(())
}

fn bench(a: BenchArgs) -> Result<()> {
    let opts = BenchOptions {
        preset: a.preset,
        arch: a.arch,
        resolution: (a.width, a.height),
        batch: a.batch,
        train_iters: a.train_iters,
        frames: a.frames,
        aggs: a.agg,
        device: a.device,
        seed: a.seed,
        conv: a.conv,
    };
    let report = convposecnn::bench(&opts, &mut bars::Bars::default()).context("benchmarking")?;
    if a.json {
        diagnostics::print(&report.to_json())?;
    } else {
        diagnostics::print(&report)?;
    }
    Ok(())
}
