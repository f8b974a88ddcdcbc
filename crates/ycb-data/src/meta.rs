//! `MetaFile`, the content of a frame's `-meta.mat`, kept in full f64 precision: the annotations
//! every format has ([`FrameMeta`]) and the fields only YCB-Video stores.

use frames::FrameMeta;
use nalgebra::Matrix3x4;

/// The model-space coordinates of each pixel (`vertmap`, H×W×3 float32 in the file).
#[derive(Clone, Debug, PartialEq)]
pub struct Vertmap {
    /// Width in pixels.
    pub width: usize,
    /// Height in pixels.
    pub height: usize,
    /// Row-major per pixel, `x, y, z` in metres: `data[(v * width + u) * 3 + axis]`; length `height * width * 3`.
    pub data: Vec<f32>,
}

impl Vertmap {
    /// The model-space point seen at pixel (u, v), or `None` outside the map.
    pub fn at(&self, u: usize, v: usize) -> Option<[f32; 3]> {
        if u >= self.width || v >= self.height {
            return None;
        }
        let i = (v * self.width + u) * 3;
        self.data.get(i..i + 3).map(|s| [s[0], s[1], s[2]])
    }
}

/// The annotations of one frame, as stored in its `-meta.mat`.
#[derive(Clone, Debug, PartialEq)]
pub struct MetaFile {
    /// What a [`Frame`](frames::Frame) carries: the file's `cls_indexes` (N×1, MATLAB double
    /// stored as uint8; classes 1..=21), `poses` (3×4×N, `cam_from_obj` as `[R | t]` in metres),
    /// `center` (N×2, the (u, v) projection of each model origin) and `intrinsic_matrix` (3×3).
    pub frame: FrameMeta,
    /// Depth PNG units per metre (10000 for the real frames, 1000 for the synthetic ones).
    pub factor_depth: f64,
    /// The camera pose of this frame in the video (3×4); `None` when the file has no such field.
    pub rotation_translation_matrix: Option<Matrix3x4<f64>>,
    /// Model coordinates per pixel, when present and requested.
    pub vertmap: Option<Vertmap>,
}
