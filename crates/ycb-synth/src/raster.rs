//! A small CPU triangle rasterizer with a z-buffer: pinhole projection, perspective-correct
//! interpolation of model coordinates, and Lambert plus ambient shading.
//!
//! Pixel (u, v) samples the ray through the integer image point (u, v), the convention of K in
//! YCB-Video, so that back-projecting a pixel with its depth gives exactly the surface point it shows.

use nalgebra::{Isometry3, Matrix3, Point3, Vector3};
use ycb_data::ClassId;
pub use ycb_data::Intrinsics;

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
    let mut depth = vec![f32::INFINITY; n];
    let mut label = vec![0u8; n];
    let mut vertmap = vec![0f32; 3 * n];
    let mut shade = vec![0f32; n];
    let mut target = Target {
        width,
        height,
        depth: &mut depth,
        label: &mut label,
        vertmap: &mut vertmap,
        shade: &mut shade,
    };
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
        let screen: Vec<[f32; 2]> = cam
            .iter()
            .map(|p| {
                [
                    (intrinsics.fx as f32) * p.x / p.z + intrinsics.cx as f32,
                    (intrinsics.fy as f32) * p.y / p.z + intrinsics.cy as f32,
                ]
            })
            .collect();
        for &[a, b, c] in &mesh.triangles {
            let (a, b, c) = (a as usize, b as usize, c as usize);
            if cam[a].z < NEAR_PLANE_M || cam[b].z < NEAR_PLANE_M || cam[c].z < NEAR_PLANE_M {
                continue;
            }
            // Back faces: the outward normal points away from the camera.
            if cam[a].dot(&(cam[b] - cam[a]).cross(&(cam[c] - cam[a]))) >= 0.0 {
                continue;
            }
            target.triangle(
                [screen[a], screen[b], screen[c]],
                [cam[a].z, cam[b].z, cam[c].z],
                [mesh.positions[a], mesh.positions[b], mesh.positions[c]],
                [brightness[a], brightness[b], brightness[c]],
                object.class.0,
            );
        }
    }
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

/// The z-buffered layers triangles are drawn into.
struct Target<'a> {
    width: usize,
    height: usize,
    depth: &'a mut [f32],
    label: &'a mut [u8],
    vertmap: &'a mut [f32],
    shade: &'a mut [f32],
}

fn edge(a: [f32; 2], b: [f32; 2], p: [f32; 2]) -> f32 {
    (b[0] - a[0]) * (p[1] - a[1]) - (b[1] - a[1]) * (p[0] - a[0])
}

impl Target<'_> {
    /// Draws one triangle given its screen corners, camera depths, model points and brightness.
    fn triangle(
        &mut self,
        s: [[f32; 2]; 3],
        z: [f32; 3],
        model: [Point3<f32>; 3],
        brightness: [f32; 3],
        class: u8,
    ) {
        let area = edge(s[0], s[1], s[2]);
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
        // Attributes divided by depth interpolate linearly in screen space.
        let m_over_z: [Vector3<f32>; 3] = [0, 1, 2].map(|k| model[k].coords * inv_z[k]);
        let b_over_z: [f32; 3] = [0, 1, 2].map(|k| brightness[k] * inv_z[k]);
        for v in (min_v as usize)..=(max_v as usize) {
            let pv = v as f32;
            for u in (min_u as usize)..=(max_u as usize) {
                let p = [u as f32, pv];
                let l0 = edge(s[1], s[2], p) * inv_area;
                let l1 = edge(s[2], s[0], p) * inv_area;
                let l2 = edge(s[0], s[1], p) * inv_area;
                if l0 < 0.0 || l1 < 0.0 || l2 < 0.0 {
                    continue;
                }
                let iz = l0 * inv_z[0] + l1 * inv_z[1] + l2 * inv_z[2];
                let depth = 1.0 / iz;
                let i = v * self.width + u;
                if depth >= self.depth[i] {
                    continue;
                }
                self.depth[i] = depth;
                self.label[i] = class;
                let m = (m_over_z[0] * l0 + m_over_z[1] * l1 + m_over_z[2] * l2) * depth;
                self.vertmap[3 * i..3 * i + 3].copy_from_slice(m.as_slice());
                self.shade[i] = (b_over_z[0] * l0 + b_over_z[1] * l1 + b_over_z[2] * l2) * depth;
            }
        }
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
        let k = Intrinsics::ycb_first_camera(160, 120);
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
