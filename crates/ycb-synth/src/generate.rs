//! The dataset writer: [`SynthConfig`], [`generate`] and the files of one frame.

use std::path::{Path, PathBuf};
use std::sync::mpsc;

use frames::files::{
    depth_png_from_m, remove_if_present, write_atomic, write_depth_png, write_label_png,
    write_rgb8_png, write_rgba8_png,
};
use frames::meta::matrix_from_isometry;
use frames::{FrameMeta, Intrinsics};
use nalgebra::{Isometry3, Point3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;
use ycb_data::{CLASS_NAMES, MetaFile, NUM_CLASSES, Vertmap, class_name, object_classes};

use crate::error::{Result, SynthError};
use crate::objects::{object_mesh, object_points};
use crate::raster::{ObjectPose, RenderedFrame, render_frame};
use crate::scene::{
    BackgroundStyle, ClassSubset, ObjectsPerFrame, Scene, SceneOptions, background_pixel,
    sample_camera, sample_light, sample_scene,
};

/// Depth PNG units per metre, as in YCB-Video (`factor_depth` = 10000).
pub const FACTOR_DEPTH: f64 = 10000.0;

/// Views tried per frame before [`generate`] gives up on a scene.
const MAX_VIEW_ATTEMPTS: usize = 300;

/// Everything [`generate`] needs; start from a preset and change fields.
#[derive(Clone, Debug, PartialEq)]
pub struct SynthConfig {
    /// The dataset root to write (created if missing).
    pub out_dir: PathBuf,
    /// Image width in pixels; the first YCB-Video camera is scaled from 640.
    pub width: usize,
    /// Image height in pixels; the first YCB-Video camera is scaled from 480.
    pub height: usize,
    /// Frames in `data/`, split over videos of `frames_per_video` frames (at least 2 frames and
    /// 2 videos, so that train and validation videos are disjoint).
    pub frames: usize,
    /// Frames per video in `data/`; each video is one scene seen from a new random view per frame.
    pub frames_per_video: usize,
    /// Share of the videos held out for `val.txt` (at least one video, and at least one left for training),
    /// as YCB-Video holds out 12 of its 92 videos.
    pub val_fraction: f64,
    /// Every `keyframe_every`-th frame of the validation videos is listed in `keyframe.txt`.
    pub keyframe_every: usize,
    /// Frames in `data_syn/`: independent scenes with an RGBA colour image, transparent background.
    pub syn_frames: usize,
    /// Seed of every random choice; the same seed gives byte-identical files.
    pub seed: u64,
    /// Objects per scene.
    pub objects_per_frame: ObjectsPerFrame,
    /// The classes scenes are drawn from (every object by default).
    pub classes: ClassSubset,
    /// A view is drawn again until every object shows at least this many label pixels.
    pub min_pixels: usize,
    /// A folder of `.jpg`/`.jpeg`/`.png` images used as the backgrounds of `data/` frames
    /// (resized to the frame); `None` draws a procedural table and wall.
    pub backgrounds: Option<PathBuf>,
    /// Objects rest on a table plane (drawn into the procedural background, with depth);
    /// otherwise they float with random orientations.
    pub table_plane: bool,
}

impl SynthConfig {
    /// A small dataset for the demo and for CPU training: 320×240, 120 frames in 6 videos, 60 synthetic
    /// frames, 3 to 5 objects on a table.
    pub fn small(out_dir: impl Into<PathBuf>) -> Self {
        Self {
            out_dir: out_dir.into(),
            width: 320,
            height: 240,
            frames: 120,
            frames_per_video: 20,
            val_fraction: 0.25,
            keyframe_every: 2,
            syn_frames: 60,
            seed: 0,
            objects_per_frame: ObjectsPerFrame { min: 3, max: 5 },
            classes: ClassSubset::all(),
            min_pixels: 150,
            backgrounds: None,
            table_plane: true,
        }
    }

    /// The same settings at another resolution, with `min_pixels` scaled by the change in image area.
    pub fn with_resolution(mut self, width: usize, height: usize) -> Self {
        let ratio = (width * height) as f64 / (self.width * self.height).max(1) as f64;
        self.min_pixels = ((self.min_pixels as f64 * ratio).round() as usize).max(1);
        self.width = width;
        self.height = height;
        self
    }

    pub(crate) fn check(&self) -> Result<()> {
        let bad = |reason: String| Err(SynthError::Config { reason });
        if self.width < 16 || self.height < 16 || self.width > 4096 || self.height > 4096 {
            return bad(format!(
                "image size {}x{} is outside 16..=4096",
                self.width, self.height
            ));
        }
        if self.frames < 2 {
            return bad(format!(
                "frames = {}: at least 2 are needed for disjoint train and val videos",
                self.frames
            ));
        }
        if self.frames_per_video == 0 || self.keyframe_every == 0 {
            return bad("frames_per_video and keyframe_every must be at least 1".to_string());
        }
        if !(self.val_fraction > 0.0 && self.val_fraction < 1.0) {
            return bad(format!(
                "val_fraction = {} is outside (0, 1)",
                self.val_fraction
            ));
        }
        if self.objects_per_frame.min > self.classes.len() {
            return bad(format!(
                "every frame needs at least {} objects but the class subset {} holds only {}",
                self.objects_per_frame.min,
                self.classes,
                self.classes.len()
            ));
        }
        if self.frames > 999_999 || self.syn_frames > 1_000_000 {
            return bad("frame numbers have six digits".to_string());
        }
        Ok(())
    }
}

/// What [`generate`] wrote.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Summary {
    /// The dataset root.
    pub root: PathBuf,
    /// Number of videos in `data/`.
    pub videos: usize,
    /// Frames listed in `train.txt`.
    pub train_frames: usize,
    /// Frames listed in `val.txt`.
    pub val_frames: usize,
    /// Frames listed in `keyframe.txt` (a subset of the validation frames).
    pub keyframes: usize,
    /// Frames in `data_syn/`.
    pub syn_frames: usize,
    /// Views drawn again because an object showed fewer than `min_pixels` pixels.
    pub redrawn_views: usize,
}

