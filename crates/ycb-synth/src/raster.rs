//! The synthetic frames: the objects posed, culled and shaded, drawn by `mesh_raster` into
//! colour, depth, label and vertmap layers (perspective-correct model coordinates, Lambert plus
//! ambient shading).
//!
//! Pixel (u, v) samples the ray through the integer image point (u, v), the convention of K in
//! YCB-Video ([`Sampling::ImagePoints`]), so that back-projecting a pixel with its depth gives
//! exactly the surface point it shows.

use frames::{ClassId, Intrinsics};
use mesh_raster::{Pinhole, Sampling, ZBuffer};
use nalgebra::{Isometry3, Matrix3, Point3, Vector3};

use crate::mesh::Mesh;
use crate::objects::{albedo, object_mesh};

/// Triangles with a corner closer than this to the camera plane are skipped, in metres.
const NEAR_PLANE_M: f32 = 0.01;

/// Directional light with an ambient term, in the camera frame.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Light {
    /// Unit direction the light travels, in the camera frame (e.g. (0.3, 0.5, 1) normalised lights
    /// from the upper left behind the camera).
    pub direction_cam: Vector3<f32>,
    /// Brightness of faces turned away from the light, 0..=1.
    pub ambient: f32,
    /// Added brightness of a face lit head-on, 0..=1.
    pub diffuse: f32,
}

impl Light {
    /// A light from above and slightly left of the camera, the preset of the generator's first frame.
    pub fn headlight() -> Light {
        Light {
            direction_cam: Vector3::new(0.3, 0.5, 1.0).normalize(),
            ambient: 0.4,
            diffuse: 0.6,
        }
    }
}

/// One object to draw: its class and its pose `cam_from_obj` (x_cam = R·x_obj + t, metres).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ObjectPose {
    /// The object, 1..=21.
    pub class: ClassId,
    /// Model frame to camera frame.
    pub cam_from_obj: Isometry3<f64>,
}

/// The per-pixel layers of a rendered frame, row-major (`index = v·width + u`).
///
/// Background pixels have label 0, depth 0, colour 0 and vertmap 0.
#[derive(Clone, Debug, PartialEq)]
pub struct RenderedFrame {
    /// Width in pixels.
    pub width: usize,
    /// Height in pixels.
    pub height: usize,
    /// RGB8, three bytes per pixel.
    pub color: Vec<u8>,
    /// Camera-frame z of the visible surface in metres.
    pub depth_m: Vec<f32>,
    /// Class id of the visible object.
    pub label: Vec<u8>,
    /// Model-frame x, y, z of the visible surface point in metres, three floats per pixel.
    pub vertmap: Vec<f32>,
}

impl RenderedFrame {
    /// Number of pixels that show `class`.
    pub fn pixel_count(&self, class: ClassId) -> usize {
        self.label.iter().filter(|&&l| l == class.0).count()
    }
}

/// How a drawn mesh is coloured.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Paint<'a> {
    /// The stand-in's procedural texture ([`albedo`] of the class at the model point).
    StandIn(ClassId),
    /// One linear RGB colour (0..=1) per mesh vertex, interpolated across each triangle
    /// (a BOP model's vertex colours).
    PerVertex(&'a [[f32; 3]]),
}

/// One mesh to draw: the label its pixels get, the mesh, its colouring and its pose.
#[derive(Clone, Copy, Debug)]
pub struct Drawable<'a> {
    /// The label map's value for its pixels (the class or BOP object id; not 0).
    pub label: u8,
    /// The triangles, in the model frame in metres.
    pub mesh: &'a Mesh,
    /// How its pixels are coloured.
    pub paint: Paint<'a>,
    /// Whether triangles turned away from the camera are skipped: only for closed meshes
    /// wound counter-clockwise seen from outside, as the stand-ins are.
    pub cull_back_faces: bool,
    /// Model frame to camera frame.
    pub cam_from_obj: Isometry3<f64>,
}

/// Renders `objects` with mutual occlusion into a `width`×`height` frame.
///
/// Objects without a mesh (background, unknown ids) and triangles that reach behind the near plane
/// are skipped.
pub fn render_frame(
    objects: &[ObjectPose],
    intrinsics: &Intrinsics,
    width: usize,
    height: usize,
    light: &Light,
) -> RenderedFrame {
    let drawables: Vec<Drawable<'_>> = objects
        .iter()
        .filter_map(|object| {
            Some(Drawable {
                label: object.class.0,
                mesh: object_mesh(object.class)?,
                paint: Paint::StandIn(object.class),
                cull_back_faces: true,
                cam_from_obj: object.cam_from_obj,
            })
        })
        .collect();
    render_drawables(&drawables, intrinsics, width, height, light)
}

