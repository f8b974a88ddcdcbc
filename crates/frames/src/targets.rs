//! Per-pixel training targets (PoseCNN, Xiang et al. RSS 2018, §3.1 of the facts) in compact form.
//!
//! The network has 3·22 vertex and 4·22 quaternion channels, but a pixel only ever carries a
//! target in the channels of its own ground-truth class; every other channel has target 0 and
//! weight 0. This module therefore stores one value set per pixel plus the label: the dense
//! target of channel `3·c + j` at pixel p is `vertex[j][p]` where `label[p] == c` and 0 elsewhere,
//! and its weight is `vertex_weight[p]` there and 0 elsewhere (likewise `4·c + j` for the
//! quaternion). A loss that gathers the GT class channel sees exactly the original targets.

use nalgebra::Isometry3;

use crate::error::{Error, Result};
use crate::meta::{FrameMeta, wxyz_from_rotation};
use crate::objects::ClassId;

/// Vertex-target weight on an object's pixels (`VERTEX_W_INSIDE`, PoseCNN config.py).
pub const VERTEX_WEIGHT_INSIDE: f32 = 10.0;

/// Added to the centre distance before normalising the direction (PoseCNN minibatch.py).
pub const DIRECTION_EPSILON: f64 = 1e-10;

/// One annotated object.
#[derive(Clone, Debug, PartialEq)]
pub struct ObjectTarget {
    /// The object class.
    pub class_id: ClassId,
    /// `cam_from_obj`, metres.
    pub cam_from_obj: Isometry3<f64>,
    /// Its rotation as w, x, y, z with w ≥ 0.
    pub wxyz: [f32; 4],
    /// Projected model origin (u, v) in pixels, from the meta.
    pub center_px: [f64; 2],
    /// Number of pixels carrying this object: its instance's pixels where the frame has an
    /// instance map, else its class's pixels in the label image.
    pub pixels: usize,
    /// `[x1, y1, x2, y2]` in pixels: the smallest box holding those pixels (inclusive corners);
    /// `None` when the object has none. The ground-truth RoI of PoseCNN's training.
    pub bbox_px: Option<[f32; 4]>,
}

/// The targets of one frame, compact per pixel (see the module docs for the dense equivalence).
#[derive(Clone, Debug, PartialEq)]
pub struct TrainingTargets {
    /// Width in pixels.
    pub width: usize,
    /// Height in pixels.
    pub height: usize,
    /// Class id per pixel, H·W row-major.
    pub label: Vec<u8>,
    /// Planar `[3, H, W]`: n_x, n_y (unit vector from the pixel to the object centre) and ln z of
    /// the object's origin; 0 where the weight is 0.
    pub vertex: Vec<f32>,
    /// `[H, W]`: [`VERTEX_WEIGHT_INSIDE`] on pixels of objects listed in `cls_indexes`, 0 elsewhere.
    pub vertex_weight: Vec<f32>,
    /// Planar `[4, H, W]`: w, x, y, z (w ≥ 0) of the pixel's object rotation; 0 where the weight is 0.
    pub quaternion: Vec<f32>,
    /// The annotated objects, in `cls_indexes` order.
    pub objects: Vec<ObjectTarget>,
}

impl TrainingTargets {
    /// Number of pixels.
    pub fn num_pixels(&self) -> usize {
        self.width * self.height
    }

    /// The dense vertex target and weight of network channel `3·class + j` at pixel `p`, as the
    /// original per-class layout defines it.
    pub fn dense_vertex(&self, class: usize, j: usize, p: usize) -> (f32, f32) {
        if usize::from(self.label[p]) == class && j < 3 {
            (
                self.vertex[j * self.num_pixels() + p],
                self.vertex_weight[p],
            )
        } else {
            (0.0, 0.0)
        }
    }
}

/// Centre u, centre v, ln z and w, x, y, z shared by all pixels of one object.
type PixelTarget = (f64, f64, f32, [f32; 4]);

