//! The z-buffer triangles are drawn into, the two sampling conventions, and the fragments a
//! drawn triangle hands its caller.
//!
//! A triangle comes as three image points of K (see [`Pinhole`](crate::Pinhole)) and three
//! camera-frame depths. The buffer keeps, per pixel, the nearest depth drawn so far; every sample
//! that is covered and nearer becomes a [`Fragment`], which the caller turns into whatever layers
//! it keeps (labels, model coordinates, shading).

/// Where a pixel samples the image, and who owns a sample that lies exactly on an edge.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Sampling {
    /// Pixel (u, v) samples the image point (u, v), the convention of K in YCB-Video, so that
    /// back-projecting a pixel with its depth gives exactly the surface point it shows.
    /// Triangles are closed: a sample on an edge belongs to every triangle that touches it.
    /// Arithmetic in f32 on the unsnapped corners (the synthetic renderer's, kept bit for bit).
    ImagePoints,
    /// OpenGL's rasterisation as bop_toolkit's renderers get it from K: pixel (u, v) samples the
    /// image point (u + ½, v + ½), corners are snapped to 1/256 pixel (8 sub-pixel bits), and a
    /// sample exactly on an edge belongs to the triangle for which that edge is a top edge
    /// (horizontal, interior below) or a left edge (interior to its right), "top" meaning smaller v.
    /// Coverage is decided in exact integer arithmetic, so a shared edge is drawn exactly once.
    PixelCentres,
}

/// One covered sample of a triangle that was nearer than the buffer and has just been written.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Fragment {
    /// Row-major pixel index, `v·width + u`.
    pub index: usize,
    /// Pixel column.
    pub u: usize,
    /// Pixel row.
    pub v: usize,
    /// Screen-space barycentric weights of the triangle's corners, in the order they were given.
    pub weights: [f32; 3],
    /// Camera-frame depth of the surface at the sample (perspective-correct).
    pub depth: f32,
}

impl Fragment {
    /// Perspective-correct interpolation of a corner attribute given as attribute/z per corner:
    /// `(Σ wₖ·aₖ/zₖ)·depth`.
    pub fn interpolate(&self, over_z: [f32; 3]) -> f32 {
        let w = self.weights;
        (over_z[0] * w[0] + over_z[1] * w[1] + over_z[2] * w[2]) * self.depth
    }
}

/// Sub-pixel resolution of [`Sampling::PixelCentres`]: 8 bits, 1/256 pixel.
const SUBPIXEL: i64 = 256;
/// Snapped corner coordinates beyond this (about a million pixels) are not drawn, so that edge
/// functions stay exact in i64.
const MAX_SNAPPED: f64 = (1i64 << 28) as f64;

/// A row-major depth buffer: per pixel the nearest camera-frame depth drawn, `f32::INFINITY`
/// where nothing was.
#[derive(Clone, Debug, PartialEq)]
pub struct ZBuffer {
    width: usize,
    height: usize,
    depth: Vec<f32>,
}

impl ZBuffer {
    /// An empty `width`×`height` buffer.
    pub fn new(width: usize, height: usize) -> ZBuffer {
        ZBuffer {
            width,
            height,
            depth: vec![f32::INFINITY; width * height],
        }
    }

    /// Width in pixels.
    pub fn width(&self) -> usize {
        self.width
    }

    /// Height in pixels.
    pub fn height(&self) -> usize {
        self.height
    }

    /// The nearest depth per pixel, `f32::INFINITY` where nothing was drawn.
    pub fn depth(&self) -> &[f32] {
        &self.depth
    }

    /// The buffer's depths, `f32::INFINITY` where nothing was drawn.
    pub fn into_depth(self) -> Vec<f32> {
        self.depth
    }

    /// Empties the buffer for the next frame.
    pub fn clear(&mut self) {
        self.depth.fill(f32::INFINITY);
    }

    /// Empties rows `v0..=v1`, columns `u0..=u1`.
    pub(crate) fn clear_rows(&mut self, v0: usize, v1: usize, u0: usize, u1: usize) {
        for v in v0..=v1 {
            self.depth[v * self.width + u0..=v * self.width + u1].fill(f32::INFINITY);
        }
    }

