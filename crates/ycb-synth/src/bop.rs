//! The BOP writer: [`generate_bop`] writes the generator's videos as a dataset in the BOP layout
//! (bop_toolkit's `docs/bop_datasets_format.md`), which `bop_data` reads.
//!
//! ```text
//! camera.json                     YCB-Video's first camera scaled to the image, depth_scale 0.1
//! models/obj_OBJID.ply            the 21 stand-in meshes in millimetres (binary PLY)
//! models/models_info.json         diameter, bounding box, symmetries
//! models_eval/…                   the same meshes and info (the stand-ins need no resampling)
//! train_pbr/SCENEID/              the training videos, one scene each
//! test/SCENEID/                   the held-out videos, one scene each
//!     rgb/IMID.png                colour with the background drawn in, as YCB's data/ frames
//!     depth/IMID.png              16-bit depth, millimetres / 0.1 (YCB's depth PNG values)
//!     mask/IMID_GTID.png          the instance's whole silhouette in the image
//!     mask_visib/IMID_GTID.png    its visible pixels
//!     scene_gt.json  scene_camera.json  scene_gt_info.json
//! test_targets_bop19.json         test instances at least 10 % visible
//! ```
//!
//! Ids: object ids are the YCB-Video class ids 1..=21, and every object's model is written
//! whatever `classes` the scenes draw from (as the YCB layout's `models/` holds all 21). Scene
//! ids are the YCB generator's video numbers (`train_pbr/` holds videos 0 to the first held-out
//! one, `test/` the rest), and image ids are the frame numbers less one (from 0, as in BOP's
//! PBR training sets). Each image is the frame [`crate::generate`] writes as
//! `data/VIDEO/FRAME-color.png` for the same configuration: the same seed gives the same views
//! in both layouts. The `data_syn/` frames (`syn_frames`) and the keyframe list have no BOP
//! counterpart and are not written.
//!
//! Every placed object is an annotated instance (as in BOP's PBR sets, which annotate hidden
//! objects too); with `min_pixels` of 1 or more every object of a frame shows at least that many
//! pixels, so each has a visible mask. `test_targets_bop19.json` lists per test image the objects
//! with an instance of `visib_fract` ≥ 0.1, as bop_toolkit's `enumerate_test_targets.py` does.
//! The masks and `scene_gt_info.json` come from the renderer's own silhouettes and label map
//! (`bop_data::gt_info`), not from bop_toolkit's depth-based visibility test.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use bop_data::{
    ContinuousSymmetry, DatasetCamera, GtInfo, GtPose, ModelInfo, PlyMesh, SceneCamera, Target,
    gt_info, model_file_name, write_camera, write_depth, write_mask, write_models_info, write_ply,
    write_scene_camera, write_scene_gt, write_scene_gt_info, write_targets,
};
use frames::ClassId;
use frames::files::{depth_png_from_m, write_rgb8_png};
use nalgebra::{Matrix3, Matrix4, Point3, Vector3};
use rayon::prelude::*;
use ycb_data::{SYMMETRIC_CLASSES, object_classes};

use crate::error::Result;
use crate::generate::{
    FrameContext, Job, STREAM_VIEW, SynthConfig, VideoPlan, claim_output_folder, create_dir,
    load_backgrounds, run_jobs, sample_videos, scene_options, stream_rng,
};
use crate::objects::{albedo, object_mesh, object_points};
use crate::raster::{Light, render_frame};

/// A depth PNG value times this is millimetres (`depth_scale`): 0.1 mm per unit, so the values
/// are those of YCB-Video's depth PNGs (10,000 per metre).
pub const BOP_DEPTH_SCALE: f64 = 0.1;

/// The split of the training videos.
pub const BOP_TRAIN_SPLIT: &str = "train_pbr";

/// The split of the held-out videos.
pub const BOP_TEST_SPLIT: &str = "test";

/// The visible fraction from which a test instance is a BOP19 target (bop_toolkit's
/// `min_visib_fract`).
const MIN_TARGET_VISIB_FRACT: f64 = 0.1;

/// Millimetres per metre.
const MM_PER_M: f64 = 1000.0;

/// Two vertices closer than this, in millimetres, are the same point for the symmetry check:
/// the meshes' coordinates are `f32` metres, exact to about 10⁻⁵ mm.
const SYMMETRY_TOLERANCE_MM: f64 = 1e-3;

