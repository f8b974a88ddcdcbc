//! Shared helpers: a tiny two-object frame's annotations and label map, built in memory.

use frames::{ClassId, FrameMeta};
use nalgebra::{Matrix3, Matrix3x4, Rotation3, Vector3};

/// Frame size of the tiny frames.
pub(crate) const TINY_W: u32 = 16;
pub(crate) const TINY_H: u32 = 12;

/// A two-object meta with non-trivial rotations whose centres lie inside the tiny frame.
pub(crate) fn tiny_meta(seed: usize) -> FrameMeta {
    let intrinsic_matrix = Matrix3::new(20.0, 0.0, 7.5, 0.0, 20.0, 5.5, 0.0, 0.0, 1.0);
    let translations = [Vector3::new(-0.1, 0.02, 0.8), Vector3::new(0.1, 0.02, 0.8)];
    let poses = translations
        .iter()
        .enumerate()
        .map(|(k, t)| {
            let r = Rotation3::from_scaled_axis(
                Vector3::new(1.0, 2.0, 0.5 + k as f64).normalize() * (0.3 + k as f64),
            );
            let mut m = Matrix3x4::zeros();
            m.fixed_view_mut::<3, 3>(0, 0).copy_from(r.matrix());
            m.fixed_view_mut::<3, 1>(0, 3).copy_from(t);
            m
        })
        .collect();
    let center = translations
        .iter()
        .map(|t| {
            let c = intrinsic_matrix * t / t.z;
            [c.x, c.y]
        })
        .collect();
    FrameMeta {
        cls_indexes: vec![
            ClassId((seed % 21 + 1) as u8),
            ClassId(((seed + 7) % 21 + 1) as u8),
        ],
        poses,
        center,
        intrinsic_matrix,
    }
}

/// The label of a tiny frame: class `classes[0]` in the left block, `classes[1]` in the right one.
pub(crate) fn tiny_label(meta: &FrameMeta) -> Vec<u8> {
    (0..TINY_H)
        .flat_map(|v| (0..TINY_W).map(move |u| (u, v)))
        .map(|(u, v)| {
            if (3..9).contains(&v) && (2..7).contains(&u) {
                meta.cls_indexes[0].0
            } else if (4..10).contains(&v) && (9..14).contains(&u) && meta.cls_indexes.len() > 1 {
                meta.cls_indexes[1].0
            } else {
                0
            }
        })
        .collect()
}
