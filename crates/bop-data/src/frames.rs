//! `BopFrames`: a BOP dataset as a [`FrameSource`], so that training, evaluation and inference
//! run on it as on YCB-Video.
//!
//! This is the one place where BOP's millimetres become the pipeline's metres (lengths ÷ 1000),
//! and where BOP's object ids become the network's dense classes ([`ObjectSet`]):
//!
//! - the object set comes from `models_info.json` (`models_eval/`'s, which the BOP evaluation
//!   uses, else `models/`'s), in ascending `obj_id` order, named `obj_OBJID`; extents are
//!   2·max|coordinate| per axis of the bounding box `min_*` + `size_*` (YCB-Video's `extents.txt`
//!   convention); an object with a discrete or continuous symmetry is evaluated with ADD-S;
//! - a frame's label map and instance map come from `mask_visib/IMID_GTID.png`: pixel p shows
//!   instance k when k's visible mask covers it. bop_toolkit's visible masks may overlap (a pixel
//!   counts as visible where the object's surface lies within δ = 15 mm of the measured depth, so
//!   two touching objects can both claim it); an overlapping pixel goes to the instance whose
//!   origin is nearest the camera, and a pixel shows one instance only. Its poses are `cam_R_m2c` and `cam_t_m2c` ÷ 1000; its depth is the
//!   depth PNG × `depth_scale` ÷ 1000 (zeros when the image has no depth file);
//! - the point models are `models_eval/`'s meshes' vertices (uniformly resampled, the points the
//!   BOP errors use), else `models/`'s, ÷ 1000.
//!
//! YCB-V's BOP models are re-centred relative to the original YCB-Video models, so the two
//! formats' models and poses describe different object frames and are never mixed: each source
//! reads its own.

use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};

use frames::{
    Frame, FrameId, FrameMeta, FrameOptions, FrameSource, ObjectInfo, ObjectModel, ObjectSet,
    SplitName,
};
use nalgebra::{Matrix3x4, Point3};

use crate::dataset::{BopDataset, BopScene};
use crate::error::{Error, Result};
use crate::models_info::ModelInfo;
use crate::scene::{GtPose, SceneCamera};

/// Millimetres per metre: the one conversion from BOP's units to the pipeline's.
pub const MM_PER_M: f64 = 1000.0;

/// One scene's annotations, read once and shared by its frames.
#[derive(Debug)]
struct SceneAnnotations {
    gt: BTreeMap<u32, Vec<GtPose>>,
    camera: BTreeMap<u32, SceneCamera>,
}

/// A BOP dataset read as frames in metres with a dense object set.
#[derive(Debug)]
pub struct BopFrames {
    dataset: BopDataset,
    objects: ObjectSet,
    scenes: Mutex<HashMap<(SplitName, u32), Arc<SceneAnnotations>>>,
}

impl BopFrames {
    /// Opens a BOP dataset: reads its `models_info.json` into the object set. Nothing else is
    /// read until a split or frame is asked for.
    pub fn open(root: impl Into<PathBuf>) -> Result<Self> {
        let dataset = BopDataset::open(root)?;
        let candidates = [
            dataset.models_eval_info_path(),
            dataset.models_dir().join("models_info.json"),
        ];
        let Some(info_path) = candidates.iter().find(|p| p.is_file()) else {
            return Err(Error::Layout {
                path: dataset.root().to_path_buf(),
                reason: "has no models_eval/models_info.json nor models/models_info.json"
                    .to_string(),
            });
        };
        let infos = crate::read_models_info(info_path)?;
        let objects = object_set(&infos, info_path)?;
        Ok(Self {
            dataset,
            objects,
            scenes: Mutex::new(HashMap::new()),
        })
    }

    /// The dataset's paths.
    pub fn dataset(&self) -> &BopDataset {
        &self.dataset
    }

