//! `FrameMeta`, the annotations every dataset format gives a frame, in full f64 precision, and
//! the pose conversions they need.

use nalgebra::{
    Isometry3, Matrix3, Matrix3x4, Point2, Rotation3, Translation3, UnitQuaternion, Vector3,
};

use crate::objects::ClassId;

/// The annotations of one frame that every format has (YCB-Video's `-meta.mat` holds more; its
/// reader keeps the rest).
///
/// The object vectors (`cls_indexes`, `poses`, `center`) have one entry per object, in the same order.
#[derive(Clone, Debug, PartialEq)]
pub struct FrameMeta {
    /// Object classes (1..=N, the dataset's [`ObjectSet`](crate::ObjectSet) order), named after
    /// YCB-Video's `cls_indexes`.
    pub cls_indexes: Vec<ClassId>,
    /// `cam_from_obj` as `[R | t]` in metres (x_cam = R·x_obj + t).
    pub poses: Vec<Matrix3x4<f64>>,
    /// Pixel (x, y) = (u, v) projection of each model origin.
    pub center: Vec<[f64; 2]>,
    /// The camera matrix K of this frame (3×3).
    pub intrinsic_matrix: Matrix3<f64>,
}

impl FrameMeta {
    /// Number of annotated objects.
    pub fn num_objects(&self) -> usize {
        self.cls_indexes.len()
    }

    /// The position of `class_id` in the object list (the first, should a class repeat).
    pub fn object_index(&self, class_id: ClassId) -> Option<usize> {
        self.cls_indexes.iter().position(|c| *c == class_id)
    }

    /// Object `k`'s pose as an isometry; the rotation is the nearest rotation to the stored 3×3 block.
    pub fn cam_from_obj(&self, k: usize) -> Option<Isometry3<f64>> {
        self.poses.get(k).map(isometry_from_matrix)
    }

    /// Object `k`'s translation in metres.
    pub fn translation_m(&self, k: usize) -> Option<Vector3<f64>> {
        self.poses
            .get(k)
            .map(|p| p.fixed_view::<3, 1>(0, 3).into_owned())
    }

    /// Object `k`'s projected centre in pixels.
    pub fn center_px(&self, k: usize) -> Option<Point2<f64>> {
        self.center.get(k).map(|c| Point2::new(c[0], c[1]))
    }

    /// Focal lengths and principal point `(fx, fy, cx, cy)` of K.
    pub fn fx_fy_cx_cy(&self) -> [f64; 4] {
        let k = &self.intrinsic_matrix;
        [k[(0, 0)], k[(1, 1)], k[(0, 2)], k[(1, 2)]]
    }
}

/// The isometry of a `[R | t]` matrix; R is projected onto the nearest rotation first, so that
/// slightly non-orthonormal annotations still give a proper rotation.
pub fn isometry_from_matrix(m: &Matrix3x4<f64>) -> Isometry3<f64> {
    let r: Matrix3<f64> = m.fixed_view::<3, 3>(0, 0).into_owned();
    let rotation = nearest_rotation(&r);
    let t = m.fixed_view::<3, 1>(0, 3).into_owned();
    Isometry3::from_parts(
        Translation3::from(t),
        UnitQuaternion::from_rotation_matrix(&rotation),
    )
}

/// The rotation nearest to `m` in the Frobenius norm (U·diag(1, 1, det)·Vᵀ of its SVD).
pub fn nearest_rotation(m: &Matrix3<f64>) -> Rotation3<f64> {
    let svd = m.svd(true, true);
    match (svd.u, svd.v_t) {
        (Some(u), Some(v_t)) => {
            let d = (u * v_t).determinant().signum();
            let fix = Matrix3::from_diagonal(&Vector3::new(1.0, 1.0, d));
            Rotation3::from_matrix_unchecked(u * fix * v_t)
        }
        // Both factors were requested, so this arm is never reached; identity keeps it total.
        _ => Rotation3::identity(),
    }
}

/// The `[R | t]` matrix of an isometry.
pub fn matrix_from_isometry(iso: &Isometry3<f64>) -> Matrix3x4<f64> {
    let mut m = Matrix3x4::zeros();
    m.fixed_view_mut::<3, 3>(0, 0)
        .copy_from(iso.rotation.to_rotation_matrix().matrix());
    m.fixed_view_mut::<3, 1>(0, 3)
        .copy_from(&iso.translation.vector);
    m
}

/// The quaternion (w, x, y, z) of a rotation with w ≥ 0, the hemisphere of the training targets.
pub fn wxyz_from_rotation(q: &UnitQuaternion<f64>) -> [f64; 4] {
    let (w, x, y, z) = (q.w, q.i, q.j, q.k);
    if w < 0.0 {
        [-w, -x, -y, -z]
    } else {
        [w, x, y, z]
    }
}
