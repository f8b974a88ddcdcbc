//! The exact single-precision tests of the original layer, and conservative cone intervals per row.

use crate::field::CameraIntrinsics;

/// Cosine between the direction `(u, v)` and the offset `(dx, dy)` from a pixel to a candidate cell,
/// in `f32` exactly as the original layer evaluates it (NaN at the pixel itself).
#[inline]
pub(crate) fn cosine_to_cell(u: f32, v: f32, dx: i32, dy: i32) -> f32 {
    let dx = dx as f32;
    let dy = dy as f32;
    let dot = u * dx + v * dy;
    let direction_norm = (u * u + v * v).sqrt();
    let offset_norm = (dx * dx + dy * dy).sqrt();
    dot / (direction_norm * offset_norm)
}

/// The window half-size in pixels: `factor` times the larger side of the class's unrotated 3D box,
/// centred at depth `depth_m` on the optical axis and projected by its 8 corners (`project_box`).
pub(crate) fn window_half_size_px(
    extent_m: [f32; 3],
    camera: &CameraIntrinsics,
    depth_m: f32,
    factor: f32,
) -> f32 {
    let [half_x, half_y, half_z] = extent_m.map(|e| e * 0.5);
    // The original starts from ±1e8 and folds with fmin/fmax, which skip NaN like f32::min/max.
    let (mut min_x, mut max_x, mut min_y, mut max_y) = (1e8f32, -1e8f32, 1e8f32, -1e8f32);
    for corner_z in [half_z + depth_m, -half_z + depth_m] {
        for corner_x in [half_x, -half_x] {
            for corner_y in [half_y, -half_y] {
                let x = camera.fx * (corner_x / corner_z) + camera.cx;
                let y = camera.fy * (corner_y / corner_z) + camera.cy;
                min_x = min_x.min(x);
                max_x = max_x.max(x);
                min_y = min_y.min(y);
                max_y = max_y.max(y);
            }
        }
    }
    let width = max_x - min_x + 1.0;
    let height = max_y - min_y + 1.0;
    width.max(height) * factor
}

/// The largest offset `k ≥ 0` with `(k as f32) < half_size`, capped at `cap`; `None` when even
/// offset 0 fails (a NaN or non-positive window). Offsets up to `cap` are exact in `f32`.
pub(crate) fn window_reach(half_size: f32, cap: u32) -> Option<i32> {
    // NaN fails this test too.
    if half_size.is_nan() || half_size <= 0.0 {
        return None;
    }
    if half_size > cap as f32 {
        return Some(cap as i32);
    }
    // 0 < half_size ≤ cap ≤ 2^15, so ceil is an exact integer ≥ 1.
    Some(half_size.ceil() as i32 - 1)
}

/// Cosine margin between the cones used for intervals and the threshold.
///
/// The `f32` cosine of a normal direction and an offset below 2^15 is within about 9·2^-24 ≈ 5.4e-7
/// of the true cosine. The row bounds of the cones at `t ± MARGIN` are exact to about 1e-15 in `f64`
/// and to `2^-31·|dy|` in fixed point ([`SLOPE_FRACTION_BITS`]); moving a cell by `ε·|dy|` along its
/// row turns it by at most `ε` radians, so its cosine changes by at most 5e-10. A cell strictly
/// inside the computed inner cone therefore passes the exact test, and one outside the computed
/// outer cone fails it.
const COSINE_MARGIN: f64 = 1e-5;

/// Fractional bits of the fixed-point edge slopes used off the apex row.
const SLOPE_FRACTION_BITS: u32 = 30;

/// Slopes are clamped to ±2^16: beyond that, an edge lies outside every window (reach ≤ 2^15) on
/// every row but the apex row, on the same side, so clipping gives the same cells. Clamped slopes
/// times `|dy| ≤ 2^15` stay below 2^62 in fixed point.
const SLOPE_LIMIT: f64 = 65536.0;

/// Edge components below this make an edge nearly horizontal; such pixels use the exact test.
const MIN_EDGE_SLOPE: f64 = 1e-9;

/// An open cone with half-angle below 90°, as the intersection of two half-planes through its
/// apex, each written as a bound on `dx` per row `dy`: `dx > ratio·dy` or `dx < ratio·dy`.
#[derive(Debug, Clone, Copy)]
struct Cone {
    /// The two edges as (bounds from below, ratio).
    edges: [(bool, f64); 2],
}