    /// The scene's annotations, read on first use.
    fn scene(&self, split: SplitName, scene_id: u32) -> Result<(BopScene, Arc<SceneAnnotations>)> {
        let scene = self.dataset.scene(split.as_str(), scene_id);
        let key = (split, scene_id);
        if let Some(found) = self.lock().get(&key) {
            return Ok((scene, Arc::clone(found)));
        }
        let annotations = Arc::new(SceneAnnotations {
            gt: crate::read_scene_gt(&scene.scene_gt_path())?,
            camera: crate::read_scene_camera(&scene.scene_camera_path())?,
        });
        self.lock().insert(key, Arc::clone(&annotations));
        Ok((scene, annotations))
    }

    fn lock(&self) -> std::sync::MutexGuard<'_, HashMap<(SplitName, u32), Arc<SceneAnnotations>>> {
        // The map only caches parsed files; a panic elsewhere cannot leave it half-updated.
        self.scenes
            .lock()
            .unwrap_or_else(std::sync::PoisonError::into_inner)
    }

    /// Every image of a split with ground truth, scene by scene in id order.
    pub fn split_frames(&self, split: &str) -> Result<Vec<FrameId>> {
        let name = SplitName::new(split)?;
        let mut ids = Vec::new();
        for scene_id in self.dataset.scene_ids(split)? {
            let (_, annotations) = self.scene(name, scene_id)?;
            ids.extend(annotations.gt.keys().map(|&image| FrameId::Bop {
                split: name,
                scene: scene_id,
                image,
            }));
        }
        if ids.is_empty() {
            return Err(Error::Layout {
                path: self.dataset.root().join(split),
                reason: "has no scene folder with annotated images".to_string(),
            });
        }
        Ok(ids)
    }

    /// The images of a BOP19 targets file, in the file's order without repeats.
    pub fn target_frames(&self, split: &str, targets: &Path) -> Result<Vec<FrameId>> {
        let name = SplitName::new(split)?;
        let mut seen = std::collections::BTreeSet::new();
        let mut ids = Vec::new();
        for t in crate::read_targets(targets)? {
            if seen.insert((t.scene_id, t.im_id)) {
                ids.push(FrameId::Bop {
                    split: name,
                    scene: t.scene_id,
                    image: t.im_id,
                });
            }
        }
        Ok(ids)
    }

    /// Loads one image: colour, depth, the label and instance maps from `mask_visib`, and the
    /// annotations in metres.
    pub fn load(&self, id: &FrameId) -> Result<Frame> {
        let FrameId::Bop {
            split,
            scene: scene_id,
            image,
        } = *id
        else {
            return Err(Error::Layout {
                path: self.dataset.root().to_path_buf(),
                reason: format!("frame {id} is not a BOP image (SPLIT/SCENE/IMAGE)"),
            });
        };
        let (scene, annotations) = self.scene(split, scene_id)?;
        let missing = |path: PathBuf, what: &str| Error::JsonField {
            path,
            at: format!("image {image}"),
            reason: format!("no {what} for this image"),
        };
        let gts = annotations
            .gt
            .get(&image)
            .ok_or_else(|| missing(scene.scene_gt_path(), "ground truth"))?;
        let camera = annotations
            .camera
            .get(&image)
            .ok_or_else(|| missing(scene.scene_camera_path(), "camera"))?;
        if gts.len() > usize::from(u8::MAX) {
            return Err(Error::JsonField {
                path: scene.scene_gt_path(),
                at: format!("image {image}"),
                reason: format!("{} instances; at most 255 per image are read", gts.len()),
            });
        }
        let mut classes = Vec::with_capacity(gts.len());
        for (k, gt) in gts.iter().enumerate() {
            let class = self
                .objects
                .class_of(gt.obj_id)
                .ok_or_else(|| Error::JsonField {
                    path: scene.scene_gt_path(),
                    at: format!("image {image}, annotation {k}, key `obj_id`"),
                    reason: format!(
                        "object {} is not in the dataset's models_info.json",
                        gt.obj_id
                    ),
                })?;
            classes.push(class);
        }

        let rgb_path = rgb_path(&scene, image);
        let (color, _) = frames::files::read_color_png(&rgb_path)?;
        let (width, height) = color.dimensions();
        let size_check = |path: &Path, w: u32, h: u32| -> Result<()> {
            if (w, h) == (width, height) {
                return Ok(());
            }
            Err(Error::Image {
                source: frames::Error::ImageSize {
                    path: path.to_path_buf(),
                    found_width: w,
                    found_height: h,
                    expected_width: width,
                    expected_height: height,
                },
            })
        };

        let area = width as usize * height as usize;
        let mut label = vec![0u8; area];
        let mut instance = vec![0u8; area];
        // The depth of the origin of the instance a pixel was given to.
        let mut owner_z = vec![f64::INFINITY; area];
        for (k, class) in classes.iter().enumerate() {
            let path = scene.mask_visib_path(image, k);
            if !path.exists() {
                return Err(missing_masks(&path, self.dataset.root(), split));
            }
            let (w, h, mask) = crate::read_mask(&path)?;
            size_check(&path, w, h)?;
            let z = gts[k].t_mm.z;
            for (p, _) in mask.iter().enumerate().filter(|(_, m)| **m) {
                if z < owner_z[p] {
                    owner_z[p] = z;
                    label[p] = class.0;
                    // k ≤ 254, checked above.
                    instance[p] = k as u8 + 1;
                }
            }
        }

        let depth_path = scene.depth_path(image);
        let depth_m = if frames::files::optional_file_is_present(&depth_path)? {
            let depth = crate::read_depth_mm(&depth_path, camera.depth_scale)?;
            size_check(&depth_path, depth.width, depth.height)?;
            depth
                .mm
                .iter()
                .map(|mm| (f64::from(*mm) / MM_PER_M) as f32)
                .collect()
        } else {
            vec![0.0; area]
        };

        let k = camera.k;
        let poses: Vec<Matrix3x4<f64>> = gts
            .iter()
            .map(|gt| {
                let mut pose = Matrix3x4::zeros();
                pose.fixed_view_mut::<3, 3>(0, 0).copy_from(&gt.r);
                pose.fixed_view_mut::<3, 1>(0, 3)
                    .copy_from(&(gt.t_mm / MM_PER_M));
                pose
            })
            .collect();
        let center = gts
            .iter()
            .map(|gt| {
                let p = k * gt.t_mm;
                [p.x / p.z, p.y / p.z]
            })
            .collect();
        let meta = FrameMeta {
            cls_indexes: classes,
            poses,
            center,
            intrinsic_matrix: k,
        };
        Ok(Frame {
            id: *id,
            width,
            height,
            color,
            alpha: None,
            depth_m,
            label,
            instance: Some(instance),
            meta,
            boxes: Vec::new(),
        })
    }

    /// The point models in class order, in metres.
    pub fn point_models(&self) -> Result<Vec<ObjectModel>> {
        self.objects
            .classes()
            .map(|class| {
                let object = self.objects.get(class).ok_or_else(|| Error::Layout {
                    path: self.dataset.root().to_path_buf(),
                    reason: format!("class {} has no object", class.0),
                })?;
                let eval = self.dataset.model_eval_path(object.dataset_id);
                let path = if eval.is_file() {
                    eval
                } else {
                    self.dataset.model_path(object.dataset_id)
                };
                let mesh = crate::read_ply(&path)?;
                let points: Vec<Point3<f32>> = mesh
                    .vertices_mm
                    .iter()
                    .map(|v| Point3::from(v.map(|c| (c / MM_PER_M) as f32)))
                    .collect();
                let mut max_abs = [0f32; 3];
                for p in &points {
                    for (axis, m) in max_abs.iter_mut().enumerate() {
                        *m = m.max(p[axis].abs());
                    }
                }
                Ok(ObjectModel {
                    class_id: class,
                    name: object.name.clone(),
                    points,
                    extents_m: max_abs.map(|m| 2.0 * m),
                })
            })
            .collect()
    }
}

