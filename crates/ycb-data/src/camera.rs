//! Pinhole camera intrinsics, YCB-Video's first camera (the one home of its values) and their
//! scaling to a resized image.

use nalgebra::{Matrix3, Point3};

/// Pinhole intrinsics in pixels.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Intrinsics {
    /// Focal length along u.
    pub fx: f64,
    /// Focal length along v.
    pub fy: f64,
    /// Principal point, column.
    pub cx: f64,
    /// Principal point, row.
    pub cy: f64,
}

impl Intrinsics {
    /// Width of the images the YCB-Video cameras were calibrated at.
    pub const YCB_WIDTH: usize = 640;
    /// Height of the images the YCB-Video cameras were calibrated at.
    pub const YCB_HEIGHT: usize = 480;

    /// YCB-Video's first colour camera (videos 0–59 and the synthetic frames) at 640×480
    /// (YCB-Video toolbox, `globals.m`).
    pub const YCB_FIRST_CAMERA: Intrinsics = Intrinsics {
        fx: 1066.778,
        fy: 1067.487,
        cx: 312.9869,
        cy: 241.3109,
    };

    /// The first camera as it sees an image resized to `width`×`height`.
    ///
    /// Pixel centres are kept aligned: a point at column u of the 640-wide image lands at
    /// (u + 0.5)·s − 0.5 with s = width / 640, and likewise for rows.
    pub fn ycb_first_camera(width: usize, height: usize) -> Intrinsics {
        Self::YCB_FIRST_CAMERA.scaled((Self::YCB_WIDTH, Self::YCB_HEIGHT), (width, height))
    }

    /// This camera as it sees its `from` image (width, height) resized to `to`.
    ///
    /// Pixel centres are kept aligned: column u lands at (u + 0.5)·s − 0.5 with s = to.0 / from.0,
    /// and likewise for rows.
    pub fn scaled(&self, from: (usize, usize), to: (usize, usize)) -> Intrinsics {
        let su = to.0 as f64 / from.0 as f64;
        let sv = to.1 as f64 / from.1 as f64;
        Intrinsics {
            fx: self.fx * su,
            fy: self.fy * sv,
            cx: (self.cx + 0.5) * su - 0.5,
            cy: (self.cy + 0.5) * sv - 0.5,
        }
    }

    /// The camera matrix K.
    pub fn matrix(&self) -> Matrix3<f64> {
        Matrix3::new(self.fx, 0.0, self.cx, 0.0, self.fy, self.cy, 0.0, 0.0, 1.0)
    }

    /// The pixel (u, v) where the camera-frame point `p` appears; `p.z` must be positive.
    pub fn project(&self, p: &Point3<f64>) -> [f64; 2] {
        [self.fx * p.x / p.z + self.cx, self.fy * p.y / p.z + self.cy]
    }

    /// The camera-frame point seen at pixel (u, v) at depth `z_m`.
    pub fn back_project(&self, u: f64, v: f64, z_m: f64) -> Point3<f64> {
        Point3::new(
            (u - self.cx) * z_m / self.fx,
            (v - self.cy) * z_m / self.fy,
            z_m,
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn scaled_intrinsics_keep_pixel_centres_aligned() {
        let full = Intrinsics::YCB_FIRST_CAMERA;
        let half = Intrinsics::ycb_first_camera(320, 240);
        let p = Point3::new(0.05, -0.03, 0.8);
        let [u, v] = full.project(&p);
        let [uh, vh] = half.project(&p);
        assert!(((u + 0.5) / 2.0 - 0.5 - uh).abs() < 1e-9);
        assert!(((v + 0.5) / 2.0 - 0.5 - vh).abs() < 1e-9);
        let q = half.back_project(uh, vh, p.z);
        assert!((q - p).norm() < 1e-12);
    }
}