/// Renders meshes with mutual occlusion into a `width`×`height` frame: the nearest surface wins
/// each pixel, shaded by Lambert plus ambient light at the vertices.
pub fn render_drawables(
    objects: &[Drawable<'_>],
    intrinsics: &Intrinsics,
    width: usize,
    height: usize,
    light: &Light,
) -> RenderedFrame {
    let n = width * height;
    let camera = Pinhole::new(intrinsics.fx, intrinsics.fy, intrinsics.cx, intrinsics.cy);
    let mut zbuffer = ZBuffer::new(width, height);
    let mut label = vec![0u8; n];
    let mut vertmap = vec![0f32; 3 * n];
    let mut shade = vec![0f32; n];
    // Which drawable shows at each pixel (index + 1), and the interpolated vertex colours.
    let mut shown = vec![0u32; n];
    let mut vertex_rgb = vec![0f32; 3 * n];
    for (k, object) in objects.iter().enumerate() {
        let mesh = object.mesh;
        let rotation: Matrix3<f32> = object
            .cam_from_obj
            .rotation
            .to_rotation_matrix()
            .matrix()
            .cast();
        let translation: Vector3<f32> = object.cam_from_obj.translation.vector.cast();
        let cam: Vec<Vector3<f32>> = mesh
            .positions
            .iter()
            .map(|p| rotation * p.coords + translation)
            .collect();
        let brightness: Vec<f32> = mesh
            .normals
            .iter()
            .map(|nrm| {
                light.ambient
                    + light.diffuse * (-(rotation * nrm).dot(&light.direction_cam)).max(0.0)
            })
            .collect();
        let screen: Vec<[f32; 2]> = cam.iter().map(|p| camera.project_f32(p)).collect();
        for &[a, b, c] in &mesh.triangles {
            let (a, b, c) = (a as usize, b as usize, c as usize);
            if cam[a].z < NEAR_PLANE_M || cam[b].z < NEAR_PLANE_M || cam[c].z < NEAR_PLANE_M {
                continue;
            }
            // Back faces: the outward normal points away from the camera.
            if object.cull_back_faces
                && cam[a].dot(&(cam[b] - cam[a]).cross(&(cam[c] - cam[a]))) >= 0.0
            {
                continue;
            }
            let z = [cam[a].z, cam[b].z, cam[c].z];
            let inv_z = z.map(|d| 1.0 / d);
            // Attributes divided by depth interpolate linearly in screen space.
            let model = [mesh.positions[a], mesh.positions[b], mesh.positions[c]];
            let m_over_z: [[f32; 3]; 3] =
                [0, 1, 2].map(|axis| [0, 1, 2].map(|k| model[k].coords[axis] * inv_z[k]));
            let corner_brightness = [brightness[a], brightness[b], brightness[c]];
            let b_over_z: [f32; 3] = [0, 1, 2].map(|k| corner_brightness[k] * inv_z[k]);
            let rgb_over_z: Option<[[f32; 3]; 3]> = match object.paint {
                Paint::StandIn(_) => None,
                Paint::PerVertex(colours) => {
                    let corner = [colours[a], colours[b], colours[c]];
                    Some([0, 1, 2].map(|ch| [0, 1, 2].map(|k| corner[k][ch] * inv_z[k])))
                }
            };
            zbuffer.draw_triangle(
                Sampling::ImagePoints,
                [screen[a], screen[b], screen[c]],
                z,
                |f| {
                    let i = f.index;
                    label[i] = object.label;
                    shown[i] = k as u32 + 1;
                    for axis in 0..3 {
                        vertmap[3 * i + axis] = f.interpolate(m_over_z[axis]);
                    }
                    shade[i] = f.interpolate(b_over_z);
                    if let Some(rgb) = &rgb_over_z {
                        for ch in 0..3 {
                            vertex_rgb[3 * i + ch] = f.interpolate(rgb[ch]);
                        }
                    }
                },
            );
        }
    }
    let mut depth = zbuffer.into_depth();
    let mut color = vec![0u8; 3 * n];
    for i in 0..n {
        if shown[i] == 0 {
            depth[i] = 0.0;
            continue;
        }
        let rgb = match objects[shown[i] as usize - 1].paint {
            Paint::StandIn(class) => {
                let p = Point3::new(vertmap[3 * i], vertmap[3 * i + 1], vertmap[3 * i + 2]);
                albedo(class, p)
            }
            Paint::PerVertex(_) => [
                vertex_rgb[3 * i],
                vertex_rgb[3 * i + 1],
                vertex_rgb[3 * i + 2],
            ],
        };
        for k in 0..3 {
            color[3 * i + k] = (rgb[k] * shade[i] * 255.0).round().clamp(0.0, 255.0) as u8;
        }
    }
    RenderedFrame {
        width,
        height,
        color,
        depth_m: depth,
        label,
        vertmap,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Translation3, UnitQuaternion};

    #[test]
    fn a_box_seen_head_on_fills_its_projection_at_its_front_depth() {
        // The cracker box, 0.073 × 0.167 × 0.223 m, seen along its x axis from 1 m.
        let class = ClassId(2);
        let pose = Isometry3::from_parts(
            Translation3::new(0.0, 0.0, 1.0),
            UnitQuaternion::from_axis_angle(&Vector3::y_axis(), -std::f64::consts::FRAC_PI_2),
        );
        let k = ycb_data::ycb_first_camera(160, 120);
        let frame = render_frame(
            &[ObjectPose {
                class,
                cam_from_obj: pose,
            }],
            &k,
            160,
            120,
            &Light::headlight(),
        );
        let centre = 60 * 160 + 40;
        assert_eq!(frame.label[centre], 0, "pixel (40, 60) is left of the box");
        let (u, v) = (k.cx.round() as usize, k.cy.round() as usize);
        let i = v * 160 + u;
        assert_eq!(frame.label[i], 2);
        let front = 1.0 - 0.072948 / 2.0;
        assert!(
            (f64::from(frame.depth_m[i]) - front).abs() < 1e-4,
            "depth {}",
            frame.depth_m[i]
        );
        // The visible face spans 0.167 m × 0.223 m at the front depth.
        let expected = (0.167432 * k.fx / front) * (0.223122 * k.fy / front);
        let count = frame.pixel_count(class) as f64;
        assert!(
            (count - expected).abs() < 0.08 * expected,
            "{count} pixels vs {expected}"
        );
    }

    #[test]
    fn vertex_colours_interpolate_across_a_triangle_and_both_sides_draw_unculled() {
        // A triangle 1 m ahead, red, green and blue at its corners, wound clockwise as seen
        // from the camera: a back face, drawn only without culling.
        let mesh = Mesh::from_triangles(
            vec![
                Point3::new(-0.3, 0.2, 0.0),
                Point3::new(0.0, -0.3, 0.0),
                Point3::new(0.3, 0.2, 0.0),
            ],
            vec![[0, 1, 2]],
        );
        let colours = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];
        let k = ycb_data::ycb_first_camera(160, 120);
        let light = Light {
            direction_cam: Vector3::z(),
            ambient: 1.0,
            diffuse: 0.0,
        };
        let drawable = |cull_back_faces| Drawable {
            label: 7,
            mesh: &mesh,
            paint: Paint::PerVertex(&colours),
            cull_back_faces,
            cam_from_obj: Isometry3::translation(0.0, 0.0, 1.0),
        };
        let culled = render_drawables(&[drawable(true)], &k, 160, 120, &light);
        let drawn = render_drawables(&[drawable(false)], &k, 160, 120, &light);
        assert_eq!(culled.pixel_count(ClassId(7)), 0);
        assert!(drawn.pixel_count(ClassId(7)) > 500);
        // At the centroid the three colours mix equally (ambient light 1: no shading).
        let (u, v) = (
            k.cx.round() as usize,
            (k.cy + k.fy * (0.1 / 3.0) / 1.0).round() as usize,
        );
        let i = v * 160 + u;
        assert_eq!(drawn.label[i], 7);
        let rgb = &drawn.color[3 * i..3 * i + 3];
        for &c in rgb {
            assert!(
                (f64::from(c) - 85.0).abs() < 12.0,
                "centroid colour {rgb:?}"
            );
        }
        // Near the red corner, red dominates.
        let (u, v) = (
            (k.cx - k.fx * 0.25).round() as usize,
            (k.cy + k.fy * 0.17).round() as usize,
        );
        let near_red = &drawn.color[3 * (v * 160 + u)..3 * (v * 160 + u) + 3];
        assert!(
            near_red[0] > 180 && near_red[1] < 60 && near_red[2] < 60,
            "{near_red:?}"
        );
    }
}
