//! Dense quaternion diagnostics: how the raw quaternion norm relates to the per-pixel angular error and to object boundaries.
//!
//! ConvPoseCNN (Capellen, Schwarz and Behnke, VISAPP 2020, "Final Results") observes that the norm
//! ‖q̃‖ of a pixel's quaternion before normalisation is lower where its error is higher, near
//! boundaries between objects. This module measures both claims over a test set: the Spearman rank
//! correlation between norm and error, and the mean norm in a band along the label boundaries
//! against the mean norm inside the objects.

use crate::error::{Error, Result};
use serde::{Deserialize, Serialize};

/// Half-width of the boundary band, in pixels, in the Chebyshev (chessboard) metric.
///
/// The paper names no width ("regions that are close to boundaries between objects"); 3 px is
/// this project's choice. At a downsampled resolution the band covers more of each object.
pub const DENSE_BOUNDARY_RADIUS_PX: usize = 3;

/// 1-based ranks of `values`, ties sharing the mean of the ranks they span (the "fractional" ranking
/// Spearman's coefficient uses).
///
/// Values are ordered by `f64::total_cmp`, so NaN sorts above +∞ and −0.0 below +0.0.
/// An empty slice gives an empty vector.
pub fn average_ranks(values: &[f64]) -> Vec<f64> {
    let mut ranks = vec![0.0; values.len()];
    for_each_rank(values.len(), |i| values[i], |i, r| ranks[i] = r);
    ranks
}

/// Spearman's rank correlation of the pairs (`x[i]`, `y[i]`): Pearson's correlation of their
/// [`average_ranks`], in [−1, 1].
///
/// `None` when the slices differ in length, hold fewer than two pairs, hold a NaN, or when either
/// side is constant (all its ranks tie, so the correlation is undefined).
pub fn spearman(x: &[f64], y: &[f64]) -> Option<f64> {
    if x.len() != y.len() || x.iter().chain(y).any(|v| v.is_nan()) {
        return None;
    }
    spearman_by(x.len(), |i| x[i], |i| y[i])
}

/// Spearman's coefficient of `n` pairs given by accessors; the inputs hold no NaN.
///
/// The ranks of y are streamed group by group instead of stored, so the cost is one rank vector and
/// one index permutation on top of the data.
fn spearman_by(n: usize, x: impl Fn(usize) -> f64, y: impl Fn(usize) -> f64) -> Option<f64> {
    if n < 2 {
        return None;
    }
    let mut rank_x = vec![0.0; n];
    for_each_rank(n, x, |i, r| rank_x[i] = r);
    // Average ranks always sum to n(n+1)/2, so both means are (n+1)/2, exactly in f64 for any
    // realistic n; a variance is then exactly 0 if and only if every rank ties.
    let mean = (n as f64 + 1.0) / 2.0;
    let var_x: f64 = rank_x.iter().map(|r| (r - mean) * (r - mean)).sum();
    let (mut var_y, mut cov) = (0.0, 0.0);
    for_each_rank(n, y, |i, r| {
        var_y += (r - mean) * (r - mean);
        cov += (rank_x[i] - mean) * (r - mean);
    });
    if var_x == 0.0 || var_y == 0.0 {
        return None;
    }
    Some((cov / (var_x * var_y).sqrt()).clamp(-1.0, 1.0))
}

/// Calls `emit(i, rank)` for every index in `0..n`, with the 1-based average rank of `key(i)`.
fn for_each_rank(n: usize, key: impl Fn(usize) -> f64, mut emit: impl FnMut(usize, f64)) {
    let mut order: Vec<usize> = (0..n).collect();
    order.sort_unstable_by(|&a, &b| key(a).total_cmp(&key(b)));
    let mut start = 0;
    while start < n {
        let value = key(order[start]);
        let mut end = start + 1;
        while end < n && key(order[end]).total_cmp(&value).is_eq() {
            end += 1;
        }
        // Sorted positions start..end hold ranks start+1 ..= end; their mean is (start+1+end)/2.
        let rank = (start + 1 + end) as f64 / 2.0;
        for &i in &order[start..end] {
            emit(i, rank);
        }
        start = end;
    }
}