impl Cone {
    /// The cone of cosine `cosine` around the unit direction `(nx, ny)`; `None` when an edge is
    /// nearly horizontal.
    fn new(nx: f64, ny: f64, cosine: f64) -> Option<Self> {
        let sine = (1.0 - cosine * cosine).max(0.0).sqrt();
        // The edges are the direction rotated by +α and −α.
        let plus = (nx * cosine - ny * sine, nx * sine + ny * cosine);
        let minus = (nx * cosine + ny * sine, -nx * sine + ny * cosine);
        // Inside means cross(minus, p) > 0 and cross(p, plus) > 0, each of the form a·dx + b·dy > 0,
        // that is dx > (−b/a)·dy for a > 0 and dx < (−b/a)·dy for a < 0.
        let mut edges = [(true, 0.0); 2];
        for (edge, (a, b)) in edges
            .iter_mut()
            .zip([(-minus.1, minus.0), (plus.1, -plus.0)])
        {
            if a.abs() < MIN_EDGE_SLOPE {
                return None;
            }
            *edge = (a > 0.0, -b / a);
        }
        Some(Self { edges })
    }

    /// The integer `dx` inside the cone on the apex row, where every bound is exactly 0,
    /// clipped to `window`.
    fn apex_cells(&self, window: (i32, i32)) -> (i32, i32) {
        let bounded = |is_lower: bool| self.edges.iter().any(|(lower, _)| *lower == is_lower);
        (
            if bounded(true) {
                window.0.max(1)
            } else {
                window.0
            },
            if bounded(false) {
                window.1.min(-1)
            } else {
                window.1
            },
        )
    }

    /// Whether any point of the cone lies on rows below (`dy > 0`) and above (`dy < 0`) the apex.
    fn row_sides(nx: f64, ny: f64, cosine: f64) -> (bool, bool) {
        let sine = (1.0 - cosine * cosine).max(0.0).sqrt();
        let plus_y = nx * sine + ny * cosine;
        let minus_y = -nx * sine + ny * cosine;
        (plus_y > 0.0 || minus_y > 0.0, plus_y < 0.0 || minus_y < 0.0)
    }

    /// The fixed-point slopes on the rows below (`dy > 0`) or above (`dy < 0`) the apex.
    fn side_slopes(&self, below: bool) -> SideSlopes {
        // On one side of the apex the binding lower edge is the one with the larger bound, that is
        // the larger ratio below and the smaller above; likewise for the upper edges. A side with
        // no edge gets a slope that puts its bound beyond every window.
        let sign = if below { 1.0 } else { -1.0 };
        let binding = |is_lower: bool| {
            let toward_cone = if is_lower { sign } else { -sign };
            self.edges
                .iter()
                .filter(|(lower, _)| *lower == is_lower)
                .map(|(_, ratio)| ratio * toward_cone)
                .fold(-SLOPE_LIMIT, f64::max)
                * toward_cone
        };
        let fixed = |ratio: f64| {
            // |ratio| ≤ 2^16 after clamping, so the scaled value fits i64 exactly after rounding.
            (ratio.clamp(-SLOPE_LIMIT, SLOPE_LIMIT) * f64::from(1u32 << SLOPE_FRACTION_BITS))
                .round() as i64
        };
        SideSlopes {
            lower: fixed(binding(true)),
            upper: fixed(binding(false)),
        }
    }
}

/// One cone's bounds on the rows on one side of the apex, in fixed point with
/// [`SLOPE_FRACTION_BITS`] fractional bits: on row `dy`, `lower·dy < dx·2^30 < upper·dy`.
#[derive(Debug, Clone, Copy)]
struct SideSlopes {
    lower: i64,
    upper: i64,
}

impl SideSlopes {
    /// The integer `dx` strictly inside the bounds on row `dy` of this side, clipped to `window`.
    #[inline]
    fn cells(&self, dy: i64, window: (i32, i32)) -> (i32, i32) {
        // An arithmetic shift is floor division: floor(b) + 1 is the smallest integer above b,
        // floor(b − 2^-30) the largest integer below it.
        let first = ((self.lower * dy) >> SLOPE_FRACTION_BITS) + 1;
        let last = (self.upper * dy - 1) >> SLOPE_FRACTION_BITS;
        // Both clip into the window, whose ends fit i32.
        (
            first.max(i64::from(window.0)) as i32,
            last.min(i64::from(window.1)) as i32,
        )
    }
}

