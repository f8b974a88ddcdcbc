//! `convposecnn bop-masks`: BOP's `mask/` and `mask_visib/` for a dataset that has none,
//! rendered from its models at the ground-truth poses through the project's rasteriser.
//!
//! What bop_toolkit's `scripts/calc_gt_masks.py` computes, with one difference where depth is
//! missing:
//!
//! - `mask/IMID_GTID.png`: the silhouette of the model (`models/`) rendered alone at the pose,
//!   with OpenGL's pixel-centre sampling (the same rendering that the VSD error uses);
//! - `mask_visib/IMID_GTID.png`: where the rendered surface is visible, by
//!   `visibility.estimate_visib_mask_gt` in its BOP19 mode with δ = 15 mm
//!   ([`VISIBILITY_DELTA_MM`], `calc_gt_masks.py`'s `delta = 15`). The scene's depth is the
//!   image's `depth/` file where there is one, as in `calc_gt_masks.py`; where there is none, it
//!   is the nearest surface among the annotated objects rendered together. Then visibility is
//!   decided among the annotated objects only: an object that is in the photograph but not
//!   annotated (LM-O's benchvise) hides nothing, so such masks are too large where it occludes.
//!   [`MaskSummary`] compares the visible pixel counts with `scene_gt_info.json`'s
//!   `px_count_visib`, which BOP computed from the real depth, so that a user sees where.
//!
//! Every file is written atomically. Existing masks are kept: the command refuses, naming the
//! first file, unless it is told to overwrite them.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use adds_metrics::bop19::vsd::{Visibility, visible_surface};
use bop_data::{BopDataset, BopScene, GtInfo, GtPose, SceneCamera};
use mesh_raster::{DepthMap, Mesh, Pinhole, render_depth};
use nalgebra::Point3;
use rayon::prelude::*;

use crate::error::{Error, Result};
use crate::progress::Progress;

/// The visibility tolerance of `calc_gt_masks.py` (`delta = 15`, millimetres).
pub const VISIBILITY_DELTA_MM: f64 = 15.0;

/// What `convposecnn bop-masks` is asked to do.
#[derive(Debug, Clone)]
pub struct BopMasksOptions {
    /// The BOP dataset's root (`camera.json`, `models/`, `SPLIT/SCENE/`).
    pub dataset: PathBuf,
    /// The split folder whose scenes get masks (`test`, `train_pbr`, …).
    pub split: String,
    /// Replace masks that are already there.
    pub overwrite: bool,
    /// Where to write the [`MaskSummary`] as JSON, if anywhere.
    pub report: Option<PathBuf>,
}

/// Where an instance's visibility was decided.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum SceneDepth {
    /// Against the image's depth file, as `calc_gt_masks.py` does.
    Measured,
    /// Against the annotated objects rendered together (the image has no depth file).
    Rendered,
}

/// One instance's masks, with BOP's own visible count where `scene_gt_info.json` has it.
#[derive(Debug, Clone, serde::Serialize)]
pub struct InstanceMask {
    /// Scene id.
    pub scene: u32,
    /// Image id.
    pub image: u32,
    /// The instance's index in the image's `scene_gt.json` list.
    pub gt_index: usize,
    /// The object's id.
    pub obj_id: u32,
    /// Pixels of `mask/`.
    pub px_count_all: usize,
    /// Pixels of `mask_visib/`.
    pub px_count_visib: usize,
    /// `scene_gt_info.json`'s `px_count_visib`, when the file is there.
    pub reference_px_count_visib: Option<u64>,
    /// What visibility was decided against.
    pub scene_depth: SceneDepth,
}

impl InstanceMask {
    /// Visible pixels here minus the reference's, when there is a reference.
    pub fn visible_excess(&self) -> Option<i64> {
        let reference = i64::try_from(self.reference_px_count_visib?).ok()?;
        Some(i64::try_from(self.px_count_visib).ok()? - reference)
    }
}

/// Everything `bop-masks` wrote, and how it compares with `scene_gt_info.json`.
#[derive(Debug, Clone, serde::Serialize)]
pub struct MaskSummary {
    /// The split that got masks.
    pub split: String,
    /// Images written.
    pub images: usize,
    /// Of those, images that had a depth file.
    pub images_with_depth: usize,
    /// Every instance, scene by scene and image by image.
    pub instances: Vec<InstanceMask>,
}