/// What [`generate_bop`] wrote.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct BopSummary {
    /// The dataset root.
    pub root: PathBuf,
    /// Scenes in `train_pbr/`.
    pub train_scenes: usize,
    /// Images in `train_pbr/`.
    pub train_images: usize,
    /// Scenes in `test/`.
    pub test_scenes: usize,
    /// Images in `test/`.
    pub test_images: usize,
    /// Annotated instances in both splits (entries of the `scene_gt.json` files).
    pub instances: usize,
    /// Entries of `test_targets_bop19.json`.
    pub targets: usize,
    /// Object models in `models/` (and in `models_eval/`).
    pub objects: usize,
    /// Views drawn again because an object showed fewer than `min_pixels` pixels.
    pub redrawn_views: usize,
}

/// One image's annotations, in the order of its instances.
struct ImageAnnotations {
    poses: Vec<GtPose>,
    infos: Vec<GtInfo>,
    redraws: usize,
}

/// Writes a dataset in the BOP layout under `cfg.out_dir` (see the [module docs](self) for the
/// layout and the ids).
///
/// `progress(done, total)` is called on the calling thread after each image (in completion
/// order); images are rendered and written in parallel on rayon's pool. As [`crate::generate`],
/// it refuses a non-empty folder that synth did not write, and replaces a dataset it wrote.
/// Every file is written atomically; each scene's annotation files follow all images, and
/// `test_targets_bop19.json` comes last, so a dataset without it is incomplete.
pub fn generate_bop(
    cfg: &SynthConfig,
    progress: &mut dyn FnMut(usize, usize),
) -> Result<BopSummary> {
    cfg.check()?;
    let root = cfg.out_dir.as_path();
    let backgrounds = match &cfg.backgrounds {
        Some(dir) => load_backgrounds(dir, cfg.width, cfg.height)?,
        None => Vec::new(),
    };
    let plan = VideoPlan::new(cfg);
    let intrinsics = ycb_data::ycb_first_camera(cfg.width, cfg.height);

    claim_output_folder(root)?;
    let objects = write_models(root)?;
    write_camera(
        &root.join("camera.json"),
        &DatasetCamera {
            width: cfg.width as u32,
            height: cfg.height as u32,
            fx_fy_cx_cy: [intrinsics.fx, intrinsics.fy, intrinsics.cx, intrinsics.cy],
            depth_scale: BOP_DEPTH_SCALE,
        },
    )?;
    for video in 0..plan.videos {
        let dir = scene_dir(root, &plan, video);
        for sub in ["rgb", "depth", "mask", "mask_visib"] {
            create_dir(&dir.join(sub))?;
        }
    }

    let scene_options = scene_options(cfg);
    let scenes = sample_videos(cfg, &scene_options, backgrounds.len(), plan.videos);
    let jobs: Vec<(usize, usize)> = (0..plan.videos)
        .flat_map(|video| (1..=plan.frames_in(video)).map(move |frame| (video, frame)))
        .collect();
    let context = FrameContext {
        cfg,
        intrinsics,
        scene_options,
        scenes: &scenes,
        backgrounds: &backgrounds,
    };
    let annotations = run_jobs(
        &jobs,
        |&(video, frame)| write_image(&context, &scene_dir(root, &plan, video), video, frame),
        progress,
    )?;

    // The annotation files, scene by scene, after every image.
    let camera = SceneCamera {
        k: intrinsics.matrix(),
        depth_scale: BOP_DEPTH_SCALE,
    };
    let mut targets = Vec::new();
    let mut instances = 0;
    let mut redrawn_views = 0;
    let mut images = annotations.into_iter();
    for video in 0..plan.videos {
        let (mut gt, mut info, mut cameras) = (BTreeMap::new(), BTreeMap::new(), BTreeMap::new());
        for im_id in 0..plan.frames_in(video) as u32 {
            // `run_jobs` returns one result per job, in job order: video by video, frame by frame.
            let Some(image) = images.next() else {
                unreachable!("one annotation per image");
            };
            instances += image.poses.len();
            redrawn_views += image.redraws;
            if video >= plan.first_val {
                targets.extend(image_targets(video as u32, im_id, &image));
            }
            gt.insert(im_id, image.poses);
            info.insert(im_id, image.infos);
            cameras.insert(im_id, camera.clone());
        }
        let dir = scene_dir(root, &plan, video);
        write_scene_gt(&dir.join("scene_gt.json"), &gt)?;
        write_scene_camera(&dir.join("scene_camera.json"), &cameras)?;
        write_scene_gt_info(&dir.join("scene_gt_info.json"), &info)?;
    }
    write_targets(&root.join("test_targets_bop19.json"), &targets)?;

    let images_in = |videos: std::ops::Range<usize>| -> usize {
        videos.map(|video| plan.frames_in(video)).sum()
    };
    Ok(BopSummary {
        root: root.to_path_buf(),
        train_scenes: plan.first_val,
        train_images: images_in(0..plan.first_val),
        test_scenes: plan.videos - plan.first_val,
        test_images: images_in(plan.first_val..plan.videos),
        instances,
        targets: targets.len(),
        objects,
        redrawn_views,
    })
}