/// Which pixels of a `width`×`height` label map (row-major) lie within `radius_px` of a boundary.
///
/// Pixel p is a boundary pixel when its neighbourhood — the pixels at Chebyshev distance at most
/// `radius_px`, the (2r+1)×(2r+1) square centred on p — holds a pixel with a different label, or
/// reaches outside the image. Any change of label counts: object to background and object to
/// another object alike. With radius 0 no pixel is a boundary pixel.
///
/// # Errors
/// [`Error::LabelMapSize`] when `labels` does not hold `width·height` values.
pub fn boundary_mask(
    labels: &[u8],
    width: usize,
    height: usize,
    radius_px: usize,
) -> Result<Vec<bool>> {
    check_label_map(labels, width, height)?;
    if radius_px == 0 {
        return Ok(vec![false; labels.len()]);
    }
    // A square window holds a different label exactly when its minimum and maximum differ (the
    // centre lies in it), and the min and max of a square separate into rows, then columns.
    let mut row_min = vec![0u8; labels.len()];
    let mut row_max = vec![0u8; labels.len()];
    let mut clipped = vec![false; labels.len()];
    for v in 0..height {
        let row = &labels[v * width..(v + 1) * width];
        for u in 0..width {
            let lo = u.saturating_sub(radius_px);
            let hi = u + radius_px;
            let window = &row[lo..=hi.min(width - 1)];
            let p = v * width + u;
            row_min[p] = window.iter().copied().min().unwrap_or(row[u]);
            row_max[p] = window.iter().copied().max().unwrap_or(row[u]);
            clipped[p] = u < radius_px || hi >= width;
        }
    }
    let mut mask = vec![false; labels.len()];
    for v in 0..height {
        let lo = v.saturating_sub(radius_px);
        let hi = v + radius_px;
        let outside_rows = v < radius_px || hi >= height;
        for u in 0..width {
            let p = v * width + u;
            let (mut min, mut max) = (row_min[p], row_max[p]);
            for w in lo..=hi.min(height - 1) {
                min = min.min(row_min[w * width + u]);
                max = max.max(row_max[w * width + u]);
            }
            mask[p] = outside_rows || clipped[p] || min != max;
        }
    }
    Ok(mask)
}

fn check_label_map(labels: &[u8], width: usize, height: usize) -> Result<()> {
    if width.checked_mul(height) != Some(labels.len()) {
        return Err(Error::LabelMapSize {
            len: labels.len(),
            width,
            height,
        });
    }
    Ok(())
}

/// The Euclidean norm of a (w, x, y, z) quaternion, computed in double precision.
pub fn quaternion_norm(wxyz: [f32; 4]) -> f64 {
    wxyz.iter()
        .map(|&v| f64::from(v) * f64::from(v))
        .sum::<f64>()
        .sqrt()
}

/// The angle in degrees between the rotations of two quaternions of any nonzero norm (w, x, y, z),
/// on the rotation group: 2·acos(|q̂₁·q̂₂|) after normalising both, so q and −q are the same rotation.
///
/// It is evaluated as 4·atan2(‖q̂₁ − s·q̂₂‖, ‖q̂₁ + s·q̂₂‖) with s the sign of q̂₁·q̂₂, which equals
/// the acos form but stays accurate near 0° and gives exactly 0 for identical inputs.
/// `None` when either quaternion has a zero, NaN or infinite norm.
pub fn quaternion_angle_deg(a_wxyz: [f32; 4], b_wxyz: [f32; 4]) -> Option<f64> {
    let unit = |q: [f32; 4]| {
        let n = quaternion_norm(q);
        (n.is_finite() && n > 0.0).then(|| q.map(|v| f64::from(v) / n))
    };
    let (a, b) = (unit(a_wxyz)?, unit(b_wxyz)?);
    let dot: f64 = a.iter().zip(&b).map(|(p, q)| p * q).sum();
    let sign = if dot < 0.0 { -1.0 } else { 1.0 };
    let (mut diff, mut sum) = (0.0_f64, 0.0_f64);
    for (p, q) in a.iter().zip(&b) {
        diff += (p - sign * q).powi(2);
        sum += (p + sign * q).powi(2);
    }
    Some((4.0 * diff.sqrt().atan2(sum.sqrt())).to_degrees())
}

