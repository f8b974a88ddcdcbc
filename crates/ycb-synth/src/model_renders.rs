//! Renders of a BOP dataset's own models: [`render_models`] adds a rendered training split
//! (`train_pbr/` by default) to an existing BOP dataset, drawn from the dataset's PLY models
//! (`models/`), painted with their vertex colours, through the dataset's camera (`camera.json`).
//!
//! Each scene places the objects upright on a table, as LM-O's stand (in its 150 photographs the
//! model z axes of the objects of an image agree within 2–12°, the egg box's once 57°):
//! model z up, tilted by at most `max_tilt_deg` about a random horizontal axis, turned about z at
//! random, and set on the table, apart where there is room, within a disc that grows with the
//! number of objects. Its images see the scene from cameras at a distance and elevation drawn
//! uniformly from the configured ranges (LM-O's README: 346–1500 mm and −14° to 89°), looking at
//! the scene centre moved by up to 6 cm, with up to 0.2 rad of roll and a random light. An
//! image is drawn again until every object's origin projects inside it; objects may hide each
//! other, and every placed object is an annotated instance, as in BOP's PBR sets.
//!
//! Backgrounds are the procedural table and wall of the YCB generator, or pictures from a
//! folder. The split is written into `.SPLIT.partial-PID/` beside it (one per process, so two
//! runs at once never share one) and renamed when complete, so
//! an interrupted run leaves no half-written split; an existing split is refused.
//!
//! Departures from BOP's PBR sets: no physics (objects stand, never tumble), Lambert shading of
//! the vertex colours instead of path tracing, and masks and `scene_gt_info.json` from the
//! renderer's silhouettes and label map, as [`crate::generate_bop`] writes them.

use std::collections::BTreeMap;
use std::f64::consts::TAU;
use std::path::{Path, PathBuf};

use bop_data::{
    DatasetCamera, GtInfo, GtPose, SceneCamera, gt_info, model_file_name, read_camera, read_ply,
    write_depth, write_mask, write_scene_camera, write_scene_gt, write_scene_gt_info,
};
use frames::Intrinsics;
use frames::files::{depth_png_from_m, write_rgb8_png};
use nalgebra::{Isometry3, Point3, Translation3, UnitQuaternion, Vector3};
use rand::Rng;
use rand_chacha::ChaCha8Rng;

use crate::bop::BOP_DEPTH_SCALE;
use crate::error::{Result, SynthError};
use crate::generate::paint_background;
use crate::generate::{create_dir, load_backgrounds, run_jobs, stream_rng};
use crate::mesh::Mesh;
use crate::raster::{Drawable, Paint, render_drawables};
use crate::scene::{BackgroundStyle, Scene, camera_looking_at, sample_light};

/// Views tried per image before the run gives up.
const MAX_VIEW_ATTEMPTS: usize = 300;

/// Millimetres per metre.
const MM_PER_M: f64 = 1000.0;

/// Random streams of the renders, apart from the YCB generator's.
const STREAM_MODEL_SCENE: u64 = 11;
const STREAM_MODEL_VIEW: u64 = 12;

/// Gap kept between the footprints of neighbouring objects, in metres.
const PLACEMENT_GAP_M: f64 = 0.005;

/// Tries to find a free place for one object before it is allowed to overlap.
const PLACEMENT_TRIES: usize = 200;

/// How far the camera's aim strays from the scene centre, per axis, in metres.
const AIM_JITTER_M: f64 = 0.06;

/// The camera's roll about its axis, at most, in radians.
const MAX_ROLL_RAD: f64 = 0.2;

/// What [`render_models`] renders, and where.
#[derive(Clone, Debug, PartialEq)]
pub struct ModelRenderConfig {
    /// The BOP dataset whose `models/` and `camera.json` are used, and which receives the split.
    pub dataset: PathBuf,
    /// The split folder to write (`train_pbr`); it must not exist yet.
    pub split: String,
    /// Images in all.
    pub images: usize,
    /// Images per scene: each scene is one arrangement of the objects seen from new views.
    pub images_per_scene: usize,
    /// Seed of every random choice; the same seed gives the same files.
    pub seed: u64,
    /// The camera's distance to the scene centre, in millimetres: smallest and largest.
    pub distance_mm: [f64; 2],
    /// The camera's elevation above the table plane, in degrees: smallest and largest.
    pub elevation_deg: [f64; 2],
    /// The most an object leans from upright, in degrees.
    pub max_tilt_deg: f64,
    /// Objects per scene, drawn without repetition; `None` places every model in every scene.
    pub objects_per_scene: Option<usize>,
    /// A folder of `.jpg`/`.jpeg`/`.png` backgrounds; `None` draws a procedural table and wall.
    pub backgrounds: Option<PathBuf>,
}