/// `train_pbr/VIDEO` or `test/VIDEO`, six digits.
fn scene_dir(root: &Path, plan: &VideoPlan, video: usize) -> PathBuf {
    let split = if video >= plan.first_val {
        BOP_TEST_SPLIT
    } else {
        BOP_TRAIN_SPLIT
    };
    root.join(split).join(format!("{video:06}"))
}

/// Renders frame `frame` (1-based) of `video` exactly as [`crate::generate`] does and writes it
/// as image `frame − 1` of the scene in `dir`, with its masks; returns its annotations.
fn write_image(
    context: &FrameContext<'_>,
    dir: &Path,
    video: usize,
    frame: usize,
) -> Result<ImageAnnotations> {
    let cfg = context.cfg;
    // The stream and index of `generate`'s `data/` frames, so that both layouts show one view.
    let mut rng = stream_rng(cfg.seed, STREAM_VIEW, ((video as u64) << 24) | frame as u64);
    let scene = &context.scenes[video].0;
    let composed = context.render_view(Job::Video { video, frame }, scene, &mut rng)?;
    let r = &composed.rendered;
    let (w, h) = (r.width as u32, r.height as u32);
    let im_id = frame - 1;
    write_rgb8_png(&dir.join(format!("rgb/{im_id:06}.png")), &r.color, w, h)?;
    let depth = depth_png_from_m(&r.depth_m, MM_PER_M / BOP_DEPTH_SCALE);
    write_depth(&dir.join(format!("depth/{im_id:06}.png")), w, h, &depth)?;

    let mut poses = Vec::with_capacity(composed.poses.len());
    let mut infos = Vec::with_capacity(composed.poses.len());
    for (gt_id, pose) in composed.poses.iter().enumerate() {
        // The silhouette: the object rendered alone (the light does not change coverage). A
        // pixel the object shows in the frame is one its triangles cover, so it is in here too.
        let alone = render_frame(
            std::slice::from_ref(pose),
            &context.intrinsics,
            r.width,
            r.height,
            &Light::headlight(),
        );
        let full: Vec<bool> = alone.label.iter().map(|&l| l != 0).collect();
        // Scenes hold distinct classes, so the label map's class is this instance.
        let visible: Vec<bool> = r.label.iter().map(|&l| l == pose.class.0).collect();
        let name = format!("{im_id:06}_{gt_id:06}.png");
        write_mask(&dir.join("mask").join(&name), w, h, &full)?;
        write_mask(&dir.join("mask_visib").join(&name), w, h, &visible)?;
        infos.push(gt_info(&full, &visible, &depth, w, h));
        poses.push(GtPose {
            obj_id: u32::from(pose.class.0),
            r: pose.cam_from_obj.rotation.to_rotation_matrix().into_inner(),
            t_mm: pose.cam_from_obj.translation.vector * MM_PER_M,
        });
    }
    Ok(ImageAnnotations {
        poses,
        infos,
        redraws: composed.redraws,
    })
}

/// The BOP19 targets of one test image: each object with instances at least 10 % visible, in
/// the order of their first instance, as `enumerate_test_targets.py` lists them.
fn image_targets(scene_id: u32, im_id: u32, image: &ImageAnnotations) -> Vec<Target> {
    let mut targets: Vec<Target> = Vec::new();
    for (pose, info) in image.poses.iter().zip(&image.infos) {
        if info.visib_fract < MIN_TARGET_VISIB_FRACT {
            continue;
        }
        match targets.iter_mut().find(|t| t.obj_id == pose.obj_id) {
            Some(target) => target.inst_count += 1,
            None => targets.push(Target {
                scene_id,
                im_id,
                obj_id: pose.obj_id,
                inst_count: 1,
            }),
        }
    }
    targets
}