/// A visible mask that is not there: BOP's masks are often not shipped (real photographs without
/// depth), and `convposecnn bop-masks` renders them from the models.
fn missing_masks(path: &Path, root: &Path, split: SplitName) -> Error {
    Error::Layout {
        path: path.to_path_buf(),
        reason: format!(
            "is missing: the labels of a BOP image come from its mask_visib/ files; render them \
             from the models and poses with `convposecnn bop-masks --dataset {} --split {}`",
            root.display(),
            split.as_str()
        ),
    }
}

/// `rgb/IMID.png`, else `rgb/IMID.jpg` (several BOP training splits ship JPEGs).
fn rgb_path(scene: &BopScene, image: u32) -> PathBuf {
    let png = scene.rgb_path(image);
    if png.is_file() {
        return png;
    }
    let jpg = png.with_extension("jpg");
    if jpg.is_file() { jpg } else { png }
}

/// The object set of a `models_info.json`, in ascending id order.
fn object_set(infos: &BTreeMap<u32, ModelInfo>, path: &Path) -> Result<ObjectSet> {
    let objects = infos
        .iter()
        .map(|(&id, info)| ObjectInfo {
            dataset_id: id,
            name: format!("obj_{id:06}"),
            extents_m: std::array::from_fn(|a| {
                let low = info.min_mm[a];
                let high = low + info.size_mm[a];
                2.0 * low.abs().max(high.abs()) / MM_PER_M
            }),
            diameter_m: Some(info.diameter_mm / MM_PER_M),
            symmetric: !info.symmetries_discrete.is_empty()
                || !info.symmetries_continuous.is_empty(),
        })
        .collect();
    ObjectSet::new(objects, &path.display().to_string()).map_err(Error::from)
}

