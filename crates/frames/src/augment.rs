//! Colour augmentation and background compositing of training images (PoseCNN `utils/blob.py`).

use std::path::{Path, PathBuf};

use image::RgbImage;
use rand::Rng;
use rand_distr::{Distribution, Normal};

use crate::error::{Error, Result};
use crate::files::decode_image;

/// Augmentation knobs, in OpenCV's 8-bit HLS units (H in [0, 180), L and S in [0, 255]).
#[derive(Clone, Debug, PartialEq)]
pub struct AugmentConfig {
    /// Largest hue shift, ± (PoseCNN: 0.5·0.02·180 = 1.8).
    pub hue_shift_max: f32,
    /// Largest lightness shift, ± (PoseCNN: 0.5·0.2·256 = 12.8).
    pub lightness_shift_max: f32,
    /// Largest saturation shift, ± (PoseCNN: 12.8).
    pub saturation_shift_max: f32,
    /// Probability of Gaussian noise; motion blur otherwise (PoseCNN: 0.9).
    pub noise_probability: f64,
    /// Largest noise variance in 8-bit units², drawn uniformly from 0 up to it (PoseCNN: 0.3·256 = 76.8).
    pub max_noise_variance: f32,
    /// Motion-blur kernel lengths drawn from (PoseCNN: 3, 5, 7, 9, 11, 15).
    pub blur_sizes: Vec<usize>,
}

impl AugmentConfig {
    /// The values of PoseCNN's TensorFlow training (`blob.py`).
    pub fn posecnn() -> Self {
        Self {
            hue_shift_max: 1.8,
            lightness_shift_max: 12.8,
            saturation_shift_max: 12.8,
            noise_probability: 0.9,
            max_noise_variance: 76.8,
            blur_sizes: vec![3, 5, 7, 9, 11, 15],
        }
    }
}

/// Applies HLS jitter, then Gaussian noise or motion blur.
pub fn augment(image: &mut RgbImage, rng: &mut impl Rng, config: &AugmentConfig) {
    hls_jitter(image, rng, config);
    if rng.random_bool(config.noise_probability.clamp(0.0, 1.0)) {
        gaussian_noise(image, rng, config.max_noise_variance);
    } else if !config.blur_sizes.is_empty() {
        let size = config.blur_sizes[rng.random_range(0..config.blur_sizes.len())];
        let horizontal = rng.random_bool(0.5);
        motion_blur(image, size, horizontal);
    }
}

/// Shifts hue (wrapping), lightness and saturation (clipped) by one uniform draw each.
pub fn hls_jitter(image: &mut RgbImage, rng: &mut impl Rng, config: &AugmentConfig) {
    let draw = |rng: &mut dyn rand::RngCore, max: f32| {
        if max > 0.0 {
            rng.random_range(-max..=max)
        } else {
            0.0
        }
    };
    let dh = draw(rng, config.hue_shift_max);
    let dl = draw(rng, config.lightness_shift_max);
    let ds = draw(rng, config.saturation_shift_max);
    for px in image.pixels_mut() {
        let [h, l, s] = hls_from_rgb(px.0);
        let h = (h + dh).rem_euclid(180.0);
        let l = (l + dl).clamp(0.0, 255.0);
        let s = (s + ds).clamp(0.0, 255.0);
        px.0 = rgb_from_hls([h, l, s]);
    }
}

/// OpenCV 8-bit HLS of an RGB pixel: H in [0, 180), L and S in [0, 255].
pub fn hls_from_rgb(rgb: [u8; 3]) -> [f32; 3] {
    let [r, g, b] = rgb.map(|c| f32::from(c) / 255.0);
    let max = r.max(g).max(b);
    let min = r.min(g).min(b);
    let l = (max + min) / 2.0;
    let d = max - min;
    if d <= 0.0 {
        return [0.0, l * 255.0, 0.0];
    }
    let s = if l < 0.5 {
        d / (max + min)
    } else {
        d / (2.0 - max - min)
    };
    let h_deg = if max == r {
        60.0 * (g - b) / d
    } else if max == g {
        120.0 + 60.0 * (b - r) / d
    } else {
        240.0 + 60.0 * (r - g) / d
    };
    [h_deg.rem_euclid(360.0) / 2.0, l * 255.0, s * 255.0]
}

