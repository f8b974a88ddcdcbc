//! Dense samples, sample weights, and the conversions between w, x, y, z arrays and nalgebra.

use nalgebra::{Quaternion, UnitQuaternion};

/// One raw network quaternion for one pixel, with that pixel's segmentation confidence.
///
/// The quaternion is stored as predicted, in w, x, y, z order and not normalised: its norm before
/// normalisation is the "norm weight" of the paper ("Aggregation of Dense Orientation Predictions").
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct DenseSample {
    /// The raw quaternion (w, x, y, z) predicted for the pixel.
    pub wxyz: [f32; 4],
    /// The segmentation confidence of the pixel for the object's class, used by segm. weights.
    pub seg_confidence: f32,
}

impl DenseSample {
    /// A sample from a raw quaternion (w, x, y, z) and a segmentation confidence.
    pub const fn new(wxyz: [f32; 4], seg_confidence: f32) -> Self {
        Self {
            wxyz,
            seg_confidence,
        }
    }

    /// The squared norm of the raw quaternion.
    #[inline(always)]
    pub fn norm_squared(&self) -> f32 {
        let [w, x, y, z] = self.wxyz;
        w * w + x * x + y * y + z * z
    }

    /// The norm of the raw quaternion before normalisation, the paper's norm weight.
    #[inline]
    pub fn norm_weight(&self) -> f32 {
        self.norm_squared().sqrt()
    }

    /// Whether the sample can be normalised: finite, with a non-zero norm whose square does not
    /// overflow. Aggregations skip every other sample.
    #[inline(always)]
    pub fn is_usable(&self) -> bool {
        is_usable_norm_squared(self.norm_squared())
    }
}

/// A squared norm in (0, ∞) belongs to a quaternion that can be normalised; NaN fails both tests.
#[inline(always)]
pub(crate) fn is_usable_norm_squared(norm_squared: f32) -> bool {
    norm_squared > 0.0 && norm_squared < f32::INFINITY
}

/// The sample weights compared in the paper (Table 1, "Prediction Averaging").
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Weighting {
    /// Every usable sample has weight 1 ("unit weights").
    Unit,
    /// The norm of the raw quaternion before normalisation ("norm weights"), the best in Table 1.
    Norm,
    /// The segmentation confidence of the pixel ("segm. weights").
    Segmentation,
}

impl Weighting {
    /// The weight of one sample, before the usability checks that aggregations apply.
    #[inline]
    pub fn weight_of(self, sample: &DenseSample) -> f32 {
        match self {
            Self::Unit => 1.0,
            Self::Norm => sample.norm_weight(),
            Self::Segmentation => sample.seg_confidence,
        }
    }
}

/// A weight that takes part in an aggregation: finite and positive; zero, negative and NaN weights do not.
#[inline(always)]
pub(crate) fn is_usable_weight(weight: f32) -> bool {
    weight > 0.0 && weight < f32::INFINITY
}

/// The unit quaternion of a (w, x, y, z) array, normalised; `None` when the array is not finite or is zero.
pub fn unit_quat_from_wxyz(wxyz: [f32; 4]) -> Option<UnitQuaternion<f32>> {
    let [w, x, y, z] = wxyz;
    let norm_squared = w * w + x * x + y * y + z * z;
    if !is_usable_norm_squared(norm_squared) {
        return None;
    }
    Some(UnitQuaternion::new_unchecked(
        Quaternion::new(w, x, y, z) / norm_squared.sqrt(),
    ))
}

/// The (w, x, y, z) array of a unit quaternion, exactly as stored (no hemisphere change).
pub fn wxyz_from_unit_quat(q: &UnitQuaternion<f32>) -> [f32; 4] {
    [q.w, q.i, q.j, q.k]
}

/// The angle in radians of the rotation that takes `a` to `b`, in [0, π]; `q` and `−q` are the same rotation.
///
/// It is computed as 4·atan2(‖a − s·b‖, ‖a + s·b‖) with s the sign of a·b, in f64, which stays accurate
/// for tiny angles where 2·acos(|a·b|) loses half of its digits.
pub fn angle_between(a: &UnitQuaternion<f32>, b: &UnitQuaternion<f32>) -> f32 {
    let a = wxyz_from_unit_quat(a).map(f64::from);
    let b = wxyz_from_unit_quat(b).map(f64::from);
    let dot: f64 = a.iter().zip(&b).map(|(p, q)| p * q).sum();
    let sign = if dot < 0.0 { -1.0 } else { 1.0 };
    let (mut diff, mut sum) = (0.0_f64, 0.0_f64);
    for (p, q) in a.iter().zip(&b) {
        diff += (p - sign * q).powi(2);
        sum += (p + sign * q).powi(2);
    }
    (4.0 * diff.sqrt().atan2(sum.sqrt())) as f32
}

/// The representative of a rotation in the hemisphere w ≥ 0, the convention of the training targets.
pub(crate) fn canonical(q: UnitQuaternion<f32>) -> UnitQuaternion<f32> {
    if q.w < 0.0 {
        UnitQuaternion::new_unchecked(-q.into_inner())
    } else {
        q
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn wxyz_round_trip_keeps_the_order() {
        let q = unit_quat_from_wxyz([0.5, -0.5, 0.5, 0.5]).unwrap();
        assert_eq!(wxyz_from_unit_quat(&q), [0.5, -0.5, 0.5, 0.5]);
        assert_eq!(q.quaternion().w, 0.5);
        assert_eq!(q.quaternion().i, -0.5);
    }

    #[test]
    fn unusable_arrays_have_no_unit_quaternion() {
        assert!(unit_quat_from_wxyz([0.0; 4]).is_none());
        assert!(unit_quat_from_wxyz([f32::NAN, 0.0, 0.0, 1.0]).is_none());
        assert!(unit_quat_from_wxyz([f32::INFINITY, 0.0, 0.0, 1.0]).is_none());
        assert!(unit_quat_from_wxyz([3e19, 0.0, 0.0, 0.0]).is_none());
    }

    #[test]
    fn angle_between_is_antipodal_invariant_and_accurate_when_small() {
        let a = UnitQuaternion::from_euler_angles(0.1, 0.2, 0.3);
        let b = a * UnitQuaternion::from_euler_angles(1e-4, 0.0, 0.0);
        let minus_b = UnitQuaternion::new_unchecked(-b.into_inner());
        assert!((angle_between(&a, &b) - 1e-4).abs() < 2e-6);
        assert!((angle_between(&a, &minus_b) - 1e-4).abs() < 2e-6);
        let c = a * UnitQuaternion::from_euler_angles(0.0, 0.0, 3.0);
        assert!((angle_between(&a, &c) - 3.0).abs() < 1e-5);
    }
}