impl MaskSummary {
    /// The instances whose visible mask exceeds the reference by more than `fraction` of the
    /// reference and at least `min_pixels`: where something unannotated hides the object.
    pub fn over_counted(&self, fraction: f64, min_pixels: i64) -> Vec<&InstanceMask> {
        self.instances
            .iter()
            .filter(|m| {
                let (Some(excess), Some(reference)) =
                    (m.visible_excess(), m.reference_px_count_visib)
                else {
                    return false;
                };
                #[allow(clippy::cast_precision_loss, reason = "pixel counts below 2^53")]
                let limit = fraction * reference as f64;
                excess >= min_pixels && excess as f64 > limit
            })
            .collect()
    }
}

/// More visible pixels than `scene_gt_info.json` says, by more than this share of its count and…
pub const OVER_COUNT_FRACTION: f64 = 0.2;
/// …at least this many pixels: the instances reported as hidden by something unannotated.
pub const OVER_COUNT_MIN_PIXELS: i64 = 200;
/// The over-counted instances listed one by one in the summary.
const OVER_COUNT_LISTED: usize = 25;

impl std::fmt::Display for MaskSummary {
    /// What was written, then per object the visible pixels against `scene_gt_info.json`'s, and
    /// the instances that something unannotated hides.
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        writeln!(
            f,
            "bop-masks: {} instances in {} images of {} ({} with a depth image); mask/ and mask_visib/ written",
            self.instances.len(),
            self.images,
            self.split,
            self.images_with_depth
        )?;
        let compared: Vec<&InstanceMask> = self
            .instances
            .iter()
            .filter(|m| m.reference_px_count_visib.is_some())
            .collect();
        if compared.is_empty() {
            return writeln!(
                f,
                "no scene_gt_info.json to compare the visible pixels with"
            );
        }
        writeln!(
            f,
            "visible pixels here minus scene_gt_info.json's px_count_visib (from the real depth):"
        )?;
        writeln!(
            f,
            "object      instances  median  p90     max     median share"
        )?;
        let mut by_object: BTreeMap<u32, Vec<&InstanceMask>> = BTreeMap::new();
        for m in &compared {
            by_object.entry(m.obj_id).or_default().push(m);
        }
        for (obj_id, masks) in &by_object {
            write_excess_row(f, &format!("obj_{obj_id:06}"), masks)?;
        }
        write_excess_row(f, "all", &compared)?;
        let over = self.over_counted(OVER_COUNT_FRACTION, OVER_COUNT_MIN_PIXELS);
        writeln!(
            f,
            "{} instances show over {:.0} % and {OVER_COUNT_MIN_PIXELS} px more than the reference: \
             in the real depth, something not annotated hides them (or the depth is off by more \
             than {VISIBILITY_DELTA_MM} mm there)",
            over.len(),
            OVER_COUNT_FRACTION * 100.0
        )?;
        for m in over.iter().take(OVER_COUNT_LISTED) {
            writeln!(
                f,
                "  scene {} image {} instance {} (obj_{:06}): {} px here, {} in scene_gt_info.json",
                m.scene,
                m.image,
                m.gt_index,
                m.obj_id,
                m.px_count_visib,
                m.reference_px_count_visib.unwrap_or(0)
            )?;
        }
        if over.len() > OVER_COUNT_LISTED {
            writeln!(
                f,
                "  … and {} more (--report lists all)",
                over.len() - OVER_COUNT_LISTED
            )?;
        }
        Ok(())
    }
}

/// One row of the excess table: the median, 90th percentile and maximum excess in pixels, and
/// the median excess as a share of the reference.
fn write_excess_row(
    f: &mut std::fmt::Formatter<'_>,
    name: &str,
    masks: &[&InstanceMask],
) -> std::fmt::Result {
    let mut excess: Vec<i64> = masks.iter().filter_map(|m| m.visible_excess()).collect();
    excess.sort_unstable();
    #[allow(clippy::cast_precision_loss, reason = "pixel counts below 2^53")]
    let mut share: Vec<f64> = masks
        .iter()
        .filter_map(|m| {
            let reference = m.reference_px_count_visib? as f64;
            Some(m.visible_excess()? as f64 / reference.max(1.0))
        })
        .collect();
    share.sort_by(f64::total_cmp);
    let at = |q: f64, n: usize| ((n - 1) as f64 * q).round() as usize;
    let n = excess.len();
    if n == 0 {
        return Ok(());
    }
    writeln!(
        f,
        "{name:<11} {n:<10} {:<7} {:<7} {:<7} {:+.1} %",
        excess[at(0.5, n)],
        excess[at(0.9, n)],
        excess[n - 1],
        100.0 * share[at(0.5, n)]
    )
}

