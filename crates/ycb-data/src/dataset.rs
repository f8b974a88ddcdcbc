//! `Dataset`: a YCB-Video root folder, its image sets, point models and lazily loaded frames.

use std::path::{Path, PathBuf};

use frames::files::{
    optional_file_is_present, read_color_png, read_depth_png, read_label_png, read_text_limited,
};
use frames::{
    BoxAnnotation, ClassId, Frame, FrameId, FrameMeta, FrameOptions, FrameSource, ObjectModel,
    ObjectSet,
};
use nalgebra::Point3;

use crate::classes::{CLASS_NAMES, NUM_CLASSES, class_from_name, object_class, object_classes};
use crate::error::{Error, Result};
use crate::mat::{ReadOptions, read_meta_with};
use crate::meta::MetaFile;

/// The longest image set read: YCB-Video's largest, `trainval.txt`, has about 115,000 lines of
/// 12 bytes (1.4 MB), so 64 MiB is reached only by the wrong file.
pub const MAX_IMAGE_SET_BYTES: u64 = 64 << 20;

/// The longest `classes.txt` read: 21 names of under 30 bytes.
pub const MAX_CLASSES_BYTES: u64 = 1 << 20;

/// The longest `points.xyz` read: YCB-Video's models have 2,620 points (about 80 KB); 64 MiB
/// holds two million points, for denser models from elsewhere.
pub const MAX_POINTS_BYTES: u64 = 64 << 20;

/// The longest `-box.txt` read: one line of about 40 bytes per object in the frame.
pub const MAX_BOX_BYTES: u64 = 1 << 20;

/// The path of a frame's files without the `-color.png`-style suffix: `data/VVVV/FFFFFF`,
/// `data_syn/NNNNNN`, or for a BOP id listed in an image set, `SPLIT/SCENE/IMAGE`.
pub fn frame_stem(root: &Path, id: &FrameId) -> PathBuf {
    match id {
        FrameId::Bop {
            split,
            scene,
            image,
        } => root
            .join(split.as_str())
            .join(format!("{scene:06}"))
            .join(format!("{image:06}")),
        FrameId::Video { video, frame } => root
            .join("data")
            .join(format!("{video:04}"))
            .join(format!("{frame:06}")),
        FrameId::Synthetic { index } => root.join("data_syn").join(format!("{index:06}")),
    }
}

/// The path of one of a frame's files, `suffix` being e.g. `"-color.png"`.
pub fn frame_file(root: &Path, id: &FrameId, suffix: &str) -> PathBuf {
    let mut stem = frame_stem(root, id).into_os_string();
    stem.push(suffix);
    PathBuf::from(stem)
}

/// A YCB-Video root folder (`data/`, `data_syn/`, `models/`, `image_sets/`, `classes.txt`).
#[derive(Clone, Debug)]
pub struct Dataset {
    root: PathBuf,
    objects: ObjectSet,
}

impl Dataset {
    /// Opens a root folder; when it has a `classes.txt` (at the root or in `image_sets/`), its
    /// names must be the 21 YCB-Video classes in order. A `classes.txt` that is there but is not a
    /// regular file (a folder, a FIFO, a link to `/dev/zero`) is an error, not an absent list.
    pub fn open(root: impl Into<PathBuf>) -> Result<Dataset> {
        let root = root.into();
        if !root.is_dir() {
            return Err(Error::io(
                &root,
                std::io::Error::new(std::io::ErrorKind::NotFound, "dataset root is not a folder"),
            ));
        }
        let dataset = Dataset {
            root,
            objects: crate::classes::ycb_video_objects(),
        };
        if let Some(path) = dataset.classes_file()? {
            check_classes(&path)?;
        } else {
            log::debug!(
                "{}: no classes.txt, using the built-in YCB-Video class table",
                dataset.root.display()
            );
        }
        Ok(dataset)
    }

    /// The root folder.
    pub fn root(&self) -> &Path {
        &self.root
    }

    /// `classes.txt` at the root, else under `image_sets/`; `None` when neither is there.
    fn classes_file(&self) -> Result<Option<PathBuf>> {
        let candidates = [
            self.root.join("classes.txt"),
            self.root.join("image_sets/classes.txt"),
        ];
        Ok(first_present(&candidates)?.cloned())
    }