    /// Draws one triangle from its corners' image points `screen` (u = fx·x/z + cx, v = fy·y/z + cy)
    /// and camera-frame depths `z` (positive: the caller culls or clips at its near plane).
    ///
    /// Both windings are drawn. Each covered sample whose depth is smaller than the buffer's is
    /// written and handed to `on_fragment`; the others are left alone (the depth test is `<`).
    pub fn draw_triangle(
        &mut self,
        sampling: Sampling,
        screen: [[f32; 2]; 3],
        z: [f32; 3],
        on_fragment: impl FnMut(&Fragment),
    ) {
        match sampling {
            Sampling::ImagePoints => self.draw_image_points(screen, z, on_fragment),
            Sampling::PixelCentres => self.draw_pixel_centres(screen, z, on_fragment),
        }
    }

    fn draw_image_points(
        &mut self,
        s: [[f32; 2]; 3],
        z: [f32; 3],
        mut on_fragment: impl FnMut(&Fragment),
    ) {
        if !s.iter().flatten().all(|x| x.is_finite()) {
            return;
        }
        let area = edge_f32(s[0], s[1], s[2]);
        if area.abs() < 1e-9 {
            return;
        }
        let min_u = s
            .iter()
            .map(|p| p[0])
            .fold(f32::INFINITY, f32::min)
            .ceil()
            .max(0.0);
        let max_u = s
            .iter()
            .map(|p| p[0])
            .fold(f32::NEG_INFINITY, f32::max)
            .floor()
            .min(self.width as f32 - 1.0);
        let min_v = s
            .iter()
            .map(|p| p[1])
            .fold(f32::INFINITY, f32::min)
            .ceil()
            .max(0.0);
        let max_v = s
            .iter()
            .map(|p| p[1])
            .fold(f32::NEG_INFINITY, f32::max)
            .floor()
            .min(self.height as f32 - 1.0);
        if min_u > max_u || min_v > max_v {
            return;
        }
        let inv_area = 1.0 / area;
        let inv_z = z.map(|d| 1.0 / d);
        for v in (min_v as usize)..=(max_v as usize) {
            let pv = v as f32;
            for u in (min_u as usize)..=(max_u as usize) {
                let p = [u as f32, pv];
                let l0 = edge_f32(s[1], s[2], p) * inv_area;
                let l1 = edge_f32(s[2], s[0], p) * inv_area;
                let l2 = edge_f32(s[0], s[1], p) * inv_area;
                if l0 < 0.0 || l1 < 0.0 || l2 < 0.0 {
                    continue;
                }
                let iz = l0 * inv_z[0] + l1 * inv_z[1] + l2 * inv_z[2];
                let depth = 1.0 / iz;
                let index = v * self.width + u;
                if depth >= self.depth[index] {
                    continue;
                }
                self.depth[index] = depth;
                on_fragment(&Fragment {
                    index,
                    u,
                    v,
                    weights: [l0, l1, l2],
                    depth,
                });
            }
        }
    }

    fn draw_pixel_centres(
        &mut self,
        s: [[f32; 2]; 3],
        z: [f32; 3],
        on_fragment: impl FnMut(&Fragment),
    ) {
        let mut snapped = [[0i64; 2]; 3];
        for k in 0..3 {
            match snap([f64::from(s[k][0]), f64::from(s[k][1])]) {
                Some(p) => snapped[k] = p,
                None => return,
            }
        }
        self.draw_snapped(snapped, z.map(|d| 1.0 / f64::from(d)), on_fragment);
    }