/// One frame to write.
#[derive(Clone, Copy, Debug)]
pub(crate) enum Job {
    /// Frame `frame` (1-based) of video `video` in `data/`.
    Video { video: usize, frame: usize },
    /// Frame `index` of `data_syn/`.
    Synthetic { index: usize },
}

impl Job {
    fn id(&self) -> String {
        match self {
            Job::Video { video, frame } => format!("data/{video:04}/{frame:06}"),
            Job::Synthetic { index } => format!("data_syn/{index:06}"),
        }
    }
}

/// Independent random streams of a generation run.
const STREAM_SCENE: u64 = 1;
pub(crate) const STREAM_VIEW: u64 = 2;
const STREAM_SYN: u64 = 3;

/// A generator for item `index` of stream `stream`, independent of the order items are processed in.
pub(crate) fn stream_rng(seed: u64, stream: u64, index: u64) -> ChaCha8Rng {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    rng.set_stream(stream);
    rng.set_word_pos(u128::from(index) << 24);
    ChaCha8Rng::seed_from_u64(rng.random())
}

/// The image-set lists of a dataset, written after every frame.
const IMAGE_SET_LISTS: [&str; 4] = ["train.txt", "val.txt", "keyframe.txt", "trainval.txt"];

/// Writes a whole dataset in the YCB-Video layout under `cfg.out_dir`.
///
/// `progress(done, total)` is called on the calling thread after each frame (in completion order);
/// frames are rendered and written in parallel on rayon's pool. Files already present are
/// overwritten; the image-set lists come last, so a dataset without them is incomplete.
pub fn generate(cfg: &SynthConfig, progress: &mut dyn FnMut(usize, usize)) -> Result<Summary> {
    cfg.check()?;
    let root = cfg.out_dir.as_path();
    let backgrounds = match &cfg.backgrounds {
        Some(dir) => load_backgrounds(dir, cfg.width, cfg.height)?,
        None => Vec::new(),
    };

    let plan = VideoPlan::new(cfg);
    let (videos, first_val) = (plan.videos, plan.first_val);
    let frames_in = |video: usize| plan.frames_in(video);

    // Every option is checked above; only now is anything written. A folder holding anything but
    // a dataset this generator wrote is refused, and an earlier generated dataset is removed
    // whole, so no stale frame of it is left for a trainer to pick up.
    claim_output_folder(root)?;
    // The image-set lists are written last, so they mark a complete dataset; an older dataset's
    // lists go first, so that a run that fails midway never leaves old lists over new frames.
    for name in IMAGE_SET_LISTS {
        remove_if_present(&root.join("image_sets").join(name))?;
    }
    write_static_files(root)?;
    for video in 0..videos {
        create_dir(&root.join("data").join(format!("{video:04}")))?;
    }
    if cfg.syn_frames > 0 {
        create_dir(&root.join("data_syn"))?;
    }

    let scene_options = scene_options(cfg);
    let scenes = sample_videos(cfg, &scene_options, backgrounds.len(), videos);

    let mut jobs: Vec<Job> = (0..videos)
        .flat_map(|video| (1..=frames_in(video)).map(move |frame| Job::Video { video, frame }))
        .collect();
    jobs.extend((0..cfg.syn_frames).map(|index| Job::Synthetic { index }));

    let context = FrameContext {
        cfg,
        intrinsics: ycb_data::ycb_first_camera(cfg.width, cfg.height),
        scene_options,
        scenes: &scenes,
        backgrounds: &backgrounds,
    };
    let redrawn_views: usize = run_jobs(&jobs, |job| context.write_frame(root, *job), progress)?
        .into_iter()
        .sum();

    let mut train = Vec::new();
    let mut val = Vec::new();
    let mut keyframes = Vec::new();
    for video in 0..videos {
        for frame in 1..=frames_in(video) {
            let id = format!("{video:04}/{frame:06}");
            if video >= first_val {
                if (frame - 1) % cfg.keyframe_every == 0 {
                    keyframes.push(id.clone());
                }
                val.push(id);
            } else {
                train.push(id);
            }
        }
    }
    let sets = root.join("image_sets");
    let mut trainval = train.clone();
    trainval.extend(val.iter().cloned());
    for (name, list) in IMAGE_SET_LISTS
        .into_iter()
        .zip([&train, &val, &keyframes, &trainval])
    {
        write_lines(&sets.join(name), list.iter().map(String::as_str))?;
    }

    Ok(Summary {
        root: root.to_path_buf(),
        videos,
        train_frames: train.len(),
        val_frames: val.len(),
        keyframes: keyframes.len(),
        syn_frames: cfg.syn_frames,
        redrawn_views,
    })
}