    /// The frames of an image set (`train`, `val`, `trainval`, `keyframe`, …), read from
    /// `image_sets/<name>.txt`, else `data/<name>.txt`; a set listing a frame twice is an error,
    /// and so is a candidate that is there but is not a regular file (it is not skipped).
    pub fn image_set(&self, name: &str) -> Result<Vec<FrameId>> {
        let candidates = [
            self.root.join("image_sets").join(format!("{name}.txt")),
            self.root.join("data").join(format!("{name}.txt")),
        ];
        let Some(path) = first_present(&candidates)? else {
            return Err(Error::io(
                &candidates[0],
                std::io::Error::new(
                    std::io::ErrorKind::NotFound,
                    "image set not found here nor under data/",
                ),
            ));
        };
        let text = read_text_limited(path, MAX_IMAGE_SET_BYTES, "an image set")?;
        // A frame listed twice would be evaluated (or sampled) twice without a word, so it is refused.
        let mut first_line = std::collections::HashMap::new();
        let mut ids = Vec::new();
        for (i, line) in text.lines().enumerate() {
            if line.trim().is_empty() {
                continue;
            }
            let parse_error = |reason: String| Error::Parse {
                path: path.clone(),
                line: i + 1,
                reason,
            };
            let id: FrameId = line
                .parse()
                .map_err(|e: frames::Error| parse_error(e.to_string()))?;
            if let Some(first) = first_line.insert(id, i + 1) {
                return Err(parse_error(format!(
                    "frame {id} is listed twice, on lines {first} and {}",
                    i + 1
                )));
            }
            ids.push(id);
        }
        Ok(ids)
    }

    /// The synthetic frames present in `data_syn/` (those with a `-meta.mat`), in index order;
    /// empty when the folder is absent.
    pub fn synthetic_frames(&self) -> Result<Vec<FrameId>> {
        let dir = self.root.join("data_syn");
        if !dir.is_dir() {
            return Ok(Vec::new());
        }
        let entries = std::fs::read_dir(&dir).map_err(|e| Error::io(&dir, e))?;
        let mut ids = Vec::new();
        for entry in entries {
            let entry = entry.map_err(|e| Error::io(&dir, e))?;
            let name = entry.file_name();
            let Some(index) = name.to_str().and_then(|n| n.strip_suffix("-meta.mat")) else {
                continue;
            };
            if let Ok(index) = index.parse() {
                ids.push(FrameId::Synthetic { index });
            }
        }
        ids.sort();
        Ok(ids)
    }

    /// The point model of one object class.
    pub fn model(&self, class_id: ClassId) -> Result<ObjectModel> {
        let Some(name) = object_class(class_id.0).map(crate::classes::class_name) else {
            return Err(Error::ClassOutOfRange {
                context: "Dataset::model".to_string(),
                value: u32::from(class_id.0),
            });
        };
        let path = self.root.join("models").join(name).join("points.xyz");
        let points = read_points(&path)?;
        let mut max_abs = [0f32; 3];
        for p in &points {
            for (axis, m) in max_abs.iter_mut().enumerate() {
                *m = m.max(p[axis].abs());
            }
        }
        Ok(ObjectModel {
            class_id,
            name: name.to_string(),
            points,
            extents_m: max_abs.map(|m| 2.0 * m),
        })
    }

    /// The 21 point models, in class id order.
    pub fn models(&self) -> Result<Vec<ObjectModel>> {
        object_classes().map(|c| self.model(c)).collect()
    }

    /// Loads a frame with every field, checked.
    pub fn frame(&self, id: &FrameId) -> Result<Frame> {
        self.frame_with(id, &FrameOptions::full())
    }