/// Renders and writes the masks of every annotated image of `opts.split`.
pub fn bop_masks(opts: &BopMasksOptions, progress: &mut dyn Progress) -> Result<MaskSummary> {
    let dataset = BopDataset::open(&opts.dataset)?;
    let camera = bop_data::read_camera(&dataset.camera_path())?;
    let size = (camera.width as usize, camera.height as usize);
    let scenes = read_scenes(&dataset, &opts.split)?;
    if !opts.overwrite {
        refuse_existing_masks(&scenes)?;
    }
    let meshes = read_meshes(&dataset, &scenes)?;

    let total = scenes.iter().map(|s| s.gt.len()).sum::<usize>();
    progress.start("masks", total as u64);
    let mut instances = Vec::new();
    let mut images_with_depth = 0;
    let mut done = 0u64;
    for scene in &scenes {
        let images: Vec<(&u32, &Vec<GtPose>)> = scene.gt.iter().collect();
        // A few images at a time, so that progress moves and memory stays at a few depth maps.
        for chunk in images.chunks(rayon::current_num_threads().max(1) * 2) {
            let written: Vec<ImageMasks> = chunk
                .par_iter()
                .map(|(image, gts)| write_image_masks(scene, **image, gts, &meshes, size))
                .collect::<Result<_>>()?;
            for w in written {
                images_with_depth += usize::from(w.scene_depth == SceneDepth::Measured);
                instances.extend(w.instances);
                done += 1;
            }
            progress.update(done, "");
        }
    }
    progress.finish();
    let summary = MaskSummary {
        split: opts.split.clone(),
        images: total,
        images_with_depth,
        instances,
    };
    if let Some(path) = &opts.report {
        crate::atomic::write_json_atomic(path, &summary)?;
    }
    Ok(summary)
}

/// One scene's annotations.
struct SceneFiles {
    id: u32,
    paths: BopScene,
    gt: BTreeMap<u32, Vec<GtPose>>,
    camera: BTreeMap<u32, SceneCamera>,
    info: Option<BTreeMap<u32, Vec<GtInfo>>>,
}

fn read_scenes(dataset: &BopDataset, split: &str) -> Result<Vec<SceneFiles>> {
    let mut scenes = Vec::new();
    for id in dataset.scene_ids(split)? {
        let paths = dataset.scene(split, id);
        let info_path = paths.scene_gt_info_path();
        let info = if info_path.is_file() {
            Some(bop_data::read_scene_gt_info(&info_path)?)
        } else {
            None
        };
        scenes.push(SceneFiles {
            id,
            gt: bop_data::read_scene_gt(&paths.scene_gt_path())?,
            camera: bop_data::read_scene_camera(&paths.scene_camera_path())?,
            info,
            paths,
        });
    }
    if scenes.iter().all(|s| s.gt.is_empty()) {
        return Err(Error::Bop(bop_data::Error::Layout {
            path: dataset.root().join(split),
            reason: "has no scene with annotated images".to_string(),
        }));
    }
    Ok(scenes)
}

/// Refuses, naming the first, when any mask this run would write is already there.
fn refuse_existing_masks(scenes: &[SceneFiles]) -> Result<()> {
    for scene in scenes {
        for (&image, gts) in &scene.gt {
            for k in 0..gts.len() {
                for path in [
                    scene.paths.mask_path(image, k),
                    scene.paths.mask_visib_path(image, k),
                ] {
                    if path.exists() {
                        return Err(Error::Run {
                            path,
                            reason: "is already there; bop-masks keeps existing masks unless \
                                     given --overwrite"
                                .to_string(),
                        });
                    }
                }
            }
        }
    }
    Ok(())
}

/// The full meshes (`models/`) of every object the scenes annotate, in millimetres.
fn read_meshes(dataset: &BopDataset, scenes: &[SceneFiles]) -> Result<BTreeMap<u32, Mesh>> {
    let mut meshes = BTreeMap::new();
    for gt in scenes.iter().flat_map(|s| s.gt.values().flatten()) {
        if meshes.contains_key(&gt.obj_id) {
            continue;
        }
        let path = dataset.model_path(gt.obj_id);
        let ply = bop_data::read_ply(&path)?;
        #[allow(
            clippy::cast_possible_truncation,
            reason = "the rasteriser works in f32"
        )]
        let vertices = ply
            .vertices_mm
            .iter()
            .map(|p| Point3::new(p[0] as f32, p[1] as f32, p[2] as f32))
            .collect();
        let mesh = Mesh::new(vertices, ply.faces).map_err(|e| Error::Run {
            path: path.clone(),
            reason: format!("cannot be rendered: {e}"),
        })?;
        meshes.insert(gt.obj_id, mesh);
    }
    Ok(meshes)
}

/// The instances of one image.
struct ImageMasks {
    scene_depth: SceneDepth,
    instances: Vec<InstanceMask>,
}

