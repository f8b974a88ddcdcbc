//! Pinhole camera intrinsics and their scaling to a resized image.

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
    fn scaling_there_and_back_keeps_the_camera_and_its_projections() {
        let k = Intrinsics {
            fx: 600.0,
            fy: 610.0,
            cx: 321.5,
            cy: 239.25,
        };
        let half = k.scaled((640, 480), (320, 240));
        let back = half.scaled((320, 240), (640, 480));
        for (a, b) in [
            (k.fx, back.fx),
            (k.fy, back.fy),
            (k.cx, back.cx),
            (k.cy, back.cy),
        ] {
            assert!((a - b).abs() < 1e-12, "{a} vs {b}");
        }
        let m = k.matrix();
        assert_eq!(
            [m[(0, 0)], m[(1, 1)], m[(0, 2)], m[(1, 2)]],
            [600.0, 610.0, 321.5, 239.25]
        );
        let p = Point3::new(-0.1, 0.2, 1.5);
        let [u, v] = half.project(&p);
        assert!((half.back_project(u, v, p.z) - p).norm() < 1e-12);
    }
}
