//! Triangle meshes and the primitive builders (lathe, tube, box, extrusion) the objects are made of.

use nalgebra::{Matrix3, Point3, Vector3};
use rand::Rng;

/// A closed triangle mesh in the model frame, in metres.
#[derive(Clone, Debug, PartialEq)]
pub struct Mesh {
    /// Vertex positions.
    pub positions: Vec<Point3<f32>>,
    /// Unit vertex normals, one per position: the area-weighted mean of the adjacent face normals.
    pub normals: Vec<Vector3<f32>>,
    /// Triangles as indices into `positions`, counter-clockwise seen from outside.
    pub triangles: Vec<[u32; 3]>,
}

impl Mesh {
    /// A mesh of the given vertices and triangles: degenerate triangles dropped, area-weighted
    /// vertex normals computed from the winding.
    pub fn from_triangles(positions: Vec<Point3<f32>>, triangles: Vec<[u32; 3]>) -> Mesh {
        MeshBuilder {
            positions,
            triangles,
        }
        .finish()
    }

    /// The three corners of triangle `t`.
    pub fn corners(&self, t: usize) -> [Point3<f32>; 3] {
        let [a, b, c] = self.triangles[t];
        [
            self.positions[a as usize],
            self.positions[b as usize],
            self.positions[c as usize],
        ]
    }

    /// Smallest and largest coordinate per axis.
    pub fn bounds(&self) -> (Point3<f32>, Point3<f32>) {
        bounds_of(&self.positions)
    }

    /// The enclosed volume in m³ (positive when every triangle faces outwards).
    pub fn signed_volume(&self) -> f64 {
        (0..self.triangles.len())
            .map(|t| {
                let [a, b, c] = self.corners(t).map(|p| p.coords.cast::<f64>());
                a.dot(&b.cross(&c)) / 6.0
            })
            .sum()
    }

    /// Total surface area in m².
    pub fn area(&self) -> f64 {
        (0..self.triangles.len())
            .map(|t| triangle_area(&self.corners(t)))
            .sum()
    }

    /// `count` points drawn uniformly over the surface (area-weighted triangle choice, uniform inside).
    pub fn sample_surface(&self, count: usize, rng: &mut impl Rng) -> Vec<Point3<f32>> {
        let mut cumulative = Vec::with_capacity(self.triangles.len());
        let mut total = 0.0;
        for t in 0..self.triangles.len() {
            total += triangle_area(&self.corners(t));
            cumulative.push(total);
        }
        (0..count)
            .map(|_| {
                let target = rng.random::<f64>() * total;
                let t = cumulative
                    .partition_point(|&c| c < target)
                    .min(self.triangles.len() - 1);
                let [a, b, c] = self.corners(t);
                let (mut r1, mut r2) = (rng.random::<f32>(), rng.random::<f32>());
                if r1 + r2 > 1.0 {
                    (r1, r2) = (1.0 - r1, 1.0 - r2);
                }
                a + (b - a) * r1 + (c - a) * r2
            })
            .collect()
    }
}

fn triangle_area(corners: &[Point3<f32>; 3]) -> f64 {
    let [a, b, c] = corners.map(|p| p.coords.cast::<f64>());
    0.5 * (b - a).cross(&(c - a)).norm()
}

fn bounds_of(points: &[Point3<f32>]) -> (Point3<f32>, Point3<f32>) {
    let mut lo = Point3::new(f32::INFINITY, f32::INFINITY, f32::INFINITY);
    let mut hi = Point3::new(f32::NEG_INFINITY, f32::NEG_INFINITY, f32::NEG_INFINITY);
    for p in points {
        for axis in 0..3 {
            lo[axis] = lo[axis].min(p[axis]);
            hi[axis] = hi[axis].max(p[axis]);
        }
    }
    (lo, hi)
}

/// A mesh under construction: positions and triangles, without normals.
///
/// Vertices are duplicated wherever the surface has a crease, so that the averaged normals stay sharp there.
#[derive(Clone, Debug, Default)]
pub(crate) struct MeshBuilder {
    positions: Vec<Point3<f32>>,
    triangles: Vec<[u32; 3]>,
}

impl MeshBuilder {
    fn vertex(&mut self, p: Point3<f32>) -> u32 {
        self.positions.push(p);
        (self.positions.len() - 1) as u32
    }

    /// Adds every vertex and triangle of `other`.
    pub(crate) fn append(&mut self, other: MeshBuilder) -> &mut Self {
        let base = self.positions.len() as u32;
        self.positions.extend(other.positions);
        self.triangles
            .extend(other.triangles.iter().map(|t| t.map(|i| i + base)));
        self
    }