impl SideSlopes {
    /// Slopes that hold no cell on any row of the side below (`dy > 0`) or above the apex.
    fn empty(below: bool) -> Self {
        let limit = (SLOPE_LIMIT as i64) << SLOPE_FRACTION_BITS;
        let sign = if below { 1 } else { -1 };
        Self {
            lower: sign * limit,
            upper: -sign * limit,
        }
    }
}

/// The outer and inner cones' slopes on one side of the apex.
#[derive(Debug, Clone, Copy)]
pub(crate) struct ConeSide {
    outer: SideSlopes,
    /// [`SideSlopes::empty`] when the inner cone is empty (threshold + margin ≥ 1).
    inner: SideSlopes,
}

impl ConeSide {
    /// The cells of the row at offset `dy` of this side (`dy ≠ 0`), clipped to `window`; `None`
    /// when the row holds no possible cell.
    #[inline]
    pub(crate) fn row(&self, dy: i32, window: (i32, i32)) -> Option<RowCells> {
        let dy = i64::from(dy);
        // Cells on or outside the outer cone's edges have a true cosine of at most t − MARGIN.
        let possible = self.outer.cells(dy, window);
        if possible.0 > possible.1 {
            return None;
        }
        let (first, last) = self.inner.cells(dy, window);
        Some(RowCells {
            certain: (first.max(possible.0), last.min(possible.1)),
            possible,
        })
    }
}

/// Cells of one row, as inclusive offset ranges from the voting pixel, split by certainty.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) struct RowCells {
    /// Every cell with `certain.0 ≤ dx ≤ certain.1` passes the exact cone test.
    pub certain: (i32, i32),
    /// No cell outside `possible.0 ≤ dx ≤ possible.1` passes it; `certain` lies within `possible`.
    pub possible: (i32, i32),
}

/// A voting pixel whose cone edges are known well enough to vote by intervals.
#[derive(Debug, Clone, Copy)]
pub(crate) struct ConeRows {
    /// The cones, used on the apex row `dy = 0`.
    outer: Cone,
    inner: Option<Cone>,
    /// Fixed-point slopes on the rows below (`dy > 0`) and above (`dy < 0`) the apex.
    pub below: ConeSide,
    pub above: ConeSide,
    /// Offset rows `dy` that can hold cells of the cone.
    pub dy_range: (i32, i32),
}

impl ConeRows {
    /// Interval data for direction `(u, v)` and threshold `threshold`, with window reach `reach`;
    /// `None` when the direction's norm is not comfortably normal in `f32` or an edge is
    /// nearly horizontal, in which case the exact test must be used cell by cell.
    pub(crate) fn new(u: f32, v: f32, threshold: f32, reach: i32) -> Option<Self> {
        let squared = u * u + v * v;
        // Keeps the error bound behind COSINE_MARGIN valid: no overflow, no subnormal loss.
        if !(squared >= 2f32.powi(-100) && squared <= 2f32.powi(100)) {
            return None;
        }
        let (u, v) = (f64::from(u), f64::from(v));
        let norm = u.hypot(v);
        let (nx, ny) = (u / norm, v / norm);
        let threshold = f64::from(threshold);
        let outer_cosine = threshold - COSINE_MARGIN;
        let inner_cosine = threshold + COSINE_MARGIN;
        let outer = Cone::new(nx, ny, outer_cosine)?;
        let inner = if inner_cosine < 1.0 {
            Some(Cone::new(nx, ny, inner_cosine)?)
        } else {
            None
        };
        let (below, above) = Cone::row_sides(nx, ny, outer_cosine);
        let dy_range = (
            if above { -reach } else { 0 },
            if below { reach } else { 0 },
        );
        let side = |below: bool| ConeSide {
            outer: outer.side_slopes(below),
            inner: inner.map_or(SideSlopes::empty(below), |inner| inner.side_slopes(below)),
        };
        Some(Self {
            outer,
            inner,
            below: side(true),
            above: side(false),
            dy_range,
        })
    }

    /// The cells of the row at offset `dy`, clipped to `window = (dx_min, dx_max)`; `None` when the
    /// row holds no possible cell.
    #[inline]
    #[cfg(test)]
    fn row(&self, dy: i32, window: (i32, i32)) -> Option<RowCells> {
        match dy.signum() {
            1 => self.below.row(dy, window),
            -1 => self.above.row(dy, window),
            _ => self.apex_row(window),
        }
    }