/// The RGB pixel of OpenCV 8-bit HLS values (rounded and clipped).
pub fn rgb_from_hls(hls: [f32; 3]) -> [u8; 3] {
    let h = hls[0] * 2.0 / 60.0;
    let l = hls[1] / 255.0;
    let s = hls[2] / 255.0;
    let c = (1.0 - (2.0 * l - 1.0).abs()) * s;
    let x = c * (1.0 - (h.rem_euclid(2.0) - 1.0).abs());
    let m = l - c / 2.0;
    let (r, g, b) = match h as u32 {
        0 => (c, x, 0.0),
        1 => (x, c, 0.0),
        2 => (0.0, c, x),
        3 => (0.0, x, c),
        4 => (x, 0.0, c),
        _ => (c, 0.0, x),
    };
    [r, g, b].map(|v| ((v + m) * 255.0).round().clamp(0.0, 255.0) as u8)
}

/// Adds one zero-mean Gaussian noise field to all three channels; the variance is drawn from
/// U(0, max_variance).
pub fn gaussian_noise(image: &mut RgbImage, rng: &mut impl Rng, max_variance: f32) {
    let variance = rng.random_range(0.0..=max_variance.max(0.0));
    let Ok(normal) = Normal::new(0.0f32, variance.sqrt()) else {
        return;
    };
    for px in image.pixels_mut() {
        let n = normal.sample(rng);
        px.0 =
            px.0.map(|c| (f32::from(c) + n).round().clamp(0.0, 255.0) as u8);
    }
}

/// Normalised line-kernel blur of `size` pixels along rows (horizontal) or columns; edges are clamped.
pub fn motion_blur(image: &mut RgbImage, size: usize, horizontal: bool) {
    if size < 2 {
        return;
    }
    let (w, h) = (image.width() as usize, image.height() as usize);
    let src = image.as_raw().clone();
    let dst: &mut [u8] = image;
    let half = (size / 2) as isize;
    let (len, lines, step, line_step) = if horizontal {
        (w, h, 3, w * 3)
    } else {
        (h, w, w * 3, 3)
    };
    for line in 0..lines {
        let base = line * line_step;
        for i in 0..len {
            let mut sum = [0u32; 3];
            for k in 0..size as isize {
                let j = (i as isize + k - half).clamp(0, len as isize - 1) as usize;
                let o = base + j * step;
                for c in 0..3 {
                    sum[c] += u32::from(src[o + c]);
                }
            }
            let o = base + i * step;
            for c in 0..3 {
                dst[o + c] = ((sum[c] + size as u32 / 2) / size as u32) as u8;
            }
        }
    }
}

/// Where synthetic frames get their backgrounds from.
#[derive(Clone, Debug, PartialEq)]
pub enum BackgroundSource {
    /// Random images from a folder (the paper used SUN2012 and ObjectNet3D), resized bilinearly.
    Images(Vec<PathBuf>),
    /// Random textures of every [`ProceduralKind`], drawn on the fly.
    Procedural,
}