/// Builds the targets from a label image, the frame's meta and, where the dataset has one, the
/// instance map ([`Frame::instance`](crate::Frame::instance)).
///
/// With an instance map each pixel takes the target of the instance it shows, so several
/// instances of one class (BOP's IC-BIN, T-LESS) each get their own centre, depth and rotation.
/// Without one a pixel takes its class's first entry in `cls_indexes`, as in YCB-Video, where a
/// class appears once per frame. Pixels of no annotated instance, and objects whose depth is not
/// positive, get weight 0 (their label is kept).
pub fn build_targets(
    meta: &FrameMeta,
    label: &[u8],
    instance: Option<&[u8]>,
    width: usize,
    height: usize,
) -> Result<TrainingTargets> {
    let n_px = width * height;
    if label.len() != n_px || instance.is_some_and(|m| m.len() != n_px) {
        return Err(Error::Config {
            reason: format!(
                "label has {} pixels and the instance map {}, expected {width}x{height}",
                label.len(),
                instance.map_or(0, <[u8]>::len)
            ),
        });
    }
    // Per class id: (centre u, centre v, ln z, quaternion) of the object that owns its pixels.
    let mut per_class: [Option<PixelTarget>; 256] = [None; 256];
    // Per instance map value (1 + the object's index in `cls_indexes`).
    let mut per_instance: Vec<Option<PixelTarget>> = vec![None; meta.num_objects() + 1];
    // Which `objects` entry an instance map value counts pixels for.
    let mut object_of_instance: Vec<Option<usize>> = vec![None; meta.num_objects() + 1];
    let mut objects = Vec::with_capacity(meta.num_objects());
    for (k, class_id) in meta.cls_indexes.iter().enumerate() {
        let (Some(iso), Some(c)) = (meta.cam_from_obj(k), meta.center.get(k)) else {
            continue;
        };
        let q = wxyz_from_rotation(&iso.rotation);
        let wxyz = q.map(|v| v as f32);
        let z = meta.poses[k][(2, 3)];
        let target = (c[0], c[1], z.ln() as f32, wxyz);
        object_of_instance[k + 1] = Some(objects.len());
        if z > 0.0 {
            per_instance[k + 1] = Some(target);
        }
        let slot = &mut per_class[class_id.index()];
        if slot.is_none() && z > 0.0 {
            *slot = Some(target);
        } else if z <= 0.0 {
            log::warn!(
                "object {k} (class {}) has depth {z} m; its pixels get no vertex weight",
                class_id.0
            );
        }
        objects.push(ObjectTarget {
            class_id: *class_id,
            cam_from_obj: iso,
            wxyz,
            center_px: *c,
            pixels: 0,
            bbox_px: None,
        });
    }

    let mut vertex = vec![0f32; 3 * n_px];
    let mut vertex_weight = vec![0f32; n_px];
    let mut quaternion = vec![0f32; 4 * n_px];
    let mut counts = [0usize; 256];
    let mut instance_counts = vec![0usize; meta.num_objects() + 1];
    // Per class id and per instance map value: the pixels' box (min u, min v, max u, max v).
    let mut class_boxes: Vec<Option<[usize; 4]>> = vec![None; 256];
    let mut instance_boxes: Vec<Option<[usize; 4]>> = vec![None; meta.num_objects() + 1];
    let grow = |b: &mut Option<[usize; 4]>, u: usize, v: usize| {
        *b = Some(match *b {
            None => [u, v, u, v],
            Some([x1, y1, x2, y2]) => [x1.min(u), y1.min(v), x2.max(u), y2.max(v)],
        });
    };
    let (vx, rest) = vertex.split_at_mut(n_px);
    let (vy, vz) = rest.split_at_mut(n_px);
    for v in 0..height {
        let row = v * width;
        for u in 0..width {
            let p = row + u;
            let class = usize::from(label[p]);
            counts[class] += 1;
            if class == 0 {
                continue;
            }
            grow(&mut class_boxes[class], u, v);
            let target = match instance {
                Some(map) => {
                    let k = usize::from(map[p]);
                    if let Some(n) = instance_counts.get_mut(k) {
                        *n += 1;
                    }
                    if let Some(b) = instance_boxes.get_mut(k) {
                        grow(b, u, v);
                    }
                    // An instance of another class than the label says gets no weight.
                    let same_class = k >= 1 && meta.cls_indexes[k - 1].index() == class;
                    if same_class { per_instance[k] } else { None }
                }
                None => per_class[class],
            };
            let Some((cu, cv, ln_z, q)) = target else {
                continue;
            };
            let dx = cu - u as f64;
            let dy = cv - v as f64;
            let norm = (dx * dx + dy * dy).sqrt() + DIRECTION_EPSILON;
            vx[p] = (dx / norm) as f32;
            vy[p] = (dy / norm) as f32;
            vz[p] = ln_z;
            vertex_weight[p] = VERTEX_WEIGHT_INSIDE;
            for (j, value) in q.iter().enumerate() {
                quaternion[j * n_px + p] = *value;
            }
        }
    }
    let as_f32 = |b: Option<[usize; 4]>| b.map(|b| b.map(|c| c as f32));
    match instance {
        Some(_) => {
            for (k, n) in instance_counts.iter().enumerate() {
                if let Some(&Some(o)) = object_of_instance.get(k) {
                    objects[o].pixels = *n;
                    objects[o].bbox_px = as_f32(instance_boxes[k]);
                }
            }
        }
        None => {
            for object in &mut objects {
                object.pixels = counts[object.class_id.index()];
                object.bbox_px = as_f32(class_boxes[object.class_id.index()]);
            }
        }
    }
    Ok(TrainingTargets {
        width,
        height,
        label: label.to_vec(),
        vertex,
        vertex_weight,
        quaternion,
        objects,
    })
}

impl crate::frame::Frame {
    /// The training targets of this frame.
    pub fn targets(&self) -> Result<TrainingTargets> {
        build_targets(
            &self.meta,
            &self.label,
            self.instance.as_deref(),
            self.width as usize,
            self.height as usize,
        )
    }
}