/// One ground-truth object pixel of a frame, as [`DenseQuaternionStats::add_frame`] takes it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DensePixel {
    /// Linear raster index v·width + u into the frame's label map.
    pub pixel: usize,
    /// The raw predicted quaternion (w, x, y, z) of the pixel's ground-truth class, before any
    /// normalisation.
    pub predicted_wxyz: [f32; 4],
    /// The ground-truth rotation of the pixel's object (w, x, y, z), of any nonzero norm.
    pub gt_wxyz: [f32; 4],
}

/// Norms and angular errors of dense quaternions, pooled over the frames of a test set.
///
/// Holds 8 bytes per pixel whose error is defined until [`Self::summary`], which needs about 16
/// bytes more per such pixel while it ranks them.
///
/// It serialises (serde) so that the processes of a distributed evaluation can send their
/// accumulators to one that merges them.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DenseQuaternionStats {
    /// (raw norm, angular error in degrees) of every pixel whose error is defined.
    pairs: Vec<[f32; 2]>,
    pixels: usize,
    boundary_sum: f64,
    boundary_pixels: usize,
    interior_sum: f64,
    interior_pixels: usize,
    frames: usize,
    boundary_radius_px: usize,
}

impl DenseQuaternionStats {
    /// No frames yet; the boundary band is `boundary_radius_px` wide (see [`boundary_mask`]; the
    /// report uses [`DENSE_BOUNDARY_RADIUS_PX`]).
    pub fn new(boundary_radius_px: usize) -> Self {
        Self {
            pairs: Vec::new(),
            pixels: 0,
            boundary_sum: 0.0,
            boundary_pixels: 0,
            interior_sum: 0.0,
            interior_pixels: 0,
            frames: 0,
            boundary_radius_px,
        }
    }

    /// Adds one frame: its ground-truth label map (`width`×`height`, row-major), which defines the
    /// boundaries, and the ground-truth object pixels to measure.
    ///
    /// A pixel whose raw norm is NaN or infinite counts in `pixels` only. A pixel whose norm is
    /// finite counts towards the boundary or interior mean; it also enters the correlation when its
    /// angular error is defined (nonzero norm and a usable ground-truth quaternion).
    ///
    /// # Errors
    /// [`Error::LabelMapSize`] when `labels` does not hold `width·height` values, and
    /// [`Error::NotAnObjectPixel`] when a pixel lies outside the map or on background (label 0);
    /// nothing is added then.
    pub fn add_frame(
        &mut self,
        labels: &[u8],
        width: usize,
        height: usize,
        pixels: &[DensePixel],
    ) -> Result<()> {
        check_label_map(labels, width, height)?;
        if let Some(bad) = pixels
            .iter()
            .find(|p| labels.get(p.pixel).is_none_or(|&l| l == 0))
        {
            return Err(Error::NotAnObjectPixel {
                pixel: bad.pixel,
                len: labels.len(),
            });
        }
        let boundary = boundary_mask(labels, width, height, self.boundary_radius_px)?;
        for p in pixels {
            self.pixels += 1;
            let norm = quaternion_norm(p.predicted_wxyz);
            if !norm.is_finite() {
                continue;
            }
            if boundary[p.pixel] {
                self.boundary_sum += norm;
                self.boundary_pixels += 1;
            } else {
                self.interior_sum += norm;
                self.interior_pixels += 1;
            }
            if let Some(error_deg) = quaternion_angle_deg(p.predicted_wxyz, p.gt_wxyz) {
                self.pairs.push([norm as f32, error_deg as f32]);
            }
        }
        self.frames += 1;
        Ok(())
    }

    /// Adds another accumulator's frames, e.g. from a parallel worker; the boundary width stays
    /// this one's.
    pub fn merge(&mut self, other: &Self) {
        self.pairs.extend_from_slice(&other.pairs);
        self.pixels += other.pixels;
        self.boundary_sum += other.boundary_sum;
        self.boundary_pixels += other.boundary_pixels;
        self.interior_sum += other.interior_sum;
        self.interior_pixels += other.interior_pixels;
        self.frames += other.frames;
    }

    /// Frames added so far.
    pub fn frames(&self) -> usize {
        self.frames
    }