impl ModelRenderConfig {
    /// LM-O's test distribution (its README: 346–1500 mm, elevation −14° to 89°), 25 images a
    /// scene, every object in every scene, tilts up to 10°.
    pub fn lm_o(dataset: impl Into<PathBuf>, images: usize) -> Self {
        Self {
            dataset: dataset.into(),
            split: crate::BOP_TRAIN_SPLIT.to_string(),
            images,
            images_per_scene: 25,
            seed: 0,
            distance_mm: [346.0, 1500.0],
            elevation_deg: [-14.0, 89.0],
            max_tilt_deg: 10.0,
            objects_per_scene: None,
            backgrounds: None,
        }
    }

    fn check(&self) -> Result<()> {
        let bad = |reason: String| Err(SynthError::Config { reason });
        let [d0, d1] = self.distance_mm;
        let [e0, e1] = self.elevation_deg;
        if self.images == 0 || self.images > 999_999 || self.images_per_scene == 0 {
            return bad(format!(
                "images = {} and images per scene = {}: need 1..=999999 and at least 1",
                self.images, self.images_per_scene
            ));
        }
        if !(d0.is_finite() && d1.is_finite() && 10.0 <= d0 && d0 <= d1) {
            return bad(format!(
                "distance range {d0}..{d1} mm: need 10 <= smallest <= largest"
            ));
        }
        if !(e0.is_finite() && e1.is_finite() && -90.0 <= e0 && e0 <= e1 && e1 <= 90.0) {
            return bad(format!(
                "elevation range {e0}..{e1}°: need -90 <= smallest <= largest <= 90"
            ));
        }
        if !(0.0..=90.0).contains(&self.max_tilt_deg) {
            return bad(format!("tilt {}° is outside 0..=90", self.max_tilt_deg));
        }
        if self.split.is_empty()
            || !self
                .split
                .chars()
                .all(|c| c.is_ascii_alphanumeric() || c == '_' || c == '-')
        {
            return bad(format!(
                "split name `{}`: use letters, digits, `_` and `-`",
                self.split
            ));
        }
        Ok(())
    }
}

/// What [`render_models`] wrote.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct ModelRenderSummary {
    /// The split folder written.
    pub split_dir: PathBuf,
    /// Scenes written.
    pub scenes: usize,
    /// Images written.
    pub images: usize,
    /// Annotated instances (entries of the `scene_gt.json` files).
    pub instances: usize,
    /// Distinct objects drawn from.
    pub objects: usize,
    /// Image size.
    pub width: u32,
    /// Image size.
    pub height: u32,
    /// Views drawn again because an object's origin fell outside the image.
    pub redrawn_views: usize,
}

/// One model ready to draw.
struct RenderModel {
    obj_id: u32,
    mesh: Mesh,
    colours: Vec<[f32; 3]>,
}

/// One scene: the objects' poses on the table (`world_from_obj`, z up) and its background.
struct ModelScene {
    objects: Vec<(usize, Isometry3<f64>)>,
    table: Scene,
    style: BackgroundStyle,
    background: usize,
}

/// One written image's annotations, in the order of its instances.
struct ImageAnnotations {
    poses: Vec<GtPose>,
    infos: Vec<GtInfo>,
    redraws: usize,
}