    /// Loads a frame: colour, depth, label, meta and boxes, checked.
    ///
    /// The three images must have one size. When the depth and label images agree and the colour
    /// image does not, the colour image is the one named; otherwise the depth or label image that
    /// differs from the colour image is.
    pub fn frame_with(&self, id: &FrameId, options: &FrameOptions) -> Result<Frame> {
        let meta_path = frame_file(&self.root, id, "-meta.mat");
        let read = ReadOptions {
            vertmap: options.all_annotations,
        };
        let MetaFile {
            frame: meta,
            factor_depth,
            vertmap,
            ..
        } = read_meta_with(&meta_path, &read)?;

        let color_path = frame_file(&self.root, id, "-color.png");
        let (color, alpha) = read_color_png(&color_path)?;
        let depth_path = frame_file(&self.root, id, "-depth.png");
        let (depth_w, depth_h, depth_raw) = read_depth_png(&depth_path)?;
        let label_path = frame_file(&self.root, id, "-label.png");
        let (label_w, label_h, label) = read_label_png(&label_path)?;

        let (color_w, color_h) = color.dimensions();
        let size_error =
            |path: &Path, (found_width, found_height), (expected_width, expected_height)| {
                Error::Frames(frames::Error::ImageSize {
                    path: path.to_path_buf(),
                    found_width,
                    found_height,
                    expected_width,
                    expected_height,
                })
            };
        let depth_size = (depth_w, depth_h);
        if depth_size == (label_w, label_h) && depth_size != (color_w, color_h) {
            return Err(size_error(&color_path, (color_w, color_h), depth_size));
        }
        let (width, height) = (color_w, color_h);
        let same_size = |path: &Path, w: u32, h: u32| {
            if (w, h) == (width, height) {
                Ok(())
            } else {
                Err(size_error(path, (w, h), (width, height)))
            }
        };
        same_size(&depth_path, depth_w, depth_h)?;
        same_size(&label_path, label_w, label_h)?;

        let scale = (1.0 / factor_depth) as f32;
        let depth_m = depth_raw.iter().map(|d| f32::from(*d) * scale).collect();
        check_label(
            &label_path,
            &label,
            width,
            &meta,
            options.check_label_classes,
        )?;

        // The vertmap is checked against the frame, though no `Frame` carries it.
        if let Some(vm) = &vertmap {
            same_size(&meta_path, vm.width as u32, vm.height as u32)?;
        }

        let box_path = frame_file(&self.root, id, "-box.txt");
        let boxes = if optional_file_is_present(&box_path)? {
            read_boxes(&box_path)?
        } else {
            Vec::new()
        };

        Ok(Frame {
            id: *id,
            width,
            height,
            color,
            alpha,
            depth_m,
            label,
            instance: None,
            meta,
            boxes,
        })
    }
}

/// What [`looks_like_ycb`] looks for, for error messages.
pub const YCB_LAYOUT_MARKS: &str = "data/, data_syn/ or image_sets/";

/// Whether `root` has YCB-Video's layout marks: a `data/`, `data_syn/` or `image_sets/` folder.
pub fn looks_like_ycb(root: &Path) -> bool {
    ["data", "data_syn", "image_sets"]
        .iter()
        .any(|d| root.join(d).is_dir())
}

impl FrameSource for Dataset {
    fn root(&self) -> &Path {
        &self.root
    }

    fn objects(&self) -> &ObjectSet {
        &self.objects
    }

    fn image_set(&self, name: &str) -> frames::Result<Vec<FrameId>> {
        Ok(Dataset::image_set(self, name)?)
    }

    /// YCB-Video evaluates an image set; a targets file is a BOP notion and is refused.
    fn evaluation_frames(
        &self,
        split: &str,
        targets: Option<&Path>,
    ) -> frames::Result<Vec<FrameId>> {
        if let Some(path) = targets {
            return Err(frames::Error::Config {
                reason: format!(
                    "{}: a BOP19 targets file applies to BOP datasets; {} is in the YCB-Video layout",
                    path.display(),
                    self.root.display()
                ),
            });
        }
        Ok(Dataset::image_set(self, split)?)
    }

    fn synthetic_frames(&self) -> frames::Result<Vec<FrameId>> {
        Ok(Dataset::synthetic_frames(self)?)
    }

    fn frame_with(&self, id: &FrameId, options: &FrameOptions) -> frames::Result<Frame> {
        Ok(Dataset::frame_with(self, id, options)?)
    }

    fn models(&self) -> frames::Result<Vec<ObjectModel>> {
        Ok(Dataset::models(self)?)
    }

    fn bop_targets(&self, _split: &str, _targets: Option<&Path>) -> Option<PathBuf> {
        None
    }
}

/// Checks label ids are in 0..=21 and, when asked, that every object class shown is in `cls_indexes`.
fn check_label(
    path: &Path,
    label: &[u8],
    width: u32,
    meta: &FrameMeta,
    check_classes: bool,
) -> Result<()> {
    let mut counts = [0usize; 256];
    for value in label {
        counts[usize::from(*value)] += 1;
    }
    if let Some(bad) = (NUM_CLASSES..256).find(|v| counts[*v] > 0) {
        let first = label
            .iter()
            .position(|v| usize::from(*v) == bad)
            .unwrap_or(0);
        let width = width.max(1) as usize;
        return Err(Error::LabelOutOfRange {
            path: path.to_path_buf(),
            value: bad as u8,
            u: (first % width) as u32,
            v: (first / width) as u32,
        });
    }
    if check_classes {
        for (class, &pixels) in counts.iter().enumerate().take(NUM_CLASSES).skip(1) {
            if pixels > 0 && meta.object_index(ClassId(class as u8)).is_none() {
                return Err(Error::LabelMetaMismatch {
                    path: path.to_path_buf(),
                    class_id: class as u8,
                    pixels,
                    cls_indexes: meta.cls_indexes.iter().map(|c| c.0).collect(),
                });
            }
        }
    }
    Ok(())
}

