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
    let n = width * height;
    let camera = Pinhole::new(intrinsics.fx, intrinsics.fy, intrinsics.cx, intrinsics.cy);
    let mut zbuffer = ZBuffer::new(width, height);
    let mut label = vec![0u8; n];
    let mut vertmap = vec![0f32; 3 * n];
    let mut shade = vec![0f32; n];
    for object in objects {
        let Some(mesh) = object_mesh(object.class) else {
            continue;
        };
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
            if cam[a].dot(&(cam[b] - cam[a]).cross(&(cam[c] - cam[a]))) >= 0.0 {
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
            zbuffer.draw_triangle(
                Sampling::ImagePoints,
                [screen[a], screen[b], screen[c]],
                z,
                |f| {
                    let i = f.index;
                    label[i] = object.class.0;
                    for axis in 0..3 {
                        vertmap[3 * i + axis] = f.interpolate(m_over_z[axis]);
                    }
                    shade[i] = f.interpolate(b_over_z);
                },
            );
        }
    }
    let mut depth = zbuffer.into_depth();
    let mut color = vec![0u8; 3 * n];
    for i in 0..n {
        if label[i] == 0 {
            depth[i] = 0.0;
            continue;
        }
        let p = Point3::new(vertmap[3 * i], vertmap[3 * i + 1], vertmap[3 * i + 2]);
        let rgb = albedo(ClassId(label[i]), p);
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
}
