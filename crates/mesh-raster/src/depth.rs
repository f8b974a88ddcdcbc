//! Depth images of a mesh at a pose, drawn as bop_toolkit's OpenGL renderers draw them for VSD.
//!
//! bop_toolkit (`renderer_vispy.py`) builds its projection from K (`_calc_calib_proj`, window
//! coordinates y-down), sets the near and far planes to the extremes of the model's bounding box
//! in the camera frame, culls nothing, keeps the nearest fragment (`GL_LESS`) and turns the
//! z-buffer back into camera-frame z, 0 where nothing was drawn. Its window coordinates are
//! exactly the image points of K, sampled at pixel centres with OpenGL's fill rule, which is
//! [`Sampling::PixelCentres`](crate::Sampling::PixelCentres). The near and far planes never cut a triangle, since every vertex
//! lies in the bounding box; they only fail when the box reaches behind the camera, a case this
//! renderer handles by leaving out the triangles with a corner at z ≤ 0.

use nalgebra::{Matrix3, Point3, Vector3};

use crate::zbuffer::snap;
use crate::{Pinhole, ZBuffer};

/// What can be wrong with a mesh.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum MeshError {
    /// A face names a vertex the mesh does not have.
    #[error("face {face} names vertex {index}, but the mesh has {vertices} vertices")]
    FaceIndexOutOfRange {
        /// Position of the face.
        face: usize,
        /// The vertex index it names.
        index: u32,
        /// Vertices in the mesh.
        vertices: usize,
    },
    /// A vertex has a NaN or infinite coordinate.
    #[error("vertex {index} is not finite: {point:?}")]
    NonFiniteVertex {
        /// Position of the vertex.
        index: usize,
        /// Its coordinates.
        point: [f32; 3],
    },
}

/// A triangle mesh in its model frame, with every face's indices checked once.
#[derive(Clone, Debug, PartialEq)]
pub struct Mesh {
    vertices: Vec<Point3<f32>>,
    faces: Vec<[u32; 3]>,
}

impl Mesh {
    /// A mesh from its vertices (any length unit; depths come out in the same unit) and its
    /// triangles as vertex indices.
    pub fn new(vertices: Vec<Point3<f32>>, faces: Vec<[u32; 3]>) -> Result<Mesh, MeshError> {
        if let Some(index) = vertices
            .iter()
            .position(|p| !p.coords.iter().all(|c| c.is_finite()))
        {
            return Err(MeshError::NonFiniteVertex {
                index,
                point: vertices[index].coords.into(),
            });
        }
        for (face, f) in faces.iter().enumerate() {
            if let Some(&index) = f.iter().find(|&&i| i as usize >= vertices.len()) {
                return Err(MeshError::FaceIndexOutOfRange {
                    face,
                    index,
                    vertices: vertices.len(),
                });
            }
        }
        Ok(Mesh { vertices, faces })
    }

    /// The vertices in the model frame.
    pub fn vertices(&self) -> &[Point3<f32>] {
        &self.vertices
    }

    /// The triangles, as indices into [`Mesh::vertices`].
    pub fn faces(&self) -> &[[u32; 3]] {
        &self.faces
    }
}

/// A rendered depth image, row-major, 0 where the mesh does not cover the pixel, with the buffers
/// [`render_depth`] reuses from one call to the next.
#[derive(Clone, Debug)]
pub struct DepthMap {
    depth: Vec<f32>,
    zbuffer: ZBuffer,
    /// Bounding rectangle `[u0, v0, u1, v1]` (inclusive) of the pixels the last render drew.
    drawn: Option<[usize; 4]>,
    /// Per vertex of the last mesh: snapped image point and 1/z, `None` if not drawable.
    corners: Vec<Option<([i64; 2], f64)>>,
}

impl DepthMap {
    /// An empty `width`×`height` image.
    pub fn new(width: usize, height: usize) -> DepthMap {
        DepthMap {
            depth: vec![0.0; width * height],
            zbuffer: ZBuffer::new(width, height),
            drawn: None,
            corners: Vec::new(),
        }
    }

    /// Width in pixels.
    pub fn width(&self) -> usize {
        self.zbuffer.width()
    }

    /// Height in pixels.
    pub fn height(&self) -> usize {
        self.zbuffer.height()
    }

    /// Camera-frame z of the visible surface per pixel (`v·width + u`), 0 where there is none.
    pub fn depth(&self) -> &[f32] {
        &self.depth
    }

    /// Number of pixels the mesh covers.
    pub fn covered_pixels(&self) -> usize {
        self.depth.iter().filter(|&&d| d > 0.0).count()
    }
}