/// `models/` and `models_eval/`: each object's PLY and `models_info.json`; returns the number of
/// objects.
fn write_models(root: &Path) -> Result<usize> {
    let models: Vec<(u32, PlyMesh, ModelInfo)> = object_classes()
        .collect::<Vec<_>>()
        .into_par_iter()
        .filter_map(|class| {
            let mesh = bop_mesh(class)?;
            let info = model_info(class, &mesh);
            Some((u32::from(class.0), mesh, info))
        })
        .collect();
    let info: BTreeMap<u32, ModelInfo> = models
        .iter()
        .map(|(id, _, info)| (*id, info.clone()))
        .collect();
    for folder in ["models", "models_eval"] {
        let dir = root.join(folder);
        create_dir(&dir)?;
        for (obj_id, mesh, _) in &models {
            write_ply(&dir.join(model_file_name(*obj_id)), mesh)?;
        }
        write_models_info(&dir.join("models_info.json"), &info)?;
    }
    Ok(models.len())
}

/// The stand-in of `class` in millimetres, each coordinate the `f32` the PLY file stores, so
/// that `models_info.json` describes the vertices exactly as a reader gets them.
fn bop_mesh(class: ClassId) -> Option<PlyMesh> {
    let mesh = object_mesh(class)?;
    let vertices_mm = mesh
        .positions
        .iter()
        .map(|p| {
            p.coords
                .map(|c| f64::from((f64::from(c) * MM_PER_M) as f32))
                .into()
        })
        .collect();
    Some(PlyMesh {
        vertices_mm,
        faces: mesh.triangles.clone(),
        colors: Vec::new(),
    })
}

/// `models_info.json`'s entry of a mesh: the largest distance between two vertices, the
/// bounding box, and for YCB-Video's symmetric classes the symmetries the stand-in has.
fn model_info(class: ClassId, mesh: &PlyMesh) -> ModelInfo {
    let vertices: Vec<Vector3<f64>> = mesh.vertices_mm.iter().map(|&v| v.into()).collect();
    let mut diameter_sq = 0.0f64;
    for (k, a) in vertices.iter().enumerate() {
        for b in &vertices[k + 1..] {
            diameter_sq = diameter_sq.max((a - b).norm_squared());
        }
    }
    let (mut lo, mut hi) = ([f64::INFINITY; 3], [f64::NEG_INFINITY; 3]);
    for v in &vertices {
        for axis in 0..3 {
            lo[axis] = lo[axis].min(v[axis]);
            hi[axis] = hi[axis].max(v[axis]);
        }
    }
    let (symmetries_discrete, symmetries_continuous) = symmetries(class, &vertices);
    ModelInfo {
        diameter_mm: diameter_sq.sqrt(),
        min_mm: lo,
        size_mm: [hi[0] - lo[0], hi[1] - lo[1], hi[2] - lo[2]],
        symmetries_discrete,
        symmetries_continuous,
    }
}