/// Renders `cfg.images` images of the dataset's models and writes them as split `cfg.split`
/// of the dataset (placement, cameras and files as `model_renders.rs` describes them);
/// `progress(done, total)` follows the images. A failure removes this run's partial folder.
pub fn render_models(
    cfg: &ModelRenderConfig,
    progress: &mut dyn FnMut(usize, usize),
) -> Result<ModelRenderSummary> {
    cfg.check()?;
    let camera = read_camera(&cfg.dataset.join("camera.json"))?;
    let models = load_models(&cfg.dataset)?;
    let (w, h) = (camera.width as usize, camera.height as usize);
    let backgrounds = match &cfg.backgrounds {
        Some(dir) => load_backgrounds(dir, w, h)?,
        None => Vec::new(),
    };
    let (split_dir, partial) = claim_split(cfg)?;

    let written = write_split(cfg, &camera, &models, &backgrounds, &partial, progress);
    let (scenes, instances, redrawn_views) = match written {
        Ok(counts) => counts,
        Err(e) => {
            // The folder is this process's own, and incomplete.
            let _ = std::fs::remove_dir_all(&partial);
            return Err(e);
        }
    };
    if let Err(e) = std::fs::rename(&partial, &split_dir) {
        let _ = std::fs::remove_dir_all(&partial);
        return Err(if split_dir.exists() {
            split_exists(&split_dir)
        } else {
            SynthError::io(&split_dir, e)
        });
    }
    Ok(ModelRenderSummary {
        split_dir,
        scenes,
        images: cfg.images,
        instances,
        objects: models.len(),
        width: camera.width,
        height: camera.height,
        redrawn_views,
    })
}

/// Renders every image into `partial` and writes the scenes' annotation files; returns the
/// scenes, instances and redrawn views.
fn write_split(
    cfg: &ModelRenderConfig,
    camera: &DatasetCamera,
    models: &[RenderModel],
    backgrounds: &[Vec<u8>],
    partial: &Path,
    progress: &mut dyn FnMut(usize, usize),
) -> Result<(usize, usize, usize)> {
    let scenes: Vec<ModelScene> = (0..cfg.images.div_ceil(cfg.images_per_scene))
        .map(|scene| sample_model_scene(cfg, models, backgrounds.len(), scene))
        .collect();
    for scene in 0..scenes.len() {
        let dir = partial.join(format!("{scene:06}"));
        for sub in ["rgb", "depth", "mask", "mask_visib"] {
            create_dir(&dir.join(sub))?;
        }
    }
    let context = RenderContext {
        cfg,
        camera,
        intrinsics: intrinsics_of(camera),
        models,
        scenes: &scenes,
        backgrounds,
    };
    let jobs: Vec<usize> = (0..cfg.images).collect();
    let annotations = run_jobs(
        &jobs,
        |&image| context.write_image(partial, image),
        progress,
    )?;
    let (instances, redrawn_views) = write_annotations(cfg, camera, partial, annotations)?;
    Ok((scenes.len(), instances, redrawn_views))
}

/// The split folder and this process's `.SPLIT.partial-PID` folder it is written in; the split
/// must not exist. Of two runs at once only the first to finish can rename its folder into place.
fn claim_split(cfg: &ModelRenderConfig) -> Result<(PathBuf, PathBuf)> {
    let split_dir = cfg.dataset.join(&cfg.split);
    if split_dir.exists() {
        return Err(split_exists(&split_dir));
    }
    let partial = cfg
        .dataset
        .join(format!(".{}.partial-{}", cfg.split, std::process::id()));
    // Left by an interrupted run of the same process id: nobody else writes it.
    match std::fs::remove_dir_all(&partial) {
        Err(e) if e.kind() != std::io::ErrorKind::NotFound => {
            return Err(SynthError::io(&partial, e));
        }
        _ => {}
    }
    Ok((split_dir, partial))
}

fn split_exists(split_dir: &Path) -> SynthError {
    SynthError::Config {
        reason: format!(
            "{} already exists; remove it or write another split (--split)",
            split_dir.display()
        ),
    }
}

/// The models of `models/`, in metres, with their vertex colours (mid-grey for a model without).
fn load_models(dataset: &Path) -> Result<Vec<RenderModel>> {
    let models_dir = dataset.join("models");
    let info = bop_data::read_models_info(&models_dir.join("models_info.json"))?;
    info.keys()
        .map(|&obj_id| {
            let path = models_dir.join(model_file_name(obj_id));
            if obj_id == 0 || obj_id > u32::from(u8::MAX) {
                return Err(SynthError::Config {
                    reason: format!(
                        "{}: object id {obj_id} does not fit the label map (1..=255)",
                        path.display()
                    ),
                });
            }
            let ply = read_ply(&path)?;
            Ok(render_model(obj_id, &ply))
        })
        .collect()
}