/// The first of `candidates` that is there, in order; one that is there but is not a regular file
/// is an error rather than skipped.
fn first_present(candidates: &[PathBuf]) -> Result<Option<&PathBuf>> {
    for path in candidates {
        if optional_file_is_present(path)? {
            return Ok(Some(path));
        }
    }
    Ok(None)
}

fn check_classes(path: &Path) -> Result<()> {
    let text = read_text_limited(path, MAX_CLASSES_BYTES, "a class list")?;
    let names: Vec<&str> = text
        .lines()
        .map(str::trim)
        .filter(|l| !l.is_empty())
        .collect();
    for (i, name) in names.iter().enumerate() {
        if CLASS_NAMES.get(i + 1) != Some(name) {
            return Err(Error::Parse {
                path: path.to_path_buf(),
                line: i + 1,
                reason: format!(
                    "class `{name}` where YCB-Video has `{}`",
                    CLASS_NAMES.get(i + 1).unwrap_or(&"nothing")
                ),
            });
        }
    }
    if names.len() != NUM_CLASSES - 1 {
        return Err(Error::Parse {
            path: path.to_path_buf(),
            line: names.len(),
            reason: format!("{} classes, expected {}", names.len(), NUM_CLASSES - 1),
        });
    }
    Ok(())
}

/// Reads `points.xyz`: one `x y z` line per point, in metres; a file without a point is an error.
pub fn read_points(path: &Path) -> Result<Vec<Point3<f32>>> {
    let text = read_text_limited(path, MAX_POINTS_BYTES, "a point model")?;
    let mut points = Vec::new();
    for (i, line) in text.lines().enumerate() {
        if line.trim().is_empty() {
            continue;
        }
        let parse_error = |reason: String| Error::Parse {
            path: path.to_path_buf(),
            line: i + 1,
            reason,
        };
        let values: Vec<f32> = line
            .split_whitespace()
            .map(|t| {
                t.parse::<f32>()
                    .map_err(|e| parse_error(format!("`{t}`: {e}")))
            })
            .collect::<Result<_>>()?;
        let [x, y, z] = values.as_slice() else {
            return Err(parse_error(format!("{} numbers, expected 3", values.len())));
        };
        if !(x.is_finite() && y.is_finite() && z.is_finite()) {
            return Err(parse_error("a coordinate is not finite".to_string()));
        }
        points.push(Point3::new(*x, *y, *z));
    }
    if points.is_empty() {
        return Err(Error::NoPoints {
            path: path.to_path_buf(),
        });
    }
    Ok(points)
}

/// Reads `-box.txt`: one `<class_name> x1 y1 x2 y2` line per object.
pub fn read_boxes(path: &Path) -> Result<Vec<BoxAnnotation>> {
    let text = read_text_limited(path, MAX_BOX_BYTES, "a box file")?;
    let mut boxes = Vec::new();
    for (i, line) in text.lines().enumerate() {
        let fields: Vec<&str> = line.split_whitespace().collect();
        if fields.is_empty() {
            continue;
        }
        let parse_error = |reason: String| Error::Parse {
            path: path.to_path_buf(),
            line: i + 1,
            reason,
        };
        let [name, coords @ ..] = fields.as_slice() else {
            continue;
        };
        let class_id = class_from_name(name)
            .filter(|c| c.0 > 0)
            .ok_or_else(|| parse_error(format!("unknown class `{name}`")))?;
        if coords.len() != 4 {
            return Err(parse_error(format!(
                "{} coordinates, expected 4",
                coords.len()
            )));
        }
        let mut box_px = [0f32; 4];
        for (slot, t) in box_px.iter_mut().zip(coords) {
            *slot = t.parse().map_err(|e| parse_error(format!("`{t}`: {e}")))?;
        }
        boxes.push(BoxAnnotation { class_id, box_px });
    }
    Ok(boxes)
}
