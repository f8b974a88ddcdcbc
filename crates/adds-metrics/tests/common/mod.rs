//! Shared fixtures: synthetic model point sets and poses.

use adds_metrics::ModelPoints;
use nalgebra::{Isometry3, Point3, Translation3, UnitQuaternion, Vector3};

/// Points on the surface of an axis-aligned box with the given full extents (m), centred at 0.
pub(crate) fn box_points(extents: [f32; 3], per_face_side: usize) -> Vec<Point3<f32>> {
    let half = [extents[0] / 2.0, extents[1] / 2.0, extents[2] / 2.0];
    let mut points = Vec::new();
    let steps = per_face_side.max(2);
    let lerp = |k: usize, h: f32| -h + 2.0 * h * k as f32 / (steps - 1) as f32;
    for axis in 0..3 {
        let (a, b) = ((axis + 1) % 3, (axis + 2) % 3);
        for sign in [-1.0f32, 1.0] {
            for i in 0..steps {
                for j in 0..steps {
                    let mut p = [0.0f32; 3];
                    p[axis] = sign * half[axis];
                    p[a] = lerp(i, half[a]);
                    p[b] = lerp(j, half[b]);
                    points.push(Point3::new(p[0], p[1], p[2]));
                }
            }
        }
    }
    points
}

/// A ring of `n` points at radius `r` in the plane z = `z`, at angles 2πk/n.
pub(crate) fn ring(n: usize, r: f32, z: f32) -> Vec<Point3<f32>> {
    (0..n)
        .map(|k| {
            let a = std::f32::consts::TAU * k as f32 / n as f32;
            Point3::new(r * a.cos(), r * a.sin(), z)
        })
        .collect()
}

/// A box model with `per_face_side`² points per face.
pub(crate) fn box_model(extents: [f32; 3], per_face_side: usize) -> ModelPoints {
    ModelPoints::new(&box_points(extents, per_face_side)).expect("fixture points are finite")
}

/// A pose from a rotation vector (rad) and a translation (m).
pub(crate) fn pose(axis_angle: [f32; 3], t: [f32; 3]) -> Isometry3<f32> {
    Isometry3::from_parts(
        Translation3::new(t[0], t[1], t[2]),
        UnitQuaternion::from_scaled_axis(Vector3::new(axis_angle[0], axis_angle[1], axis_angle[2])),
    )
}
