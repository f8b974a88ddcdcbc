//! The checked input of the voting layer: label map, direction and log-depth fields, and the camera.

use crate::error::{Error, Result};

/// Largest supported image width or height; keeps pixel offsets exact in `f32` and indices in `u32`.
pub const MAX_IMAGE_SIDE: usize = 1 << 15;

/// Pinhole intrinsics of the (possibly scaled) image the fields were predicted on.
///
/// PoseCNN reads them from `meta` as `fx = K[0,0]`, `fy = K[1,1]`, `cx = K[0,2]`, `cy = K[1,2]`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CameraIntrinsics {
    /// Focal length along u (columns), pixels.
    pub fx: f32,
    /// Focal length along v (rows), pixels.
    pub fy: f32,
    /// Principal point u, pixels.
    pub cx: f32,
    /// Principal point v, pixels.
    pub cy: f32,
}

impl CameraIntrinsics {
    /// Checks that the focal lengths are finite and positive and the principal point finite.
    pub fn validate(&self) -> Result<()> {
        let ok = self.fx.is_finite()
            && self.fy.is_finite()
            && self.fx > 0.0
            && self.fy > 0.0
            && self.cx.is_finite()
            && self.cy.is_finite();
        if ok {
            Ok(())
        } else {
            Err(Error::InvalidIntrinsics {
                fx: self.fx,
                fy: self.fy,
                cx: self.cx,
                cy: self.cy,
            })
        }
    }
}

/// A label map with the per-class direction and log-depth fields, checked once.
///
/// Construction validates every length and class id, so voting on a `VoteField` cannot fail.
/// The per-class pixel lists are built here, in raster order, as PoseCNN's step 1 does.
#[derive(Debug, Clone)]
pub struct VoteField<'a> {
    width: usize,
    height: usize,
    num_classes: usize,
    vertex: &'a [f32],
    /// `pixels[c]` holds the linear indices `v·W + u` of the pixels labelled `c`, ascending.
    pixels: Vec<Vec<u32>>,
}

impl<'a> VoteField<'a> {
    /// Checks and wraps the network outputs of one image.
    ///
    /// - `labels`: `H·W` class ids in raster order, 0 = background, each below `num_classes`.
    /// - `vertex`: the vertex head in planar CHW layout, `3·num_classes·H·W` values; channel
    ///   `3c` is n_x, `3c+1` is n_y and `3c+2` is ln z (z in metres) for class `c`, so the value of
    ///   channel `k` at pixel `(u, v)` is at `(k·H + v)·W + u`.
    pub fn new(
        width: usize,
        height: usize,
        num_classes: usize,
        labels: &[u8],
        vertex: &'a [f32],
    ) -> Result<Self> {
        if width > MAX_IMAGE_SIDE || height > MAX_IMAGE_SIDE {
            return Err(Error::ImageTooLarge {
                width,
                height,
                max_side: MAX_IMAGE_SIDE,
            });
        }
        if num_classes == 0 || num_classes > 256 {
            return Err(Error::NumClasses { num_classes });
        }
        // Both sides are at most 2^15 and num_classes at most 2^8, so no product overflows.
        let area = width * height;
        if labels.len() != area {
            return Err(Error::LabelLength {
                expected: area,
                actual: labels.len(),
            });
        }
        let expected = 3 * num_classes * area;
        if vertex.len() != expected {
            return Err(Error::VertexLength {
                expected,
                actual: vertex.len(),
            });
        }
        let mut pixels = vec![Vec::new(); num_classes];
        for (pixel, &class_id) in labels.iter().enumerate() {
            let Some(list) = pixels.get_mut(class_id as usize) else {
                return Err(Error::ClassOutOfRange {
                    class_id,
                    pixel,
                    num_classes,
                });
            };
            if class_id != 0 {
                // area ≤ 2^30, so every index fits a u32.
                list.push(pixel as u32);
            }
        }
        Ok(Self {
            width,
            height,
            num_classes,
            vertex,
            pixels,
        })
    }

    /// Image width W in pixels.
    pub fn width(&self) -> usize {
        self.width
    }

    /// Image height H in pixels.
    pub fn height(&self) -> usize {
        self.height
    }

    /// Number of classes, background included.
    pub fn num_classes(&self) -> usize {
        self.num_classes
    }

    /// The linear indices `v·W + u` of the pixels labelled `class_id`, in raster order
    /// (empty for the background and for ids without pixels).
    pub fn class_pixels(&self, class_id: u8) -> &[u32] {
        match self.pixels.get(class_id as usize) {
            Some(list) if class_id != 0 => list,
            _ => &[],
        }
    }

    /// The (n_x, n_y, ln z) prediction of `class_id` at linear pixel index `pixel`.
    ///
    /// Callers pass indices below `W·H` and ids below `num_classes`.
    pub(crate) fn prediction(&self, class_id: usize, pixel: usize) -> [f32; 3] {
        let area = self.width * self.height;
        let base = 3 * class_id * area + pixel;
        [
            self.vertex[base],
            self.vertex[base + area],
            self.vertex[base + 2 * area],
        ]
    }
}