    /// Applies `x ↦ linear·x + offset` to every vertex; a reflection (negative determinant) flips the
    /// triangle winding so that faces keep pointing outwards.
    pub(crate) fn transformed(mut self, linear: Matrix3<f32>, offset: Vector3<f32>) -> Self {
        for p in &mut self.positions {
            *p = Point3::from(linear * p.coords + offset);
        }
        if linear.determinant() < 0.0 {
            for t in &mut self.triangles {
                t.swap(1, 2);
            }
        }
        self
    }

    pub(crate) fn translated(self, offset: Vector3<f32>) -> Self {
        self.transformed(Matrix3::identity(), offset)
    }

    pub(crate) fn bounds(&self) -> (Point3<f32>, Point3<f32>) {
        bounds_of(&self.positions)
    }

    /// The finished mesh: degenerate triangles dropped, area-weighted vertex normals computed.
    pub(crate) fn finish(self) -> Mesh {
        let triangles: Vec<[u32; 3]> = self
            .triangles
            .into_iter()
            .filter(|&[a, b, c]| {
                let (pa, pb, pc) = (
                    self.positions[a as usize],
                    self.positions[b as usize],
                    self.positions[c as usize],
                );
                (pb - pa).cross(&(pc - pa)).norm() > 1e-12
            })
            .collect();
        let mut normals = vec![Vector3::zeros(); self.positions.len()];
        for &[a, b, c] in &triangles {
            let (pa, pb, pc) = (
                self.positions[a as usize],
                self.positions[b as usize],
                self.positions[c as usize],
            );
            // The cross product's length is twice the area, which gives the area weighting.
            let n = (pb - pa).cross(&(pc - pa));
            for i in [a, b, c] {
                normals[i as usize] += n;
            }
        }
        for n in &mut normals {
            *n = n.try_normalize(1e-20).unwrap_or_else(Vector3::z);
        }
        Mesh {
            positions: self.positions,
            normals,
            triangles,
        }
    }

    /// Joins consecutive rings of equal length into a band of quads; a ring of length 1 is a pole.
    ///
    /// Walking along a ring and then to the next ring must turn counter-clockwise seen from outside,
    /// as in a lathe whose ring angle increases about +z while the rings climb the outer wall.
    fn rings(rings: &[Vec<Point3<f32>>], segments: usize, closed_loop: bool) -> MeshBuilder {
        let mut b = MeshBuilder::default();
        let indices: Vec<Vec<u32>> = rings
            .iter()
            .map(|ring| ring.iter().map(|&p| b.vertex(p)).collect())
            .collect();
        let at = |ring: &Vec<u32>, j: usize| ring[if ring.len() == 1 { 0 } else { j % segments }];
        let count = indices.len();
        let bands = if closed_loop { count } else { count - 1 };
        for i in 0..bands {
            let (r0, r1) = (&indices[i], &indices[(i + 1) % count]);
            for j in 0..segments {
                let (a, b2, c, d) = (at(r0, j), at(r0, j + 1), at(r1, j + 1), at(r1, j));
                b.triangles.push([a, b2, c]);
                b.triangles.push([a, c, d]);
            }
        }
        b
    }
}

/// A solid of revolution about +z: `profile` is a list of (radius, z) points.
///
/// Walk the profile so that the solid lies to the right, e.g. from the bottom centre out, up the outer wall
/// and back to the axis at the top. A radius of 0 is a pole; a repeated point makes a sharp crease.
pub(crate) fn lathe(profile: &[[f32; 2]], segments: usize) -> MeshBuilder {
    let rings: Vec<Vec<Point3<f32>>> = profile
        .iter()
        .map(|&[r, z]| {
            if r <= 0.0 {
                vec![Point3::new(0.0, 0.0, z)]
            } else {
                (0..segments)
                    .map(|j| {
                        let a = std::f32::consts::TAU * j as f32 / segments as f32;
                        Point3::new(r * a.cos(), r * a.sin(), z)
                    })
                    .collect()
            }
        })
        .collect();
    MeshBuilder::rings(&rings, segments, false)
}

/// A closed cylinder of radius `r` from `z0` to `z1` about +z.
pub(crate) fn cylinder(r: f32, z0: f32, z1: f32, segments: usize) -> MeshBuilder {
    lathe(
        &[[0.0, z0], [r, z0], [r, z0], [r, z1], [r, z1], [0.0, z1]],
        segments,
    )
}

/// A box with the given half sizes, centred on the origin, each face with its own four vertices.
pub(crate) fn cuboid(half: [f32; 3]) -> MeshBuilder {
    let [hx, hy, hz] = half;
    let polygon = [[-hx, -hy], [hx, -hy], [hx, hy], [-hx, hy]];
    extrude(&polygon, -hz, hz)
}