/// A PLY model as a render mesh: metres, normals pointing outwards, colours in 0..=1.
fn render_model(obj_id: u32, ply: &bop_data::PlyMesh) -> RenderModel {
    let positions = ply
        .vertices_mm
        .iter()
        .map(|v| Point3::new(v[0], v[1], v[2]).map(|c| (c / MM_PER_M) as f32))
        .collect();
    let mut mesh = Mesh::from_triangles(positions, ply.faces.clone());
    // Normals follow the winding; a mesh wound the other way encloses a negative volume.
    if mesh.signed_volume() < 0.0 {
        for n in &mut mesh.normals {
            *n = -*n;
        }
    }
    let colours = if ply.colors.len() == ply.vertices_mm.len() {
        ply.colors
            .iter()
            .map(|c| c.map(|v| f32::from(v) / 255.0))
            .collect()
    } else {
        vec![[0.5; 3]; ply.vertices_mm.len()]
    };
    RenderModel {
        obj_id,
        mesh,
        colours,
    }
}

fn intrinsics_of(camera: &DatasetCamera) -> Intrinsics {
    let [fx, fy, cx, cy] = camera.fx_fy_cx_cy;
    Intrinsics { fx, fy, cx, cy }
}

/// Scene `scene`: which objects, their upright poses on the table, and its background.
fn sample_model_scene(
    cfg: &ModelRenderConfig,
    models: &[RenderModel],
    backgrounds: usize,
    scene: usize,
) -> ModelScene {
    let mut rng = stream_rng(cfg.seed, STREAM_MODEL_SCENE, scene as u64);
    let count = cfg
        .objects_per_scene
        .unwrap_or(models.len())
        .clamp(1, models.len());
    let chosen = rand::seq::index::sample(&mut rng, models.len(), count);
    // LM-O's eight objects stand within about 40 cm of each other.
    let spread_m = 0.05 + 0.02 * count as f64;
    let mut placed: Vec<(Vector3<f64>, f64)> = Vec::with_capacity(count);
    let mut objects = Vec::with_capacity(count);
    for model in chosen.iter() {
        let rotation = upright_rotation(cfg.max_tilt_deg, &mut rng);
        let vertices: Vec<Vector3<f64>> = models[model]
            .mesh
            .positions
            .iter()
            .map(|p| rotation * p.coords.cast::<f64>())
            .collect();
        let radius = vertices.iter().map(|v| v.xy().norm()).fold(0.0, f64::max);
        let lift = -vertices.iter().map(|v| v.z).fold(f64::INFINITY, f64::min);
        let mut position = Vector3::new(0.0, 0.0, lift);
        for _ in 0..PLACEMENT_TRIES {
            let (r, a) = (
                spread_m * rng.random::<f64>().sqrt(),
                rng.random::<f64>() * TAU,
            );
            position = Vector3::new(r * a.cos(), r * a.sin(), lift);
            let free = placed
                .iter()
                .all(|(c, rc)| (c.xy() - position.xy()).norm() >= rc + radius + PLACEMENT_GAP_M);
            if free {
                break;
            }
        }
        placed.push((position, radius));
        objects.push((
            model,
            Isometry3::from_parts(Translation3::from(position), rotation),
        ));
    }
    let centre = placed.iter().map(|(c, _)| c).sum::<Vector3<f64>>() / count as f64;
    let table = Scene {
        objects: Vec::new(),
        centre: Point3::new(centre.x, centre.y, 0.0),
        table_plane: true,
    };
    let style = BackgroundStyle::sample(&mut rng);
    let background = if backgrounds == 0 {
        0
    } else {
        rng.random_range(0..backgrounds)
    };
    ModelScene {
        objects,
        table,
        style,
        background,
    }
}