/// The symmetries `models_info.json` lists for `class`: none for the classes YCB-Video treats as
/// asymmetric (their stand-ins' textures carry marks that a half turn moves), and for the five
/// symmetric ones ([`SYMMETRIC_CLASSES`]) those their stand-ins truly have, shape and texture:
///
/// - `024_bowl` is a solid of revolution about z ([`crate::object_mesh`] keeps its x and y
///   scales equal), painted by the radius alone: a continuous symmetry about z through the
///   origin. The mesh is a 48-sided approximation, so the symmetry is exact for turns by
///   multiples of 7.5° and holds in between up to the facets' depth (under 0.2 mm);
/// - `036_wood_block` and `061_foam_brick` are boxes painted by |x|, |y| and |z|: the half turns
///   about x, y and z (their extents all differ, so no quarter turn);
/// - `051_large_clamp` and `052_extra_large_clamp` are mirror-symmetric in x and in z and painted
///   by |x| and y: the half turn about y.
///
/// The box and clamp symmetries are not taken on trust: each half turn about an axis is listed
/// when it maps every vertex onto a vertex and keeps the texture at every surface sample.
fn symmetries(
    class: ClassId,
    vertices: &[Vector3<f64>],
) -> (Vec<Matrix4<f64>>, Vec<ContinuousSymmetry>) {
    if !SYMMETRIC_CLASSES.contains(&class) {
        return (Vec::new(), Vec::new());
    }
    if class == ClassId(13) {
        let about_z = ContinuousSymmetry {
            axis: [0.0, 0.0, 1.0],
            offset_mm: [0.0; 3],
        };
        return (Vec::new(), vec![about_z]);
    }
    let samples = object_points(class).unwrap_or_default();
    let half_turns = [[1.0, -1.0, -1.0], [-1.0, 1.0, -1.0], [-1.0, -1.0, 1.0]];
    let discrete = half_turns
        .iter()
        .map(|&d| Matrix3::from_diagonal(&Vector3::from(d)))
        .filter(|rotation| {
            let shape_kept = vertices.iter().all(|v| {
                let moved = rotation * v;
                vertices
                    .iter()
                    .any(|w| (w - moved).norm() < SYMMETRY_TOLERANCE_MM)
            });
            let r32: Matrix3<f32> = rotation.cast();
            let texture_kept = samples
                .iter()
                .all(|p| albedo(class, *p) == albedo(class, Point3::from(r32 * p.coords)));
            shape_kept && texture_kept
        })
        .map(|rotation| rotation.to_homogeneous())
        .collect();
    (discrete, Vec::new())
}

#[cfg(test)]
mod tests {
    use super::*;
    use ycb_data::class_extents_m;

    fn info(class: u8) -> ModelInfo {
        let class = ClassId(class);
        let mesh = bop_mesh(class).unwrap_or_default();
        model_info(class, &mesh)
    }

    #[test]
    fn the_symmetric_classes_get_their_nominal_symmetries_and_no_other_class_any() {
        let half_turn = |d: [f64; 3]| Matrix3::from_diagonal(&Vector3::from(d)).to_homogeneous();
        let about_x = half_turn([1.0, -1.0, -1.0]);
        let about_y = half_turn([-1.0, 1.0, -1.0]);
        let about_z = half_turn([-1.0, -1.0, 1.0]);
        for id in 1..=21u8 {
            let i = info(id);
            let expected = match id {
                16 | 21 => vec![about_x, about_y, about_z],
                19 | 20 => vec![about_y],
                _ => Vec::new(),
            };
            assert_eq!(i.symmetries_discrete, expected, "class {id}");
            assert_eq!(
                i.symmetries_continuous.len(),
                usize::from(id == 13),
                "class {id}"
            );
        }
    }

    #[test]
    fn the_bowl_turned_by_a_facet_maps_onto_itself() {
        let mesh = bop_mesh(ClassId(13)).unwrap_or_default();
        let vertices: Vec<Vector3<f64>> = mesh.vertices_mm.iter().map(|&v| v.into()).collect();
        let turn = nalgebra::Rotation3::from_axis_angle(&Vector3::z_axis(), 7.5f64.to_radians());
        for v in &vertices {
            let moved = turn * v;
            assert!(
                vertices.iter().any(|w| (w - moved).norm() < 1e-2),
                "{v:?} turned is not a vertex"
            );
        }
    }

    #[test]
    fn models_info_gives_the_extents_in_millimetres() {
        for class in object_classes() {
            let i = info(class.0);
            let e = class_extents_m(class).unwrap_or_default();
            for (axis, extent_m) in e.iter().enumerate() {
                let extent_mm = extent_m * 1000.0;
                // The bowl's x and y share one scale, so they match only roughly.
                let tolerance = if class.0 == 13 { 0.1 } else { 1e-3 };
                let (min, size) = (i.min_mm[axis], i.size_mm[axis]);
                assert!(
                    (size - extent_mm).abs() <= tolerance * extent_mm,
                    "{class:?} axis {axis}: {size} mm"
                );
                // Centred on the bounding box.
                assert!((min + size / 2.0).abs() < 1e-3);
            }
            let box_diagonal = Vector3::from(i.size_mm).norm();
            assert!(i.diameter_mm <= box_diagonal + 1e-9 && i.diameter_mm > 0.5 * box_diagonal);
        }
    }
}