/// Renders, decides visibility and writes the two masks of every instance of one image.
fn write_image_masks(
    scene: &SceneFiles,
    image: u32,
    gts: &[GtPose],
    meshes: &BTreeMap<u32, Mesh>,
    (width, height): (usize, usize),
) -> Result<ImageMasks> {
    let camera = scene.camera.get(&image).ok_or_else(|| {
        Error::Bop(bop_data::Error::JsonField {
            path: scene.paths.scene_gt_path(),
            at: format!("image {image}"),
            reason: format!(
                "has no entry in {}",
                scene.paths.scene_camera_path().display()
            ),
        })
    })?;
    let renders = render_instances(gts, meshes, &camera.k, width, height);
    let (test_depth, scene_depth) = scene_depth_of(scene, image, camera, &renders, width, height)?;
    let mut instances = Vec::with_capacity(gts.len());
    for (k, (gt, render)) in gts.iter().zip(&renders).enumerate() {
        let silhouette: Vec<bool> = render.iter().map(|&d| d > 0.0).collect();
        let visible = visible_surface(
            render,
            &test_depth,
            width,
            height,
            &camera.k,
            VISIBILITY_DELTA_MM,
            Visibility::Bop19,
        )
        .ok_or_else(|| Error::invalid("image size", format!("{width}x{height}"), "render size"))?;
        write_mask_pair(scene, image, k, (width, height), &silhouette, &visible)?;
        let reference = scene
            .info
            .as_ref()
            .and_then(|info| info.get(&image))
            .and_then(|entries| entries.get(k))
            .map(|e| e.px_count_visib);
        instances.push(InstanceMask {
            scene: scene.id,
            image,
            gt_index: k,
            obj_id: gt.obj_id,
            px_count_all: silhouette.iter().filter(|&&m| m).count(),
            px_count_visib: visible.iter().filter(|&&m| m).count(),
            reference_px_count_visib: reference,
            scene_depth,
        });
    }
    Ok(ImageMasks {
        scene_depth,
        instances,
    })
}

/// Each instance's depth in millimetres, rendered alone (0 where the model is not).
fn render_instances(
    gts: &[GtPose],
    meshes: &BTreeMap<u32, Mesh>,
    k: &nalgebra::Matrix3<f64>,
    width: usize,
    height: usize,
) -> Vec<Vec<f32>> {
    let pinhole = Pinhole::from_matrix(k);
    let mut map = DepthMap::new(width, height);
    gts.iter()
        .map(|gt| {
            // Every annotated object's mesh was read by `read_meshes`.
            match meshes.get(&gt.obj_id) {
                Some(mesh) => {
                    render_depth(mesh, &gt.r, &gt.t_mm, &pinhole, &mut map);
                    map.depth().to_vec()
                }
                None => vec![0.0; width * height],
            }
        })
        .collect()
}

/// The depth visibility is decided against: the image's depth file, else the nearest rendered
/// surface of the annotated objects.
fn scene_depth_of(
    scene: &SceneFiles,
    image: u32,
    camera: &SceneCamera,
    renders: &[Vec<f32>],
    width: usize,
    height: usize,
) -> Result<(Vec<f32>, SceneDepth)> {
    let path = scene.paths.depth_path(image);
    if path.is_file() {
        let depth = bop_data::read_depth_mm(&path, camera.depth_scale)?;
        if (depth.width as usize, depth.height as usize) != (width, height) {
            return Err(Error::Run {
                path,
                reason: format!(
                    "is {}x{}, but camera.json says the images are {width}x{height}",
                    depth.width, depth.height
                ),
            });
        }
        return Ok((depth.mm, SceneDepth::Measured));
    }
    let mut nearest = vec![0.0f32; width * height];
    for render in renders {
        for (n, &d) in nearest.iter_mut().zip(render) {
            if d > 0.0 && (*n == 0.0 || d < *n) {
                *n = d;
            }
        }
    }
    Ok((nearest, SceneDepth::Rendered))
}

fn write_mask_pair(
    scene: &SceneFiles,
    image: u32,
    k: usize,
    (width, height): (usize, usize),
    silhouette: &[bool],
    visible: &[bool],
) -> Result<()> {
    for (path, mask) in [
        (scene.paths.mask_path(image, k), silhouette),
        (scene.paths.mask_visib_path(image, k), visible),
    ] {
        create_parent(&path)?;
        #[allow(clippy::cast_possible_truncation, reason = "camera.json sizes are u32")]
        bop_data::write_mask(&path, width as u32, height as u32, mask)?;
    }
    Ok(())
}

fn create_parent(path: &Path) -> Result<()> {
    match path.parent() {
        Some(dir) => std::fs::create_dir_all(dir).map_err(|e| Error::OutputDir {
            path: dir.to_path_buf(),
            source: e,
        }),
        None => Ok(()),
    }
}
