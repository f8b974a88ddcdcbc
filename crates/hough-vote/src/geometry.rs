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
/// of the true cosine, and the `f64` cone edges are far more accurate, so a cell strictly inside the
/// cone at `t + MARGIN` passes the exact test and one outside the cone at `t − MARGIN` fails it.
const COSINE_MARGIN: f64 = 1e-5;

/// Edge components below this make an edge nearly horizontal; such pixels use the exact test.
const MIN_EDGE_SLOPE: f64 = 1e-9;

/// One side of a cone: `dx > ratio·dy` (a lower bound) or `dx < ratio·dy` (an upper bound).
#[derive(Debug, Clone, Copy)]
struct EdgeBound {
    lower: bool,
    ratio: f64,
}

/// An open cone with half-angle below 90°, as the intersection of two half-planes through its apex.
#[derive(Debug, Clone, Copy)]
struct Cone {
    edges: [EdgeBound; 2],
}

impl Cone {
    /// The cone of cosine `cosine` around the unit direction `(nx, ny)`; `None` when an edge is
    /// nearly horizontal.
    fn new(nx: f64, ny: f64, cosine: f64) -> Option<Self> {
        let sine = (1.0 - cosine * cosine).max(0.0).sqrt();
        // The edges are the direction rotated by +α and −α.
        let plus = (nx * cosine - ny * sine, nx * sine + ny * cosine);
        let minus = (nx * cosine + ny * sine, -nx * sine + ny * cosine);
        // Inside means cross(minus, p) > 0 and cross(p, plus) > 0, each of the form a·dx + b·dy > 0.
        let half_planes = [(-minus.1, minus.0), (plus.1, -plus.0)];
        let mut edges = [EdgeBound {
            lower: true,
            ratio: 0.0,
        }; 2];
        for (edge, (a, b)) in edges.iter_mut().zip(half_planes) {
            if a.abs() < MIN_EDGE_SLOPE {
                return None;
            }
            *edge = EdgeBound {
                lower: a > 0.0,
                ratio: -b / a,
            };
        }
        Some(Self { edges })
    }

    /// The open interval of real `dx` inside the cone on the row at offset `dy`.
    #[inline]
    fn interval(&self, dy: f64) -> (f64, f64) {
        let mut lo = f64::NEG_INFINITY;
        let mut hi = f64::INFINITY;
        for edge in &self.edges {
            let bound = edge.ratio * dy;
            if edge.lower {
                lo = lo.max(bound);
            } else {
                hi = hi.min(bound);
            }
        }
        (lo, hi)
    }

    /// Whether any point of the cone lies on rows below (`dy > 0`) and above (`dy < 0`) the apex.
    fn row_sides(nx: f64, ny: f64, cosine: f64) -> (bool, bool) {
        let sine = (1.0 - cosine * cosine).max(0.0).sqrt();
        let plus_y = nx * sine + ny * cosine;
        let minus_y = -nx * sine + ny * cosine;
        (plus_y > 0.0 || minus_y > 0.0, plus_y < 0.0 || minus_y < 0.0)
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
    outer: Cone,
    inner: Option<Cone>,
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
        Some(Self {
            outer,
            inner,
            dy_range,
        })
    }

    /// The cells of the row at offset `dy`, clipped to `window = (dx_min, dx_max)`; `None` when the
    /// row holds no possible cell.
    #[inline]
    pub(crate) fn row(&self, dy: i32, window: (i32, i32)) -> Option<RowCells> {
        let dy = f64::from(dy);
        // Integer cells strictly inside an open interval, clipped to the window. Clamping first keeps
        // the bounds finite and small, so truncation stands in for floor and ceil (library calls on
        // baseline x86-64).
        let (min, max) = (f64::from(window.0) - 1.0, f64::from(window.1) + 1.0);
        let strictly_inside = |(lo, hi): (f64, f64)| {
            let (lo, hi) = (lo.clamp(min, max), hi.clamp(min, max));
            let (lo_trunc, hi_trunc) = (lo as i64, hi as i64);
            // Smallest integer > lo and largest integer < hi.
            let first = lo_trunc + i64::from(lo >= lo_trunc as f64);
            let last = hi_trunc - i64::from(hi <= hi_trunc as f64);
            (
                first.max(i64::from(window.0)),
                last.min(i64::from(window.1)),
            )
        };
        // Cells on or outside the outer cone's edges have a true cosine of at most t − MARGIN.
        let possible = strictly_inside(self.outer.interval(dy));
        if possible.0 > possible.1 {
            return None;
        }
        let certain = match &self.inner {
            Some(inner) => {
                let (lo, hi) = strictly_inside(inner.interval(dy));
                (lo.max(possible.0), hi.min(possible.1))
            }
            None => (possible.1 + 1, possible.1),
        };
        // All four values lie within the i32 window or are an empty range next to it.
        Some(RowCells {
            certain: (certain.0 as i32, certain.1 as i32),
            possible: (possible.0 as i32, possible.1 as i32),
        })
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
        for (u, v) in [
            (1.0f32, 0.0f32),
            (0.3, -0.8),
            (-0.7, 0.71),
            (0.0, 1.0),
            (-2.0, -0.1),
        ] {
            let reach = 40;
            let rows = ConeRows::new(u, v, threshold, reach).expect("normal direction");
            for dy in -reach..=reach {
                let cells = rows.row(dy, (-reach, reach));
                for dx in -reach..=reach {
                    let exact = cosine_to_cell(u, v, dx, dy) > threshold;
                    match cells {
                        None => assert!(!exact, "({u},{v}) dy={dy} dx={dx}"),
                        Some(c) => {
                            if dx >= c.certain.0 && dx <= c.certain.1 {
                                assert!(exact, "certain ({u},{v}) dy={dy} dx={dx}");
                            }
                            if dx < c.possible.0 || dx > c.possible.1 {
                                assert!(!exact, "impossible ({u},{v}) dy={dy} dx={dx}");
                            }
                        }
                    }
                    if dy < rows.dy_range.0 || dy > rows.dy_range.1 {
                        assert!(!exact, "row range ({u},{v}) dy={dy} dx={dx}");
                    }
                }
            }
        }
    }
}