    /// The pooled figures; empty sets and undefined correlations are `None`.
    ///
    /// `per_class` is empty: this accumulator pools whatever pixels it is given. A caller that
    /// keeps one accumulator per class fills it with [`ClassDenseSummary::new`].
    pub fn summary(&self) -> DenseSummary {
        let pairs = &self.pairs;
        let mean = |sum: f64, n: usize| (n > 0).then(|| sum / n as f64);
        DenseSummary {
            pixels: self.pixels,
            norm_error_spearman: spearman_by(
                pairs.len(),
                |i| f64::from(pairs[i][0]),
                |i| f64::from(pairs[i][1]),
            ),
            spearman_pixels: pairs.len(),
            norm_boundary: mean(self.boundary_sum, self.boundary_pixels),
            boundary_pixels: self.boundary_pixels,
            norm_interior: mean(self.interior_sum, self.interior_pixels),
            interior_pixels: self.interior_pixels,
            boundary_radius_px: self.boundary_radius_px,
            per_class: Vec::new(),
        }
    }
}

/// The dense quaternion diagnostics of a test set, pooled over its ground-truth object pixels:
/// `report.json`'s `dense` (see `docs/results.md`).
///
/// ConvPoseCNN's "Final Results" observe that the raw norm is lower where the error is higher, near
/// boundaries between objects; these figures measure both, and `per_class` separates the effect
/// within an object from the differences between classes that the pooled correlation mixes in.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DenseSummary {
    /// Ground-truth object pixels measured, over all frames.
    pub pixels: usize,
    /// Spearman's rank correlation (average ranks for ties) between a pixel's raw norm and its
    /// angular error in degrees, 2·acos(|q̂·g|), to its object's ground-truth rotation; negative when
    /// the norm is lower where the error is higher. `None` with fewer than two pixels or when either
    /// side is constant (for example the oracle, whose norms are all 1 and errors all 0).
    pub norm_error_spearman: Option<f64>,
    /// Pixels behind the correlation: those with a finite, nonzero norm and a usable ground truth.
    pub spearman_pixels: usize,
    /// Mean raw norm of the boundary pixels; `None` when there are none.
    pub norm_boundary: Option<f64>,
    /// Pixels within `boundary_radius_px` of a boundary (finite norms only).
    pub boundary_pixels: usize,
    /// Mean raw norm of the other pixels; `None` when there are none.
    pub norm_interior: Option<f64>,
    /// The other pixels (finite norms only).
    pub interior_pixels: usize,
    /// The boundary band's half-width in pixels (Chebyshev metric, see [`boundary_mask`]): a pixel
    /// is a boundary pixel when the square of this half-width around it holds another label
    /// (background or another object) or leaves the image.
    pub boundary_radius_px: usize,
    /// The same figures within each class present, by class id; empty from
    /// [`DenseQuaternionStats::summary`].
    pub per_class: Vec<ClassDenseSummary>,
}

/// The dense diagnostics of one class's pixels: one entry of [`DenseSummary::per_class`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ClassDenseSummary {
    /// The class id (1..=21 for YCB-Video).
    pub class_id: u8,
    /// The class name from the caller's class table (YCB-Video's `classes.txt`).
    pub name: String,
    /// Ground-truth pixels of this class measured.
    pub pixels: usize,
    /// Spearman's correlation of raw norm and angular error over this class's pixels, or `None`.
    pub norm_error_spearman: Option<f64>,
    /// Mean raw norm of this class's boundary pixels, or `None` when there are none.
    pub norm_boundary: Option<f64>,
    /// Mean raw norm of this class's other pixels, or `None` when there are none.
    pub norm_interior: Option<f64>,
}

impl ClassDenseSummary {
    /// The entry of class `class_id`, named `name`, from the summary of an accumulator that was
    /// given only that class's pixels.
    pub fn new(class_id: u8, name: impl Into<String>, summary: &DenseSummary) -> Self {
        Self {
            class_id,
            name: name.into(),
            pixels: summary.pixels,
            norm_error_spearman: summary.norm_error_spearman,
            norm_boundary: summary.norm_boundary,
            norm_interior: summary.norm_interior,
        }
    }
}