/// Model z up, leaning by up to `max_tilt_deg` about a random horizontal axis, turned about z.
fn upright_rotation(max_tilt_deg: f64, rng: &mut impl Rng) -> UnitQuaternion<f64> {
    let turn = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), rng.random::<f64>() * TAU);
    let axis_angle = rng.random::<f64>() * TAU;
    let axis = nalgebra::Unit::new_normalize(Vector3::new(axis_angle.cos(), axis_angle.sin(), 0.0));
    let tilt = rng.random::<f64>() * max_tilt_deg.to_radians();
    UnitQuaternion::from_axis_angle(&axis, tilt) * turn
}

/// A camera at a random distance, elevation and azimuth around `centre`, looking near it:
/// `cam_from_world` with x right, y down and z forward.
fn sample_view(
    cfg: &ModelRenderConfig,
    centre: &Point3<f64>,
    rng: &mut impl Rng,
) -> Isometry3<f64> {
    let [d0, d1] = cfg.distance_mm;
    let [e0, e1] = cfg.elevation_deg;
    let distance = rng.random_range(d0..=d1) / MM_PER_M;
    let elevation = rng.random_range(e0..=e1).to_radians();
    let azimuth = rng.random::<f64>() * TAU;
    let eye = centre
        + distance
            * Vector3::new(
                elevation.cos() * azimuth.cos(),
                elevation.cos() * azimuth.sin(),
                elevation.sin(),
            );
    let aim = centre + Vector3::from_fn(|_, _| rng.random_range(-AIM_JITTER_M..=AIM_JITTER_M));
    let roll = rng.random_range(-MAX_ROLL_RAD..=MAX_ROLL_RAD);
    camera_looking_at(eye, aim, roll)
}

/// What every image of a run shares.
struct RenderContext<'a> {
    cfg: &'a ModelRenderConfig,
    camera: &'a DatasetCamera,
    intrinsics: Intrinsics,
    models: &'a [RenderModel],
    scenes: &'a [ModelScene],
    backgrounds: &'a [Vec<u8>],
}

impl RenderContext<'_> {
    /// Renders image `image` (scene `image / images_per_scene`) and writes it with its masks.
    fn write_image(&self, root: &Path, image: usize) -> Result<ImageAnnotations> {
        let per_scene = self.cfg.images_per_scene;
        let (scene_id, im_id) = (image / per_scene, image % per_scene);
        let scene = &self.scenes[scene_id];
        let mut rng = stream_rng(self.cfg.seed, STREAM_MODEL_VIEW, image as u64);
        let (cam_from_world, redraws) =
            self.view_with_every_object_inside(scene, &mut rng, image)?;
        let light = sample_light(&mut rng);
        let drawables: Vec<Drawable<'_>> = scene
            .objects
            .iter()
            .map(|&(model, world_from_obj)| self.drawable(model, cam_from_world * world_from_obj))
            .collect();
        let (w, h) = (self.camera.width, self.camera.height);
        let mut frame =
            render_drawables(&drawables, &self.intrinsics, w as usize, h as usize, &light);
        let background = self.backgrounds.get(scene.background).map(Vec::as_slice);
        paint_background(
            &mut frame,
            background,
            (&scene.style, &scene.table),
            &cam_from_world,
            &self.intrinsics,
            &light,
        );

        let dir = root.join(format!("{scene_id:06}"));
        write_rgb8_png(&dir.join(format!("rgb/{im_id:06}.png")), &frame.color, w, h)?;
        let depth = depth_png_from_m(&frame.depth_m, MM_PER_M / BOP_DEPTH_SCALE);
        write_depth(&dir.join(format!("depth/{im_id:06}.png")), w, h, &depth)?;
        let mut poses = Vec::with_capacity(drawables.len());
        let mut infos = Vec::with_capacity(drawables.len());
        for (gt_id, drawable) in drawables.iter().enumerate() {
            let alone = render_drawables(
                std::slice::from_ref(drawable),
                &self.intrinsics,
                w as usize,
                h as usize,
                &light,
            );
            let full: Vec<bool> = alone.label.iter().map(|&l| l != 0).collect();
            // A scene holds each object once, so the label map's id is this instance.
            let visible: Vec<bool> = frame.label.iter().map(|&l| l == drawable.label).collect();
            let name = format!("{im_id:06}_{gt_id:06}.png");
            write_mask(&dir.join("mask").join(&name), w, h, &full)?;
            write_mask(&dir.join("mask_visib").join(&name), w, h, &visible)?;
            infos.push(gt_info(&full, &visible, &depth, w, h));
            poses.push(GtPose {
                obj_id: u32::from(drawable.label),
                r: drawable
                    .cam_from_obj
                    .rotation
                    .to_rotation_matrix()
                    .into_inner(),
                t_mm: drawable.cam_from_obj.translation.vector * MM_PER_M,
            });
        }
        Ok(ImageAnnotations {
            poses,
            infos,
            redraws,
        })
    }

    fn drawable(&self, model: usize, cam_from_obj: Isometry3<f64>) -> Drawable<'_> {
        let m = &self.models[model];
        Drawable {
            // `load_models` admits ids 1..=255 only.
            label: m.obj_id as u8,
            mesh: &m.mesh,
            paint: Paint::PerVertex(&m.colours),
            // A scanned model need not be closed, so both sides are drawn.
            cull_back_faces: false,
            cam_from_obj,
        }
    }

    /// Draws views until every object's origin projects inside the image, in front of the
    /// camera; returns the view and how many were drawn again.
    fn view_with_every_object_inside(
        &self,
        scene: &ModelScene,
        rng: &mut ChaCha8Rng,
        image: usize,
    ) -> Result<(Isometry3<f64>, usize)> {
        let (w, h) = (f64::from(self.camera.width), f64::from(self.camera.height));
        for attempt in 0..MAX_VIEW_ATTEMPTS {
            let view = sample_view(self.cfg, &scene.table.centre, rng);
            let inside = scene.objects.iter().all(|(_, world_from_obj)| {
                // A point, not a vector: the view's translation applies.
                let p = view * Point3::from(world_from_obj.translation.vector);
                if p.z <= 0.0 {
                    return false;
                }
                let [u, v] = self.intrinsics.project(&p);
                (0.0..w).contains(&u) && (0.0..h).contains(&v)
            });
            if inside {
                return Ok((view, attempt));
            }
        }
        Err(SynthError::Config {
            reason: format!(
                "image {image}: no view out of {MAX_VIEW_ATTEMPTS} showed every object's origin in the image; \
                 widen the distance range or place fewer objects per scene"
            ),
        })
    }
}

