//! Shared proptest strategies and helpers: clusters of raw samples around a rotation.

use nalgebra::{UnitQuaternion, Vector3};
use proptest::prelude::*;
use quat_agg::{DenseSample, wxyz_from_unit_quat};

/// Any rotation, from an axis-angle vector of length up to about 5 rad.
pub(crate) fn rotation() -> impl Strategy<Value = UnitQuaternion<f32>> {
    prop::array::uniform3(-3.0_f32..3.0).prop_map(|v| UnitQuaternion::new(Vector3::from(v)))
}

/// A raw sample of rotation `q`: scaled by `norm` and negated when `flip`.
pub(crate) fn raw(
    q: &UnitQuaternion<f32>,
    norm: f32,
    flip: bool,
    seg_confidence: f32,
) -> DenseSample {
    let sign = if flip { -norm } else { norm };
    DenseSample::new(wxyz_from_unit_quat(q).map(|c| c * sign), seg_confidence)
}

/// Between 1 and 40 raw samples within about 0.5 rad of a random centre, with random signs, norms and
/// confidences. The spread keeps the largest eigenvalue of the Markley matrix well separated.
pub(crate) fn cluster() -> impl Strategy<Value = Vec<DenseSample>> {
    let member = (
        prop::array::uniform3(-0.3_f32..0.3),
        0.2_f32..2.0,
        any::<bool>(),
        0.05_f32..1.0,
    );
    (rotation(), prop::collection::vec(member, 1..40)).prop_map(|(centre, members)| {
        members
            .into_iter()
            .map(|(noise, norm, flip, confidence)| {
                let q = centre * UnitQuaternion::new(Vector3::from(noise));
                raw(&q, norm, flip, confidence)
            })
            .collect()
    })
}

/// The smallest angle between two rotations, through nalgebra, which treats q and −q alike.
pub(crate) fn angle(a: &UnitQuaternion<f32>, b: &UnitQuaternion<f32>) -> f32 {
    quat_agg::angle_between(a, b)
}