impl BackgroundSource {
    /// The JPG and PNG files of a folder, sorted by name; an error when the folder has none.
    pub fn from_folder(dir: &Path) -> Result<BackgroundSource> {
        let entries = std::fs::read_dir(dir).map_err(|e| Error::io(dir, e))?;
        let mut files = Vec::new();
        for entry in entries {
            let path = entry.map_err(|e| Error::io(dir, e))?.path();
            let ext = path
                .extension()
                .and_then(|e| e.to_str())
                .map(str::to_ascii_lowercase);
            if matches!(ext.as_deref(), Some("jpg" | "jpeg" | "png")) {
                files.push(path);
            }
        }
        files.sort();
        if files.is_empty() {
            return Err(Error::io(
                dir,
                std::io::Error::new(
                    std::io::ErrorKind::NotFound,
                    "no .jpg, .jpeg or .png background images",
                ),
            ));
        }
        Ok(BackgroundSource::Images(files))
    }

    /// A random background of the given size.
    pub fn draw(&self, width: u32, height: u32, rng: &mut impl Rng) -> Result<RgbImage> {
        match self {
            BackgroundSource::Images(files) => {
                let path = &files[rng.random_range(0..files.len())];
                let img = decode_image(path)?.to_rgb8();
                Ok(image::imageops::resize(
                    &img,
                    width,
                    height,
                    image::imageops::FilterType::Triangle,
                ))
            }
            BackgroundSource::Procedural => Ok(procedural_background(width, height, rng)),
        }
    }
}

/// The kinds of procedural background, drawn with equal probability. The paper composites synthetic
/// frames onto SUN2012 and ObjectNet3D photographs ("Training"); without `--backgrounds` these varied
/// textures stand in, so that the network does not learn that "background" means "one flat colour".
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ProceduralKind {
    /// A linear gradient between two colours with 3 to 8 solid rectangles on top (clutter).
    GradientAndRectangles,
    /// Smooth value noise of two to four octaves between two colours (stone, wood, fabric).
    ValueNoise,
    /// Sinusoidal stripes at a random angle and period (wallpaper, blinds).
    Stripes,
    /// Rotated checkerboard tiles of a random size (floors, tablecloths).
    Checkerboard,
}

impl ProceduralKind {
    /// Every kind, in draw order.
    pub const ALL: [ProceduralKind; 4] = [
        ProceduralKind::GradientAndRectangles,
        ProceduralKind::ValueNoise,
        ProceduralKind::Stripes,
        ProceduralKind::Checkerboard,
    ];
}

/// A random procedural background of a random [`ProceduralKind`].
pub fn procedural_background(width: u32, height: u32, rng: &mut impl Rng) -> RgbImage {
    let kind = ProceduralKind::ALL[rng.random_range(0..ProceduralKind::ALL.len())];
    procedural_background_of(kind, width, height, rng)
}

