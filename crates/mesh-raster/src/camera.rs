//! The pinhole camera of an intrinsic matrix K, the one projection both sampling conventions share.

use nalgebra::{Matrix3, Vector3};

/// Focal lengths and principal point of K in pixels: a camera-frame point (x, y, z) projects to
/// the image point (fx·x/z + cx, fy·y/z + cy).
///
/// Where that image point lands on the pixel grid is the [`Sampling`](crate::Sampling)'s business.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Pinhole {
    /// Horizontal focal length, K\[0,0\].
    pub fx: f64,
    /// Vertical focal length, K\[1,1\].
    pub fy: f64,
    /// Horizontal principal point, K\[0,2\].
    pub cx: f64,
    /// Vertical principal point, K\[1,2\].
    pub cy: f64,
}

impl Pinhole {
    /// A camera from its four intrinsics.
    pub fn new(fx: f64, fy: f64, cx: f64, cy: f64) -> Pinhole {
        Pinhole { fx, fy, cx, cy }
    }

    /// The camera of an intrinsic matrix; the skew K\[0,1\] is ignored, as bop_toolkit's
    /// renderers ignore it (they take fx, fy, cx and cy only).
    pub fn from_matrix(k: &Matrix3<f64>) -> Pinhole {
        Pinhole::new(k[(0, 0)], k[(1, 1)], k[(0, 2)], k[(1, 2)])
    }

    /// The image point of a camera-frame point, in single precision: `fx·x/z + cx`, evaluated in
    /// that order in f32 (the synthetic renderer's arithmetic, kept bit for bit).
    pub fn project_f32(&self, p: &Vector3<f32>) -> [f32; 2] {
        [
            (self.fx as f32) * p.x / p.z + self.cx as f32,
            (self.fy as f32) * p.y / p.z + self.cy as f32,
        ]
    }

    /// The image point of a camera-frame point, in double precision.
    pub fn project(&self, p: &Vector3<f64>) -> [f64; 2] {
        [self.fx * p.x / p.z + self.cx, self.fy * p.y / p.z + self.cy]
    }
}