    /// [`Sampling::PixelCentres`] on corners already snapped ([`snap`]), with their 1/z.
    pub(crate) fn draw_snapped(
        &mut self,
        snapped: [[i64; 2]; 3],
        inv_z: [f64; 3],
        mut on_fragment: impl FnMut(&Fragment),
    ) {
        let area = edge_i64(snapped[0], snapped[1], snapped[2]);
        if area == 0 {
            return;
        }
        // Wound so that every edge function is positive inside (clockwise as seen on a v-down
        // screen): swap the last two corners of a triangle wound the other way.
        let order = if area > 0 { [0, 1, 2] } else { [0, 2, 1] };
        let p = order.map(|k| snapped[k]);

        let half = SUBPIXEL / 2;
        let lo = |c: usize| p[0][c].min(p[1][c]).min(p[2][c]);
        let hi = |c: usize| p[0][c].max(p[1][c]).max(p[2][c]);
        // Pixel i samples i·256 + 128: the first sample at or after the smallest corner and the
        // last at or before the largest.
        let first_u = (lo(0) - half + SUBPIXEL - 1).div_euclid(SUBPIXEL).max(0);
        let last_u = (hi(0) - half)
            .div_euclid(SUBPIXEL)
            .min(self.width as i64 - 1);
        if first_u > last_u {
            return;
        }
        let first_v = (lo(1) - half + SUBPIXEL - 1).div_euclid(SUBPIXEL).max(0);
        let last_v = (hi(1) - half)
            .div_euclid(SUBPIXEL)
            .min(self.height as i64 - 1);
        if first_v > last_v {
            return;
        }
        let inv_area = 1.0 / area.unsigned_abs() as f64;
        // 1/z at a sample is Σₖ eₖ·(1/zₖ)/area over the edge functions eₖ.
        let iz_per_edge = order.map(|k| inv_z[k] * inv_area);

        // Edge k is the one opposite corner k; its function is the weight of corner k times twice
        // the area. A sample on edge k is inside only if that edge is top or left.
        let edges = [(p[1], p[2]), (p[2], p[0]), (p[0], p[1])];
        let bias = edges.map(|(a, b)| if owns_boundary(a, b) { 0 } else { -1 });
        let step_u = edges.map(|(a, b)| -(b[1] - a[1]) * SUBPIXEL);
        let step_v = edges.map(|(a, b)| (b[0] - a[0]) * SUBPIXEL);
        let start = [first_u * SUBPIXEL + half, first_v * SUBPIXEL + half];
        let mut row = [0, 1, 2].map(|k| edge_i64(edges[k].0, edges[k].1, start) + bias[k]);

        for v in first_v as usize..=last_v as usize {
            let mut e = row;
            for u in first_u as usize..=last_u as usize {
                if (e[0] | e[1] | e[2]) >= 0 {
                    // The bias only decides ties; depth and weights use the true edge functions.
                    let edge = [0, 1, 2].map(|k| (e[k] - bias[k]) as f64);
                    let iz = edge[0] * iz_per_edge[0]
                        + edge[1] * iz_per_edge[1]
                        + edge[2] * iz_per_edge[2];
                    let depth = (1.0 / iz) as f32;
                    let index = v * self.width + u;
                    if depth < self.depth[index] {
                        self.depth[index] = depth;
                        let mut weights = [0.0; 3];
                        for k in 0..3 {
                            weights[order[k]] = (edge[k] * inv_area) as f32;
                        }
                        on_fragment(&Fragment {
                            index,
                            u,
                            v,
                            weights,
                            depth,
                        });
                    }
                }
                for k in 0..3 {
                    e[k] += step_u[k];
                }
            }
            for k in 0..3 {
                row[k] += step_v[k];
            }
        }
    }
}

/// Twice the signed area of (a, b, p): positive when p lies to the left of a→b on a v-down screen.
fn edge_f32(a: [f32; 2], b: [f32; 2], p: [f32; 2]) -> f32 {
    (b[0] - a[0]) * (p[1] - a[1]) - (b[1] - a[1]) * (p[0] - a[0])
}

/// [`edge_f32`] on snapped coordinates, exact.
fn edge_i64(a: [i64; 2], b: [i64; 2], p: [i64; 2]) -> i64 {
    (b[0] - a[0]) * (p[1] - a[1]) - (b[1] - a[1]) * (p[0] - a[0])
}

/// Whether edge a→b of a positively wound triangle owns the samples on it: a top edge
/// (horizontal, interior below, so a→b runs towards +u) or a left edge (interior to its right,
/// so a→b runs towards −v).
fn owns_boundary(a: [i64; 2], b: [i64; 2]) -> bool {
    let (du, dv) = (b[0] - a[0], b[1] - a[1]);
    (dv == 0 && du > 0) || dv < 0
}

