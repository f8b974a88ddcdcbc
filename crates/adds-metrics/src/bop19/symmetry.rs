//! Symmetry transformations of an object model, as bop_toolkit's
//! `misc.get_symmetry_transformations` builds them.
//!
//! Each transformation `S = (R_s, t_s)` maps the model onto itself (`x ↦ R_s·x + t_s`); MSSD and
//! MSPD take the minimum of their error over the set. The set starts with the identity, then
//! lists the discrete symmetries of `models_info.json` (`symmetries_discrete`, 4×4 row-major
//! matrices). A continuous symmetry (`symmetries_continuous`: an axis and an offset, millimetres)
//! is discretised into `ceil(π / max_sym_disc_step)` rotations about the axis — 315 for BOP19's
//! `max_sym_disc_step = 0.01`, the same for every object: bop_toolkit derives the step from "the
//! vertex furthest from the axis moves at most `max_sym_disc_step · diameter`", and the diameter
//! cancels (`(π·d) / (step·d)`). When continuous symmetries exist, every discrete one (the
//! identity included) is composed with every discretised continuous one, discrete-major:
//! `R = R_c·R_d`, `t = R_c·t_d + t_c`; the discrete ones alone do not appear in the set then.
//!
//! The arithmetic follows bop_toolkit's order (`transform.rotation_matrix`, then the products,
//! fused in ascending k as numpy's BLAS accumulates them; see [`errors`](super::errors)), so that
//! the transformations agree with numpy's to the last bit in the usual case (no continuous
//! symmetry, or an axis along a coordinate axis), and within an ulp or two otherwise.

use nalgebra::{Matrix3, Matrix4, Vector3};
use std::f64::consts::PI;

/// bop_toolkit's `max_sym_disc_step` for BOP19 (`eval_bop19_pose.py`): a fraction of the diameter.
pub const MAX_SYM_DISC_STEP: f64 = 0.01;

/// One symmetry transformation `x ↦ r·x + t` of a model (millimetres).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SymmetryTransform {
    /// Rotation part.
    pub r: Matrix3<f64>,
    /// Translation part in millimetres.
    pub t: Vector3<f64>,
}

impl SymmetryTransform {
    /// The identity transformation, first in every set.
    pub fn identity() -> Self {
        Self {
            r: Matrix3::identity(),
            t: Vector3::zeros(),
        }
    }
}

/// A continuous rotational symmetry of `models_info.json`: rotations about `axis` through
/// `offset` (millimetres).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ContinuousSymmetry {
    /// Direction of the axis; it need not be unit length (it is normalised as bop_toolkit does).
    pub axis: Vector3<f64>,
    /// A point on the axis, millimetres.
    pub offset: Vector3<f64>,
}

/// How many rotations a continuous symmetry is discretised into: `ceil(π / max_sym_disc_step)`
/// (315 for [`MAX_SYM_DISC_STEP`]).
///
/// # Panics
///
/// If `max_sym_disc_step` is not positive and finite or the count does not fit `usize`.
pub fn continuous_step_count(max_sym_disc_step: f64) -> usize {
    assert!(
        max_sym_disc_step.is_finite() && max_sym_disc_step > 0.0,
        "max_sym_disc_step must be positive and finite, got {max_sym_disc_step}"
    );
    let count = (PI / max_sym_disc_step).ceil();
    assert!(
        count <= 1e9,
        "max_sym_disc_step {max_sym_disc_step} gives {count} rotations"
    );
    // In range by the assertion; `ceil` of a positive value is a non-negative integer.
    #[allow(
        clippy::cast_possible_truncation,
        clippy::cast_sign_loss,
        reason = "checked above"
    )]
    let count = count as usize;
    count
}