/// The videos of `data/` (the BOP writer's scenes): how many, how many frames each, which are
/// held out.
pub(crate) struct VideoPlan {
    /// Number of videos (at least 2).
    pub(crate) videos: usize,
    /// The first held-out video; the videos from it on are the validation (test) videos.
    pub(crate) first_val: usize,
    frames: usize,
}

impl VideoPlan {
    pub(crate) fn new(cfg: &SynthConfig) -> Self {
        let videos = cfg.frames.div_ceil(cfg.frames_per_video).max(2);
        let val_videos = ((videos as f64 * cfg.val_fraction).round() as usize).clamp(1, videos - 1);
        Self {
            videos,
            first_val: videos - val_videos,
            frames: cfg.frames,
        }
    }

    /// Frames in `video`: the frames shared out as evenly as possible, the first videos one more.
    pub(crate) fn frames_in(&self, video: usize) -> usize {
        self.frames / self.videos + usize::from(video < self.frames % self.videos)
    }
}

/// The scene options of a configuration.
pub(crate) fn scene_options(cfg: &SynthConfig) -> SceneOptions {
    SceneOptions {
        objects_per_frame: cfg.objects_per_frame,
        classes: cfg.classes,
        table_plane: cfg.table_plane,
    }
}

/// Each video's scene, background style and background image (an index into the
/// `backgrounds` loaded images, 0 when there are none).
pub(crate) fn sample_videos(
    cfg: &SynthConfig,
    scene_options: &SceneOptions,
    backgrounds: usize,
    videos: usize,
) -> Vec<(Scene, BackgroundStyle, usize)> {
    (0..videos)
        .map(|video| {
            let mut rng = stream_rng(cfg.seed, STREAM_SCENE, video as u64);
            let scene = sample_scene(scene_options, &mut rng);
            let style = BackgroundStyle::sample(&mut rng);
            let background = if backgrounds == 0 {
                0
            } else {
                rng.random_range(0..backgrounds)
            };
            (scene, style, background)
        })
        .collect()
}