    /// [`ConeRows::row`] on the apex row.
    pub(crate) fn apex_row(&self, window: (i32, i32)) -> Option<RowCells> {
        let possible = self.outer.apex_cells(window);
        if possible.0 > possible.1 {
            return None;
        }
        let certain = match &self.inner {
            Some(inner) => {
                let (first, last) = inner.apex_cells(window);
                (first.max(possible.0), last.min(possible.1))
            }
            None => (possible.1 + 1, possible.1),
        };
        Some(RowCells { certain, possible })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn window_matches_closed_form() {
        let camera = CameraIntrinsics {
            fx: 1066.778,
            fy: 1067.487,
            cx: 312.9869,
            cy: 241.3109,
        };
        let extent = [0.105098, 0.103336, 0.147140];
        let depth = 0.9f32;
        let closed_w = 2.0 * camera.fx * (extent[0] / 2.0) / (depth - extent[2] / 2.0) + 1.0;
        let closed_h = 2.0 * camera.fy * (extent[1] / 2.0) / (depth - extent[2] / 2.0) + 1.0;
        let expected = 0.6 * closed_w.max(closed_h);
        let got = window_half_size_px(extent, &camera, depth, 0.6);
        assert!((got - expected).abs() < 1e-3, "{got} vs {expected}");
    }

    #[test]
    fn reach_is_the_largest_offset_strictly_inside() {
        assert_eq!(window_reach(3.0, 100), Some(2));
        assert_eq!(window_reach(3.5, 100), Some(3));
        assert_eq!(window_reach(0.2, 100), Some(0));
        assert_eq!(window_reach(0.0, 100), None);
        assert_eq!(window_reach(f32::NAN, 100), None);
        assert_eq!(window_reach(f32::INFINITY, 100), Some(100));
    }

    #[test]
    fn row_cells_bracket_the_exact_test() {
        let threshold = 0.9f32;
        // Axis-aligned, diagonal and generic directions, and ones whose cone edge is almost
        // horizontal (the apex row and the slope clamp).
        let edge_angle = (f64::from(threshold)).acos();
        let mut directions = vec![
            (1.0f32, 0.0f32),
            (0.3, -0.8),
            (-0.7, 0.71),
            (0.0, 1.0),
            (-2.0, -0.1),
            (1.0, 1.0),
            (-1.0, -1.0),
        ];
        for k in 0..24 {
            let angle = f64::from(k) * std::f64::consts::PI / 12.0 + 1e-3 * f64::from(k);
            directions.push((angle.cos() as f32, angle.sin() as f32));
        }
        for offset in [1e-6, 1e-4, 1e-2] {
            for base in [edge_angle, -edge_angle, std::f64::consts::PI - edge_angle] {
                let angle = base + offset;
                directions.push((angle.cos() as f32, angle.sin() as f32));
            }
        }
        let (mut interval_directions, mut inside, mut uncertain) = (0, 0, 0);
        for (u, v) in directions {
            let reach = 60;
            let Some(rows) = ConeRows::new(u, v, threshold, reach) else {
                continue;
            };
            interval_directions += 1;
            for dy in -reach..=reach {
                let cells = rows.row(dy, (-reach, reach));
                for dx in -reach..=reach {
                    let exact = cosine_to_cell(u, v, dx, dy) > threshold;
                    match cells {
                        None => assert!(!exact, "({u},{v}) dy={dy} dx={dx}"),
                        Some(c) => {
                            let certain = dx >= c.certain.0 && dx <= c.certain.1;
                            if certain {
                                assert!(exact, "certain ({u},{v}) dy={dy} dx={dx}");
                            }
                            let possible = dx >= c.possible.0 && dx <= c.possible.1;
                            uncertain += usize::from(possible && !certain);
                            if dx < c.possible.0 || dx > c.possible.1 {
                                assert!(!exact, "impossible ({u},{v}) dy={dy} dx={dx}");
                            }
                        }
                    }
                    if dy < rows.dy_range.0 || dy > rows.dy_range.1 {
                        assert!(!exact, "row range ({u},{v}) dy={dy} dx={dx}");
                    }
                    inside += usize::from(exact);
                }
            }
        }
        // Only the near-horizontal edge cases may fall back to the cell-by-cell test, and the
        // intervals leave few cells to test exactly.
        assert!(
            interval_directions >= 30,
            "{interval_directions} directions by intervals"
        );
        assert!(
            uncertain * 100 < inside,
            "{uncertain} uncertain of {inside} inside"
        );
    }
}