/// A prism: the convex polygon (counter-clockwise in x–y) extruded from `z0` to `z1`.
pub(crate) fn extrude(polygon: &[[f32; 2]], z0: f32, z1: f32) -> MeshBuilder {
    let mut b = MeshBuilder::default();
    let n = polygon.len();
    let top: Vec<u32> = polygon
        .iter()
        .map(|&[x, y]| b.vertex(Point3::new(x, y, z1)))
        .collect();
    let bottom: Vec<u32> = polygon
        .iter()
        .map(|&[x, y]| b.vertex(Point3::new(x, y, z0)))
        .collect();
    for k in 1..n - 1 {
        b.triangles.push([top[0], top[k], top[k + 1]]);
        b.triangles.push([bottom[0], bottom[k + 1], bottom[k]]);
    }
    for k in 0..n {
        let ([x0, y0], [x1, y1]) = (polygon[k], polygon[(k + 1) % n]);
        let a = b.vertex(Point3::new(x0, y0, z0));
        let b1 = b.vertex(Point3::new(x1, y1, z0));
        let c = b.vertex(Point3::new(x1, y1, z1));
        let d = b.vertex(Point3::new(x0, y0, z1));
        b.triangles.push([a, b1, c]);
        b.triangles.push([a, c, d]);
    }
    b
}

/// A tube swept along `centres` with an elliptic cross-section of half sizes (`across`, `along_up`).
///
/// `up` fixes the roll of the cross-section; it must not be parallel to the path. An open path gets flat
/// end caps; a closed loop (`closed_loop`) joins its last ring to its first.
pub(crate) fn tube(
    centres: &[Point3<f32>],
    half_sizes: &[[f32; 2]],
    up: Vector3<f32>,
    segments: usize,
    closed_loop: bool,
) -> MeshBuilder {
    let n = centres.len();
    let ring = |i: usize| -> Vec<Point3<f32>> {
        let prev = if closed_loop {
            centres[(i + n - 1) % n]
        } else {
            centres[i.saturating_sub(1)]
        };
        let next = if closed_loop {
            centres[(i + 1) % n]
        } else {
            centres[(i + 1).min(n - 1)]
        };
        let tangent = (next - prev).normalize();
        // (side, lift, tangent) is right-handed, like (x, y, z) of the lathe.
        let lift = (up - tangent * up.dot(&tangent)).normalize();
        let side = lift.cross(&tangent);
        let [ha, hb] = half_sizes[i];
        (0..segments)
            .map(|j| {
                let a = std::f32::consts::TAU * j as f32 / segments as f32;
                centres[i] + side * (ha * a.cos()) + lift * (hb * a.sin())
            })
            .collect()
    };
    let mut rings: Vec<Vec<Point3<f32>>> = Vec::with_capacity(n + 4);
    if !closed_loop {
        rings.push(vec![centres[0]]);
        rings.push(ring(0));
    }
    rings.extend((0..n).map(ring));
    if !closed_loop {
        rings.push(ring(n - 1));
        rings.push(vec![centres[n - 1]]);
    }
    MeshBuilder::rings(&rings, segments, closed_loop)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn volume(b: MeshBuilder) -> f64 {
        b.finish().signed_volume()
    }

    #[test]
    fn primitives_enclose_their_volume_with_outward_faces() {
        let cyl = volume(cylinder(0.05, -0.1, 0.1, 64));
        let exact = std::f64::consts::PI * 0.05f64.powi(2) * 0.2;
        assert!(
            (cyl - exact).abs() < 0.01 * exact,
            "cylinder {cyl} vs {exact}"
        );
        let bx = volume(cuboid([0.1, 0.2, 0.3]));
        assert!((bx - 0.048).abs() < 1e-6, "box {bx}");
        let path: Vec<Point3<f32>> = (0..20)
            .map(|i| Point3::new(0.0, i as f32 * 0.01, 0.0))
            .collect();
        let tube_v = volume(tube(&path, &[[0.01, 0.01]; 20], Vector3::z(), 64, false));
        let exact = std::f64::consts::PI * 1e-4 * 0.19;
        assert!(
            (tube_v - exact).abs() < 0.01 * exact,
            "tube {tube_v} vs {exact}"
        );
        let mirrored = cuboid([0.1, 0.2, 0.3]).transformed(
            Matrix3::from_diagonal(&Vector3::new(-1.0, 1.0, 1.0)),
            Vector3::zeros(),
        );
        assert!(volume(mirrored) > 0.0);
    }

    #[test]
    fn surface_samples_lie_within_bounds() {
        use rand::SeedableRng;
        let mesh = cuboid([0.1, 0.2, 0.3]).finish();
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
        let pts = mesh.sample_surface(500, &mut rng);
        for p in &pts {
            let on_face = (p.x.abs() - 0.1).abs() < 1e-6
                || (p.y.abs() - 0.2).abs() < 1e-6
                || (p.z.abs() - 0.3).abs() < 1e-6;
            assert!(on_face, "{p:?} is not on the box surface");
        }
    }
}