/// Runs `work` on every job in parallel on rayon's pool and returns the results in job order;
/// `progress(done, total)` is called on the calling thread after each job (in completion order).
/// The first error stops the run and is returned.
pub(crate) fn run_jobs<J: Sync, R: Send>(
    jobs: &[J],
    work: impl Fn(&J) -> Result<R> + Sync,
    progress: &mut dyn FnMut(usize, usize),
) -> Result<Vec<R>> {
    let total = jobs.len();
    let (sender, receiver) = mpsc::channel::<(usize, R)>();
    std::thread::scope(|s| {
        let worker = s.spawn(|| {
            jobs.par_iter()
                .enumerate()
                .try_for_each_with(sender, |sender, (index, job)| {
                    let result = work(job)?;
                    // The receiver lives until every sender is gone, so this cannot fail.
                    let _ = sender.send((index, result));
                    Ok::<(), SynthError>(())
                })
        });
        let mut results: Vec<Option<R>> = std::iter::repeat_with(|| None).take(total).collect();
        let mut done = 0;
        for (index, result) in receiver {
            done += 1;
            results[index] = Some(result);
            progress(done, total);
        }
        match worker.join() {
            // Without an error every job sent its result, so every slot is filled.
            Ok(outcome) => outcome.map(|()| results.into_iter().flatten().collect()),
            // A panic in a worker is re-raised as it is: it is a bug, not bad input.
            Err(panic) => std::panic::resume_unwind(panic),
        }
    })
}

/// The file that marks a folder as one [`generate`] wrote; it is written before anything else.
pub const MARKER_FILE: &str = "ycb-synth.txt";

/// The entries a generated dataset consists of, in either layout (YCB-Video's, then the BOP
/// writer's); [`claim_output_folder`] removes exactly these, so that a folder regenerated in the
/// other layout keeps nothing of the first.
const GENERATED_ENTRIES: [&str; 10] = [
    "data",
    "data_syn",
    "image_sets",
    "models",
    "classes.txt",
    "camera.json",
    "models_eval",
    "train_pbr",
    "test",
    "test_targets_bop19.json",
];

/// Makes `root` ready for a new dataset: a new or empty folder is used as it is; a folder with
/// [`MARKER_FILE`] loses the entries a generated dataset has; any other folder is refused, naming
/// its first unexpected entry, so that no user's files are ever overwritten.
pub(crate) fn claim_output_folder(root: &Path) -> Result<()> {
    let entries: Vec<std::ffi::OsString> = match std::fs::read_dir(root) {
        Ok(entries) => entries
            .map(|e| e.map(|e| e.file_name()))
            .collect::<std::io::Result<_>>()
            .map_err(|e| SynthError::io(root, e))?,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => Vec::new(),
        Err(e) => return Err(SynthError::io(root, e)),
    };
    if entries.is_empty() {
        create_dir(root)?;
    } else if !entries.iter().any(|e| e == MARKER_FILE) {
        let mut names: Vec<String> = entries
            .iter()
            .map(|e| e.to_string_lossy().into_owned())
            .collect();
        names.sort();
        return Err(SynthError::Config {
            reason: format!(
                "{} already holds files that synth did not write (such as `{}`); choose a new or empty folder",
                root.display(),
                names[0]
            ),
        });
    } else {
        for name in GENERATED_ENTRIES {
            let path = root.join(name);
            let removed = if path.is_dir() {
                std::fs::remove_dir_all(&path)
            } else {
                std::fs::remove_file(&path)
            };
            match removed {
                Ok(()) => {}
                Err(e) if e.kind() == std::io::ErrorKind::NotFound => {}
                Err(e) => return Err(SynthError::io(&path, e)),
            }
        }
    }
    write_atomic(
        &root.join(MARKER_FILE),
        b"This folder is a dataset written by `convposecnn synth`; synth may replace it.\n",
    )?;
    Ok(())
}

