//! YCB-Video's first camera, the one home of its values, and its scaling to a resized image.

use frames::Intrinsics;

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
    YCB_FIRST_CAMERA.scaled((YCB_WIDTH, YCB_HEIGHT), (width, height))
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Point3;

    #[test]
    fn scaled_intrinsics_keep_pixel_centres_aligned() {
        let full = YCB_FIRST_CAMERA;
        let half = ycb_first_camera(320, 240);
        let p = Point3::new(0.05, -0.03, 0.8);
        let [u, v] = full.project(&p);
        let [uh, vh] = half.project(&p);
        assert!(((u + 0.5) / 2.0 - 0.5 - uh).abs() < 1e-9);
        assert!(((v + 0.5) / 2.0 - 0.5 - vh).abs() < 1e-9);
        let q = half.back_project(uh, vh, p.z);
        assert!((q - p).norm() < 1e-12);
    }
}