/// Renders the depth of `mesh` posed by x_cam = `rotation`·x + `translation` (the rotation is used
/// as given, not re-orthonormalised) seen by `camera`, replacing the contents of `out`.
///
/// The sampling is [`Sampling::PixelCentres`](crate::Sampling::PixelCentres), OpenGL's, as bop_toolkit renders for VSD; depths
/// are in the unit of the mesh and the translation.
pub fn render_depth(
    mesh: &Mesh,
    rotation: &Matrix3<f64>,
    translation: &Vector3<f64>,
    camera: &Pinhole,
    out: &mut DepthMap,
) {
    let width = out.width();
    if let Some([u0, v0, u1, v1]) = out.drawn.take() {
        for v in v0..=v1 {
            out.depth[v * width + u0..=v * width + u1].fill(0.0);
        }
        out.zbuffer.clear_rows(v0, v1, u0, u1);
    }

    // Per vertex: its snapped image point and 1/z, or `None` behind the camera or far off.
    out.corners.clear();
    out.corners.extend(mesh.vertices.iter().map(|p| {
        let cam = rotation * p.coords.cast::<f64>() + translation;
        if cam.z.is_nan() || cam.z <= 0.0 {
            return None;
        }
        // One reciprocal per vertex: fx·x·(1/z) + cx rather than fx·x/z + cx.
        let inv_z = 1.0 / cam.z;
        let image = [
            camera.fx * cam.x * inv_z + camera.cx,
            camera.fy * cam.y * inv_z + camera.cy,
        ];
        snap(image).map(|s| (s, inv_z))
    }));

    let corners = &out.corners;
    let mut drawn = [usize::MAX, usize::MAX, 0, 0];
    for &[a, b, c] in &mesh.faces {
        // Indices were checked by `Mesh::new`.
        let (Some(a), Some(b), Some(c)) = (
            corners[a as usize],
            corners[b as usize],
            corners[c as usize],
        ) else {
            continue;
        };
        out.zbuffer
            .draw_snapped([a.0, b.0, c.0], [a.1, b.1, c.1], |f| {
                drawn[0] = drawn[0].min(f.u);
                drawn[1] = drawn[1].min(f.v);
                drawn[2] = drawn[2].max(f.u);
                drawn[3] = drawn[3].max(f.v);
            });
    }
    if drawn[0] == usize::MAX {
        return;
    }
    let [u0, v0, u1, v1] = drawn;
    let zbuffer = out.zbuffer.depth();
    for v in v0..=v1 {
        let row = v * width + u0..=v * width + u1;
        for (d, &zb) in out.depth[row.clone()].iter_mut().zip(&zbuffer[row]) {
            if zb.is_finite() {
                *d = zb;
            }
        }
    }
    out.drawn = Some(drawn);
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A cube of side `s` centred on the model origin, twelve outward-wound triangles.
    fn cube(s: f32) -> Mesh {
        let h = s / 2.0;
        let vertices = (0..8)
            .map(|i| {
                let c = |bit: u32| if i & (1 << bit) != 0 { h } else { -h };
                Point3::new(c(0), c(1), c(2))
            })
            .collect();
        let quads = [
            [0, 2, 3, 1],
            [4, 5, 7, 6],
            [0, 1, 5, 4],
            [2, 6, 7, 3],
            [0, 4, 6, 2],
            [1, 3, 7, 5],
        ];
        let faces = quads
            .iter()
            .flat_map(|q| [[q[0], q[1], q[2]], [q[0], q[2], q[3]]])
            .collect();
        Mesh::new(vertices, faces).expect("a valid cube")
    }

    #[test]
    fn a_cube_seen_head_on_shows_its_front_face_at_pixel_centres() {
        // Side 100 at 1000 in front of a camera with f = 500: the front face (z = 950) spans
        // ±26.3 pixels around the principal point (40, 30), so it covers the pixels whose centre
        // (u + ½, v + ½) lies within.
        let camera = Pinhole::new(500.0, 500.0, 40.0, 30.0);
        let mut out = DepthMap::new(80, 60);
        render_depth(
            &cube(100.0),
            &Matrix3::identity(),
            &Vector3::new(0.0, 0.0, 1000.0),
            &camera,
            &mut out,
        );
        let half = 50.0 * 500.0 / 950.0;
        let inside = |c: f64, x: f64| x + 0.5 >= c - half && x + 0.5 < c + half;
        for v in 0..60 {
            for u in 0..80 {
                let d = out.depth()[v * 80 + u];
                if inside(40.0, u as f64) && inside(30.0, v as f64) {
                    assert!((d - 950.0).abs() < 1e-3, "({u}, {v}): {d}");
                } else {
                    assert_eq!(d, 0.0, "({u}, {v})");
                }
            }
        }
        // A second render over the first leaves nothing of it behind.
        render_depth(
            &cube(100.0),
            &Matrix3::identity(),
            &Vector3::new(300.0, 0.0, 1000.0),
            &camera,
            &mut out,
        );
        assert_eq!(out.covered_pixels(), 0);
    }

    #[test]
    fn bad_meshes_are_named() {
        let p = Point3::new(0.0, 0.0, 0.0);
        assert_eq!(
            Mesh::new(vec![p; 3], vec![[0, 1, 3]]),
            Err(MeshError::FaceIndexOutOfRange {
                face: 0,
                index: 3,
                vertices: 3
            })
        );
        assert!(matches!(
            Mesh::new(vec![p, Point3::new(f32::NAN, 0.0, 0.0)], vec![]),
            Err(MeshError::NonFiniteVertex { index: 1, .. })
        ));
    }

    #[test]
    fn triangles_reaching_behind_the_camera_are_left_out() {
        // The cube's centre 20 in front of the camera: its front face and the four sides reach
        // behind it and are left out; its back face (z = 70) fills the whole image.
        let camera = Pinhole::new(500.0, 500.0, 40.0, 30.0);
        let mut out = DepthMap::new(80, 60);
        render_depth(
            &cube(100.0),
            &Matrix3::identity(),
            &Vector3::new(0.0, 0.0, 20.0),
            &camera,
            &mut out,
        );
        assert!(out.depth().iter().all(|&d| (d - 70.0).abs() < 1e-4));
    }
}