pub(crate) fn create_dir(path: &Path) -> Result<()> {
    std::fs::create_dir_all(path).map_err(|e| SynthError::io(path, e))
}

fn write_lines<'a>(path: &Path, lines: impl Iterator<Item = &'a str>) -> Result<()> {
    let mut text = String::new();
    for line in lines {
        text.push_str(line);
        text.push('\n');
    }
    Ok(write_atomic(path, text.as_bytes())?)
}

/// `classes.txt` (at the root and in `image_sets/`) and `models/<name>/points.xyz`.
fn write_static_files(root: &Path) -> Result<()> {
    create_dir(&root.join("image_sets"))?;
    let names = &CLASS_NAMES[1..NUM_CLASSES];
    write_lines(&root.join("classes.txt"), names.iter().copied())?;
    write_lines(
        &root.join("image_sets").join("classes.txt"),
        names.iter().copied(),
    )?;
    for class in object_classes() {
        let dir = root.join("models").join(class_name(class));
        create_dir(&dir)?;
        let mut text = String::new();
        for p in object_points(class).unwrap_or_default() {
            text.push_str(&format!("{:.6} {:.6} {:.6}\n", p.x, p.y, p.z));
        }
        write_atomic(&dir.join("points.xyz"), text.as_bytes())?;
    }
    Ok(())
}

/// Background images, resized to the frame, as RGB8.
pub(crate) fn load_backgrounds(dir: &Path, width: usize, height: usize) -> Result<Vec<Vec<u8>>> {
    let mut paths: Vec<PathBuf> = std::fs::read_dir(dir)
        .map_err(|e| SynthError::io(dir, e))?
        .filter_map(|entry| entry.ok().map(|e| e.path()))
        .filter(|p| {
            p.extension()
                .and_then(|e| e.to_str())
                .is_some_and(|e| matches!(e.to_ascii_lowercase().as_str(), "jpg" | "jpeg" | "png"))
        })
        .collect();
    // read_dir's order depends on the file system; sorting keeps runs reproducible.
    paths.sort();
    if paths.is_empty() {
        return Err(SynthError::NoBackgrounds {
            path: dir.to_path_buf(),
        });
    }
    paths
        .par_iter()
        .map(|path| {
            let img = image::open(path).map_err(|e| SynthError::Background {
                path: path.clone(),
                reason: e.to_string(),
            })?;
            let resized = img.resize_to_fill(
                width as u32,
                height as u32,
                image::imageops::FilterType::Triangle,
            );
            Ok(resized.to_rgb8().into_raw())
        })
        .collect()
}

/// What every frame of a run shares.
pub(crate) struct FrameContext<'a> {
    pub(crate) cfg: &'a SynthConfig,
    pub(crate) intrinsics: Intrinsics,
    pub(crate) scene_options: SceneOptions,
    pub(crate) scenes: &'a [(Scene, BackgroundStyle, usize)],
    pub(crate) backgrounds: &'a [Vec<u8>],
}

/// A frame ready to be written.
pub(crate) struct ComposedFrame {
    pub(crate) rendered: RenderedFrame,
    pub(crate) poses: Vec<ObjectPose>,
    pub(crate) cam_from_world: Isometry3<f64>,
    pub(crate) redraws: usize,
}