/// An image point in 1/256 pixel, rounded to nearest; `None` when it is not finite or too far
/// off for exact edge functions.
pub(crate) fn snap(point: [f64; 2]) -> Option<[i64; 2]> {
    let mut out = [0i64; 2];
    for (o, &x) in out.iter_mut().zip(&point) {
        let scaled = x * SUBPIXEL as f64;
        if scaled.is_nan() || scaled.abs() > MAX_SNAPPED {
            return None;
        }
        // `f64::round` (half away from zero) without the libm call: the truncation and the
        // fraction it leaves are exact at these magnitudes.
        let whole = scaled as i64;
        let fraction = scaled - whole as f64;
        *o = if fraction >= 0.5 {
            whole + 1
        } else if fraction <= -0.5 {
            whole - 1
        } else {
            whole
        };
    }
    Some(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    /// How many times each pixel was handed out, drawing every triangle nearer than the last.
    fn coverage(
        width: usize,
        height: usize,
        sampling: Sampling,
        triangles: &[[[f32; 2]; 3]],
    ) -> Vec<u32> {
        let mut buffer = ZBuffer::new(width, height);
        let mut count = vec![0u32; width * height];
        for (n, t) in triangles.iter().enumerate() {
            let z = 100.0 - n as f32;
            buffer.draw_triangle(sampling, *t, [z; 3], |f| count[f.index] += 1);
        }
        count
    }

    fn covered(count: &[u32], width: usize) -> Vec<(usize, usize)> {
        count
            .iter()
            .enumerate()
            .filter(|(_, c)| **c > 0)
            .map(|(i, _)| (i % width, i / width))
            .collect()
    }

    #[test]
    fn a_square_on_pixel_centres_covers_its_top_left_samples_once() {
        // Corners on the samples of pixels (1, 1) and (5, 5); the diagonal runs through the
        // samples of (1, 1), (2, 2) … (5, 5).
        let (a, b, c, d) = ([1.5, 1.5], [5.5, 1.5], [5.5, 5.5], [1.5, 5.5]);
        for triangles in [[[a, b, c], [a, c, d]], [[a, c, b], [d, c, a]]] {
            let count = coverage(8, 8, Sampling::PixelCentres, &triangles);
            assert!(count.iter().all(|&c| c <= 1), "a sample drawn twice");
            let mut expected = Vec::new();
            for v in 1..5 {
                for u in 1..5 {
                    expected.push((u, v));
                }
            }
            // Top row and left column in, bottom row and right column out.
            assert_eq!(covered(&count, 8), expected);
        }
    }

    #[test]
    fn image_points_triangles_are_closed() {
        let (a, b, c, d) = ([1.0, 1.0], [5.0, 1.0], [5.0, 5.0], [1.0, 5.0]);
        let count = coverage(8, 8, Sampling::ImagePoints, &[[a, b, c], [a, c, d]]);
        let mut expected = Vec::new();
        for v in 1..=5 {
            for u in 1..=5 {
                expected.push((u, v));
            }
        }
        assert_eq!(covered(&count, 8), expected);
        // The diagonal belongs to both triangles.
        assert_eq!(count[2 * 8 + 2], 2);
    }

    #[test]
    fn a_sample_exactly_on_an_edge_goes_to_the_left_and_top_edges_only() {
        // Vertical edges at u = 2.5 (left edge) and 6.5 (right edge), horizontal ones at
        // v = 1.5 (top) and 3.5 (bottom), through the samples of columns 2 and 6, rows 1 and 3.
        let (a, b, c, d) = ([2.5, 1.5], [6.5, 1.5], [6.5, 3.5], [2.5, 3.5]);
        let count = coverage(10, 6, Sampling::PixelCentres, &[[a, b, c], [a, c, d]]);
        let cols: Vec<usize> = covered(&count, 10)
            .into_iter()
            .filter(|&(_, v)| v == 2)
            .map(|(u, _)| u)
            .collect();
        assert_eq!(cols, vec![2, 3, 4, 5]);
        let rows: Vec<usize> = covered(&count, 10)
            .into_iter()
            .filter(|&(u, _)| u == 4)
            .map(|(_, v)| v)
            .collect();
        assert_eq!(rows, vec![1, 2]);
        // A single triangle whose slanted edge passes exactly through sample (3.5, 3.5): that
        // edge runs from bottom-left to top-right with the interior above it, a right edge.
        let t = [[1.5, 5.5], [5.5, 1.5], [1.5, 1.5]];
        let count = coverage(8, 8, Sampling::PixelCentres, &[t]);
        assert_eq!(count[3 * 8 + 3], 0);
        // Mirrored, the same edge is a left edge and owns the sample.
        let t = [[5.5, 5.5], [1.5, 1.5], [5.5, 1.5]];
        let count = coverage(8, 8, Sampling::PixelCentres, &[t]);
        assert_eq!(count[3 * 8 + 3], 1);
    }

    #[test]
    fn the_depth_of_a_plane_is_exact_at_every_sample() {
        // Plane n·x = d in the camera frame, seen by fx = fy = 500, cx = 40, cy = 30.
        let cam = crate::Pinhole::new(500.0, 500.0, 40.0, 30.0);
        let n = nalgebra::Vector3::new(0.3, -0.2, 1.0);
        let d = 900.0;
        let on_plane = |u: f64, v: f64| {
            let ray = nalgebra::Vector3::new((u - cam.cx) / cam.fx, (v - cam.cy) / cam.fy, 1.0);
            ray * (d / n.dot(&ray))
        };
        let corners = [
            on_plane(3.0, 2.0),
            on_plane(77.0, 10.0),
            on_plane(20.0, 58.0),
        ];
        let screen = corners.map(|p| cam.project(&p).map(|x| x as f32));
        let z = corners.map(|p| p.z as f32);
        for sampling in [Sampling::ImagePoints, Sampling::PixelCentres] {
            let offset = if sampling == Sampling::PixelCentres {
                0.5
            } else {
                0.0
            };
            let mut buffer = ZBuffer::new(80, 60);
            let mut n_fragments = 0;
            buffer.draw_triangle(sampling, screen, z, |f| {
                n_fragments += 1;
                let expected = on_plane(f.u as f64 + offset, f.v as f64 + offset).z;
                let err = (f64::from(f.depth) - expected).abs() / expected;
                assert!(
                    err < 1e-6,
                    "{sampling:?} ({}, {}): {} vs {expected}",
                    f.u,
                    f.v,
                    f.depth
                );
                let sum: f32 = f.weights.iter().sum();
                assert!((sum - 1.0).abs() < 1e-5);
            });
            assert!(n_fragments > 1000, "{sampling:?}: {n_fragments} fragments");
        }
    }

    #[test]
    fn off_screen_and_degenerate_triangles_draw_nothing() {
        let tris = [
            [[-9.0, -9.0], [-5.0, -9.0], [-5.0, -5.0]],
            [[1.0, 1.0], [3.0, 3.0], [5.0, 5.0]],
            [[f32::NAN, 1.0], [3.0, 3.0], [5.0, 1.0]],
        ];
        for sampling in [Sampling::ImagePoints, Sampling::PixelCentres] {
            let count = coverage(8, 8, sampling, &tris);
            assert!(count.iter().all(|&c| c == 0), "{sampling:?}");
        }
        // Beyond the snapping range, OpenGL-style sampling leaves a triangle out.
        let far = [[[1e30, 1.0], [3.0, 3.0], [5.0, 1.0]]];
        let count = coverage(8, 8, Sampling::PixelCentres, &far);
        assert!(count.iter().all(|&c| c == 0));
    }

    proptest! {
        /// A fan of triangles around an inner point tiles its polygon: every sample of the
        /// polygon is drawn exactly once, whatever the winding.
        #[test]
        fn a_triangle_fan_covers_each_sample_once(
            centre in (10.0f32..30.0, 10.0f32..30.0),
            radii in proptest::collection::vec(3.0f32..9.0, 5..12),
            flip in any::<bool>(),
        ) {
            let n = radii.len();
            let rim: Vec<[f32; 2]> = radii
                .iter()
                .enumerate()
                .map(|(k, r)| {
                    let a = k as f32 / n as f32 * std::f32::consts::TAU;
                    [centre.0 + r * a.cos(), centre.1 + r * a.sin()]
                })
                .collect();
            let c = [centre.0, centre.1];
            let triangles: Vec<[[f32; 2]; 3]> = (0..n)
                .map(|k| {
                    let (a, b) = (rim[k], rim[(k + 1) % n]);
                    if flip { [c, b, a] } else { [c, a, b] }
                })
                .collect();
            let count = coverage(40, 40, Sampling::PixelCentres, &triangles);
            prop_assert!(count.iter().all(|&c| c <= 1));
            // The samples strictly inside the inscribed circle of the fan are all drawn.
            let r_in = radii.iter().cloned().fold(f32::INFINITY, f32::min)
                * (std::f32::consts::PI / n as f32).cos();
            for v in 0..40 {
                for u in 0..40 {
                    let (du, dv) = (u as f32 + 0.5 - c[0], v as f32 + 0.5 - c[1]);
                    if (du * du + dv * dv).sqrt() < r_in - 0.01 {
                        prop_assert_eq!(count[v * 40 + u], 1, "({}, {})", u, v);
                    }
                }
            }
        }
    }
}