/// A BOP error as the readers' shared error: an image error is passed on as it is.
fn shared(e: Error) -> frames::Error {
    match e {
        Error::Image { source } => source,
        other => frames::Error::Reader(Box::new(other)),
    }
}

impl FrameSource for BopFrames {
    fn root(&self) -> &Path {
        self.dataset.root()
    }

    fn objects(&self) -> &ObjectSet {
        &self.objects
    }

    fn image_set(&self, name: &str) -> frames::Result<Vec<FrameId>> {
        self.split_frames(name).map_err(shared)
    }

    fn evaluation_frames(
        &self,
        split: &str,
        targets: Option<&Path>,
    ) -> frames::Result<Vec<FrameId>> {
        match self.bop_targets(split, targets) {
            Some(path) => self.target_frames(split, &path),
            None => self.split_frames(split),
        }
        .map_err(shared)
    }

    /// BOP's renders (`train_pbr`) are photographs of whole scenes, not objects on alpha, so
    /// none is composited: a BOP dataset has no frames of this kind.
    fn synthetic_frames(&self) -> frames::Result<Vec<FrameId>> {
        Ok(Vec::new())
    }

    fn frame_with(&self, id: &FrameId, _options: &FrameOptions) -> frames::Result<Frame> {
        self.load(id).map_err(shared)
    }

    fn models(&self) -> frames::Result<Vec<ObjectModel>> {
        self.point_models().map_err(shared)
    }

    /// `targets`, else the dataset's `test_targets_bop19.json` when `split` is `test` and the
    /// file is there.
    fn bop_targets(&self, split: &str, targets: Option<&Path>) -> Option<PathBuf> {
        if let Some(path) = targets {
            return Some(path.to_path_buf());
        }
        let default = self.dataset.targets_bop19_path();
        (split == "test" && default.is_file()).then_some(default)
    }
}

/// Whether `root` has the BOP layout's marks: a `models_info.json` under `models/` or
/// `models_eval/`. What was looked for is in [`BOP_LAYOUT_MARKS`].
pub fn looks_like_bop(root: &Path) -> bool {
    root.join("models_eval/models_info.json").is_file()
        || root.join("models/models_info.json").is_file()
}

/// What [`looks_like_bop`] looks for, for error messages.
pub const BOP_LAYOUT_MARKS: &str = "models/models_info.json or models_eval/models_info.json";