impl FrameContext<'_> {
    /// Renders views of `scene` until every object shows at least `min_pixels` pixels.
    pub(crate) fn render_view(
        &self,
        job: Job,
        scene: &Scene,
        rng: &mut ChaCha8Rng,
    ) -> Result<ComposedFrame> {
        let (w, h) = (self.cfg.width, self.cfg.height);
        for attempt in 0..MAX_VIEW_ATTEMPTS {
            let cam_from_world = sample_camera(scene, rng);
            let light = sample_light(rng);
            let poses: Vec<ObjectPose> = scene
                .objects
                .iter()
                .map(|(class, world_from_obj)| ObjectPose {
                    class: *class,
                    cam_from_obj: cam_from_world * world_from_obj,
                })
                .collect();
            let rendered = render_frame(&poses, &self.intrinsics, w, h, &light);
            let mut counts = [0usize; NUM_CLASSES];
            for &l in &rendered.label {
                counts[usize::from(l)] += 1;
            }
            if poses
                .iter()
                .all(|p| counts[p.class.index()] >= self.cfg.min_pixels)
            {
                let mut frame = ComposedFrame {
                    rendered,
                    poses,
                    cam_from_world,
                    redraws: attempt,
                };
                if let Job::Video { video, .. } = job {
                    self.paint_background(&mut frame, video, &light);
                }
                return Ok(frame);
            }
        }
        Err(SynthError::NoValidView {
            frame: job.id(),
            attempts: MAX_VIEW_ATTEMPTS,
            min_pixels: self.cfg.min_pixels,
        })
    }

    fn paint_background(
        &self,
        frame: &mut ComposedFrame,
        video: usize,
        light: &crate::raster::Light,
    ) {
        let (scene, style, background) = &self.scenes[video];
        let image = self.backgrounds.get(*background).map(Vec::as_slice);
        paint_background(
            &mut frame.rendered,
            image,
            (style, scene),
            &frame.cam_from_world,
            &self.intrinsics,
            light,
        );
    }

    /// Renders and writes one frame; returns how many views were drawn again.
    fn write_frame(&self, root: &Path, job: Job) -> Result<usize> {
        let (frame, base) = match job {
            Job::Video { video, frame } => {
                let mut rng = stream_rng(
                    self.cfg.seed,
                    STREAM_VIEW,
                    ((video as u64) << 24) | frame as u64,
                );
                let scene = &self.scenes[video].0;
                let composed = self.render_view(job, scene, &mut rng)?;
                (
                    composed,
                    root.join("data")
                        .join(format!("{video:04}"))
                        .join(format!("{frame:06}")),
                )
            }
            Job::Synthetic { index } => {
                let mut rng = stream_rng(self.cfg.seed, STREAM_SYN, index as u64);
                let scene = sample_scene(&self.scene_options, &mut rng);
                let composed = self.render_view(job, &scene, &mut rng)?;
                (composed, root.join("data_syn").join(format!("{index:06}")))
            }
        };
        let path = |suffix: &str| {
            let mut name = base
                .file_name()
                .map(|n| n.to_os_string())
                .unwrap_or_default();
            name.push(suffix);
            base.with_file_name(name)
        };
        let r = &frame.rendered;
        let (w, h) = (r.width as u32, r.height as u32);
        match job {
            Job::Video { .. } => write_rgb8_png(&path("-color.png"), &r.color, w, h)?,
            Job::Synthetic { .. } => {
                let mut rgba = Vec::with_capacity(r.color.len() / 3 * 4);
                for (rgb, &l) in r.color.chunks_exact(3).zip(&r.label) {
                    rgba.extend_from_slice(rgb);
                    rgba.push(if l == 0 { 0 } else { 255 });
                }
                write_rgba8_png(&path("-color.png"), &rgba, w, h)?;
            }
        }
        let depth = depth_png_from_m(&r.depth_m, FACTOR_DEPTH);
        write_depth_png(&path("-depth.png"), &depth, w, h)?;
        write_label_png(&path("-label.png"), &r.label, w, h)?;
        let boxes = match job {
            Job::Video { .. } => Some(self.boxes(&frame.poses)),
            Job::Synthetic { .. } => None,
        };
        let redraws = frame.redraws;
        let meta = self.meta(frame);
        let bytes = ycb_data::mat::encode_meta(&meta, &ycb_data::mat::WriteOptions::compressed())?;
        write_atomic(&path("-meta.mat"), &bytes)?;
        if let Some(text) = boxes {
            write_atomic(&path("-box.txt"), text.as_bytes())?;
        }
        Ok(redraws)
    }

    /// The frame's annotations; the vertmap moves into them, so that it is never copied.
    fn meta(&self, frame: ComposedFrame) -> MetaFile {
        let k = self.intrinsics.matrix();
        let r = frame.rendered;
        MetaFile {
            frame: FrameMeta {
                cls_indexes: frame.poses.iter().map(|p| p.class).collect(),
                poses: frame
                    .poses
                    .iter()
                    .map(|p| matrix_from_isometry(&p.cam_from_obj))
                    .collect(),
                center: frame
                    .poses
                    .iter()
                    .map(|p| {
                        let c = k * p.cam_from_obj.translation.vector;
                        [c.x / c.z, c.y / c.z]
                    })
                    .collect(),
                intrinsic_matrix: k,
            },
            factor_depth: FACTOR_DEPTH,
            rotation_translation_matrix: Some(matrix_from_isometry(&frame.cam_from_world)),
            vertmap: Some(Vertmap {
                width: r.width,
                height: r.height,
                data: r.vertmap,
            }),
        }
    }

    /// `-box.txt`: per object, the box of its whole projected mesh (occluded parts included), clipped
    /// to the image, with two decimals as in the dataset.
    fn boxes(&self, poses: &[ObjectPose]) -> String {
        let (w, h) = (self.cfg.width as f64 - 1.0, self.cfg.height as f64 - 1.0);
        let mut text = String::new();
        for pose in poses {
            let Some(mesh) = object_mesh(pose.class) else {
                continue;
            };
            let (mut lo, mut hi) = ([f64::INFINITY; 2], [f64::NEG_INFINITY; 2]);
            for p in &mesh.positions {
                let q: Point3<f64> = pose.cam_from_obj * p.cast::<f64>();
                let uv = self.intrinsics.project(&q);
                for a in 0..2 {
                    lo[a] = lo[a].min(uv[a]);
                    hi[a] = hi[a].max(uv[a]);
                }
            }
            text.push_str(&format!(
                "{} {:.2} {:.2} {:.2} {:.2}\n",
                class_name(pose.class),
                lo[0].clamp(0.0, w),
                lo[1].clamp(0.0, h),
                hi[0].clamp(0.0, w),
                hi[1].clamp(0.0, h)
            ));
        }
        text
    }
}

/// Paints the pixels no object covers: from `image` (RGB8 of the frame's size) where there is
/// one, else the procedural table and wall of `style` around `table`'s centre, with their depth.
pub(crate) fn paint_background(
    r: &mut RenderedFrame,
    image: Option<&[u8]>,
    (style, table): (&BackgroundStyle, &Scene),
    cam_from_world: &Isometry3<f64>,
    intrinsics: &Intrinsics,
    light: &crate::raster::Light,
) {
    let world_from_cam = cam_from_world.inverse();
    for v in 0..r.height {
        for u in 0..r.width {
            let i = v * r.width + u;
            if r.label[i] != 0 {
                continue;
            }
            if let Some(image) = image {
                r.color[3 * i..3 * i + 3].copy_from_slice(&image[3 * i..3 * i + 3]);
            } else {
                let px = background_pixel(style, table, &world_from_cam, intrinsics, light, u, v);
                for k in 0..3 {
                    r.color[3 * i + k] = (px.rgb[k] * 255.0).round().clamp(0.0, 255.0) as u8;
                }
                r.depth_m[i] = px.depth_m;
            }
        }
    }
}