/// The symmetry transformations of one model, exactly as `misc.get_symmetry_transformations`
/// (see the module documentation for the order).
///
/// `discrete` are the 4×4 matrices of `symmetries_discrete` (rotation in the upper-left 3×3,
/// translation in millimetres in the last column; the last row is ignored), `continuous` the
/// entries of `symmetries_continuous`. The result has `1 + discrete.len()` entries without
/// continuous symmetries, else `(1 + discrete.len()) · continuous.len() · steps` with
/// `steps = continuous_step_count(max_sym_disc_step)`.
///
/// # Panics
///
/// As [`continuous_step_count`] when `continuous` is not empty.
pub fn symmetry_transformations(
    discrete: &[Matrix4<f64>],
    continuous: &[ContinuousSymmetry],
    max_sym_disc_step: f64,
) -> Vec<SymmetryTransform> {
    let mut trans_disc = Vec::with_capacity(1 + discrete.len());
    trans_disc.push(SymmetryTransform::identity());
    trans_disc.extend(discrete.iter().map(|m| SymmetryTransform {
        r: m.fixed_view::<3, 3>(0, 0).into_owned(),
        t: Vector3::new(m[(0, 3)], m[(1, 3)], m[(2, 3)]),
    }));

    if continuous.is_empty() {
        return trans_disc;
    }
    let steps = continuous_step_count(max_sym_disc_step);
    // Python: `2.0 * np.pi / discrete_steps_count` (float times float, then over an int).
    #[allow(clippy::cast_precision_loss, reason = "steps ≤ 1e9 is exact in f64")]
    let step = 2.0 * PI / steps as f64;
    let mut trans_cont = Vec::with_capacity(continuous.len() * steps);
    for sym in continuous {
        for i in 0..steps {
            #[allow(clippy::cast_precision_loss, reason = "i < 1e9 is exact in f64")]
            let r = rotation_matrix(i as f64 * step, &sym.axis);
            // `-R.dot(offset) + offset`.
            let t = -mat_vec(&r, &sym.offset) + sym.offset;
            trans_cont.push(SymmetryTransform { r, t });
        }
    }

    let mut trans = Vec::with_capacity(trans_disc.len() * trans_cont.len());
    for d in &trans_disc {
        for c in &trans_cont {
            trans.push(SymmetryTransform {
                r: mat_mat(&c.r, &d.r),
                t: mat_vec(&c.r, &d.t) + c.t,
            });
        }
    }
    trans
}

/// `transform.rotation_matrix(angle, direction)[:3, :3]` (Gohlke's transformations.py), in its
/// order of operations: `diag(cos) + outer(d, d)·(1 − cos) + skew(d·sin)` with `d` the unit axis.
fn rotation_matrix(angle: f64, direction: &Vector3<f64>) -> Matrix3<f64> {
    let sina = angle.sin();
    let cosa = angle.cos();
    // `unit_vector`: data /= math.sqrt(numpy.dot(data, data)).
    let len =
        (direction.x * direction.x + direction.y * direction.y + direction.z * direction.z).sqrt();
    let d = [direction.x / len, direction.y / len, direction.z / len];
    let one_minus = 1.0 - cosa;
    let mut r = [[0.0f64; 3]; 3];
    for (i, row) in r.iter_mut().enumerate() {
        for (j, v) in row.iter_mut().enumerate() {
            let diag = if i == j { cosa } else { 0.0 };
            *v = diag + d[i] * d[j] * one_minus;
        }
    }
    let s = [d[0] * sina, d[1] * sina, d[2] * sina];
    // R += [[0, -s2, s1], [s2, 0, -s0], [-s1, s0, 0]]; adding the zeros changes no value.
    r[0][1] += -s[2];
    r[0][2] += s[1];
    r[1][0] += s[2];
    r[1][2] += -s[0];
    r[2][0] += -s[1];
    r[2][1] += s[0];
    Matrix3::new(
        r[0][0], r[0][1], r[0][2], r[1][0], r[1][1], r[1][2], r[2][0], r[2][1], r[2][2],
    )
}

/// `a·b` as a BLAS dgemm accumulates each entry: `fma(a₂, b₂, fma(a₁, b₁, a₀·b₀))`.
pub(crate) fn mat_mat(a: &Matrix3<f64>, b: &Matrix3<f64>) -> Matrix3<f64> {
    Matrix3::from_fn(|i, j| {
        a[(i, 2)].mul_add(
            b[(2, j)],
            a[(i, 1)].mul_add(b[(1, j)], a[(i, 0)] * b[(0, j)]),
        )
    })
}

/// `a·v`, each entry accumulated as in [`mat_mat`].
pub(crate) fn mat_vec(a: &Matrix3<f64>, v: &Vector3<f64>) -> Vector3<f64> {
    Vector3::from_fn(|i, _| a[(i, 2)].mul_add(v.z, a[(i, 1)].mul_add(v.y, a[(i, 0)] * v.x)))
}