/// A random background of the given kind; every colour, angle and scale is drawn from `rng`.
pub fn procedural_background_of(
    kind: ProceduralKind,
    width: u32,
    height: u32,
    rng: &mut impl Rng,
) -> RgbImage {
    let a: [f32; 3] = std::array::from_fn(|_| rng.random_range(0.0..255.0));
    let b: [f32; 3] = std::array::from_fn(|_| rng.random_range(0.0..255.0));
    let mix = |t: f32| {
        image::Rgb(std::array::from_fn(|c| {
            (a[c] + (b[c] - a[c]) * t.clamp(0.0, 1.0)) as u8
        }))
    };
    let angle: f32 = rng.random_range(0.0..std::f32::consts::TAU);
    let (dx, dy) = (angle.cos(), angle.sin());
    match kind {
        ProceduralKind::GradientAndRectangles => {
            let span = (width as f32 * dx.abs() + height as f32 * dy.abs()).max(1.0);
            let offset = if dx < 0.0 { -dx * width as f32 } else { 0.0 }
                + if dy < 0.0 { -dy * height as f32 } else { 0.0 };
            let mut img = RgbImage::from_fn(width, height, |u, v| {
                mix((u as f32 * dx + v as f32 * dy + offset) / span)
            });
            let rectangles = rng.random_range(3..=8);
            for _ in 0..rectangles {
                let colour = image::Rgb(std::array::from_fn(|_| rng.random_range(0..=255u8)));
                let x0 = rng.random_range(0..width.max(1));
                let y0 = rng.random_range(0..height.max(1));
                let x1 = (x0 + rng.random_range(1..=width.max(1) / 2 + 1)).min(width);
                let y1 = (y0 + rng.random_range(1..=height.max(1) / 2 + 1)).min(height);
                for v in y0..y1 {
                    for u in x0..x1 {
                        img.put_pixel(u, v, colour);
                    }
                }
            }
            img
        }
        ProceduralKind::ValueNoise => {
            let octaves = rng.random_range(2..=4);
            let base_cell = rng.random_range(8.0..48.0_f32);
            let layers: Vec<(f32, Vec<f32>, usize)> = (0..octaves)
                .map(|o| {
                    let cell = (base_cell / (1 << o) as f32).max(2.0);
                    let cols = (width as f32 / cell).ceil() as usize + 2;
                    let rows = (height as f32 / cell).ceil() as usize + 2;
                    let grid = (0..cols * rows).map(|_| rng.random::<f32>()).collect();
                    (cell, grid, cols)
                })
                .collect();
            let total: f32 = (0..octaves).map(|o| 0.5_f32.powi(o)).sum();
            RgbImage::from_fn(width, height, |u, v| {
                let mut t = 0.0;
                for (o, (cell, grid, cols)) in layers.iter().enumerate() {
                    let (x, y) = (u as f32 / cell, v as f32 / cell);
                    let (i, j) = (x as usize, y as usize);
                    let (fx, fy) = (smooth(x.fract()), smooth(y.fract()));
                    let g = |i: usize, j: usize| grid[j * cols + i];
                    let top = g(i, j) + (g(i + 1, j) - g(i, j)) * fx;
                    let bottom = g(i, j + 1) + (g(i + 1, j + 1) - g(i, j + 1)) * fx;
                    t += (top + (bottom - top) * fy) * 0.5_f32.powi(o as i32);
                }
                // The octaves' sum clusters around 0.5; stretching it spans the two colours.
                mix(0.5 + 2.5 * (t / total - 0.5))
            })
        }
        ProceduralKind::Stripes => {
            let period = rng.random_range(4.0..40.0_f32);
            let phase = rng.random_range(0.0..std::f32::consts::TAU);
            RgbImage::from_fn(width, height, |u, v| {
                let s = (u as f32 * dx + v as f32 * dy) * std::f32::consts::TAU / period + phase;
                mix(0.5 + 0.5 * s.sin())
            })
        }
        ProceduralKind::Checkerboard => {
            let tile = rng.random_range(4.0..32.0_f32);
            RgbImage::from_fn(width, height, |u, v| {
                let (x, y) = (u as f32, v as f32);
                let (s, t) = ((x * dx + y * dy) / tile, (y * dx - x * dy) / tile);
                let odd = (s.floor() as i64 + t.floor() as i64).rem_euclid(2) == 1;
                mix(if odd { 1.0 } else { 0.0 })
            })
        }
    }
}

/// The smoothstep 3t² − 2t³, which hides the value-noise grid's cells.
fn smooth(t: f32) -> f32 {
    t * t * (3.0 - 2.0 * t)
}

/// Replaces the pixels whose mask is true by the background's; sizes must match.
pub fn composite(
    image: &mut RgbImage,
    background_mask: &[bool],
    background: &RgbImage,
) -> Result<()> {
    if image.dimensions() != background.dimensions() || background_mask.len() != image.len() / 3 {
        return Err(Error::Config {
            reason: format!(
                "compositing a {:?} image with a {:?} background and a mask of {} pixels",
                image.dimensions(),
                background.dimensions(),
                background_mask.len()
            ),
        });
    }
    for ((px, bg), is_background) in image
        .pixels_mut()
        .zip(background.pixels())
        .zip(background_mask)
    {
        if *is_background {
            *px = *bg;
        }
    }
    Ok(())
}