/// Each scene's `scene_gt.json`, `scene_camera.json` and `scene_gt_info.json`, after all its
/// images; returns the instances and the redrawn views.
fn write_annotations(
    cfg: &ModelRenderConfig,
    camera: &DatasetCamera,
    root: &Path,
    annotations: Vec<ImageAnnotations>,
) -> Result<(usize, usize)> {
    let scene_camera = SceneCamera {
        k: intrinsics_of(camera).matrix(),
        depth_scale: BOP_DEPTH_SCALE,
    };
    let (mut instances, mut redraws) = (0, 0);
    let mut scenes: BTreeMap<usize, Vec<(u32, ImageAnnotations)>> = BTreeMap::new();
    for (image, annotation) in annotations.into_iter().enumerate() {
        instances += annotation.poses.len();
        redraws += annotation.redraws;
        let im_id = (image % cfg.images_per_scene) as u32;
        scenes
            .entry(image / cfg.images_per_scene)
            .or_default()
            .push((im_id, annotation));
    }
    for (scene, images) in scenes {
        let (mut gt, mut info, mut cameras) = (BTreeMap::new(), BTreeMap::new(), BTreeMap::new());
        for (im_id, image) in images {
            gt.insert(im_id, image.poses);
            info.insert(im_id, image.infos);
            cameras.insert(im_id, scene_camera.clone());
        }
        let dir = root.join(format!("{scene:06}"));
        write_scene_gt(&dir.join("scene_gt.json"), &gt)?;
        write_scene_camera(&dir.join("scene_camera.json"), &cameras)?;
        write_scene_gt_info(&dir.join("scene_gt_info.json"), &info)?;
    }
    Ok((instances, redraws))
}

impl std::fmt::Display for ModelRenderSummary {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "wrote {} at {}x{}: {} scenes, {} images, {} instances of {} objects ({} views drawn again)",
            self.split_dir.display(),
            self.width,
            self.height,
            self.scenes,
            self.images,
            self.instances,
            self.objects,
            self.redrawn_views
        )
    }
}
