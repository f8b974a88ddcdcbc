//! Depth images and masks: 16-bit depth PNGs scaled to millimetres as bop_toolkit scales them,
//! and the 8-bit `mask` / `mask_visib` PNGs.
//!
//! Both go through `frames::files`' bounded PNG decoder: the file is read up to its limit and
//! the header's size is checked before any pixel buffer is allocated.

use std::path::Path;

use crate::error::Result;

/// A depth image in millimetres, row-major.
#[derive(Debug, Clone, PartialEq)]
pub struct DepthImage {
    /// Width in pixels.
    pub width: u32,
    /// Height in pixels.
    pub height: u32,
    /// Depth per pixel in millimetres, row by row; 0 where the sensor measured nothing.
    pub mm: Vec<f32>,
}

impl DepthImage {
    /// The depth at column `u`, row `v`, in millimetres; `None` outside the image.
    pub fn at(&self, u: u32, v: u32) -> Option<f32> {
        (u < self.width && v < self.height)
            .then(|| self.mm[v as usize * self.width as usize + u as usize])
    }
}

/// Reads a 16-bit depth PNG and scales it to millimetres exactly as the BOP evaluation does.
///
/// bop_toolkit's `inout.load_depth` converts the 16-bit values to `float32`, and
/// `eval_calc_errors.py` multiplies that array in place by the image's `depth_scale` (a Python
/// float), which NumPy computes in `float32`: the scale is rounded to `f32` first and each
/// product is rounded to `f32`. So the value here is `(d as f32) * (depth_scale as f32)`, not
/// the `f64` product rounded once, which differs in about one pixel value in five for
/// `depth_scale = 0.1` (checked against NumPy 2.4 for every 16-bit value).
pub fn read_depth_mm(path: &Path, depth_scale: f64) -> Result<DepthImage> {
    let (width, height, raw) = frames::files::read_depth_png(path)?;
    let scale = depth_scale as f32;
    let mm = raw.into_iter().map(|d| f32::from(d) * scale).collect();
    Ok(DepthImage { width, height, mm })
}

/// Reads an 8-bit mask PNG (`mask/IMID_GTID.png`, `mask_visib/IMID_GTID.png`): returns
/// `(width, height, pixels)`, a pixel `true` where the mask is not 0 (bop_toolkit's
/// `load_depth(path).astype(bool)`), row by row.
pub fn read_mask(path: &Path) -> Result<(u32, u32, Vec<bool>)> {
    let (width, height, raw) = frames::files::read_label_png(path)?;
    Ok((width, height, raw.into_iter().map(|v| v != 0).collect()))
}
