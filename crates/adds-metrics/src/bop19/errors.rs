//! MSSD and MSPD, bop_toolkit's `pose_error.mssd` and `pose_error.mspd`, and the BOP19 rules
//! around them in `eval_calc_errors.py` and `eval_calc_scores.py`.
//!
//! - MSSD (maximum symmetry-aware surface distance, millimetres):
//!   `min over S of max over points x of ‖(R̂x + t̂) − (R·(R_s x + t_s) + t)‖`.
//! - MSPD (maximum symmetry-aware projection distance, pixels): the same with both point sets
//!   projected by the camera matrix `K` (`misc.project_pts`: `P = K·[R|t]`, then `(P·x̃)` over
//!   its third coordinate).
//! - The shortcut of `eval_calc_errors.py`: when the bounding spheres of the two poses do not
//!   overlap, `‖t̂ − t‖ ≥ diameter`, the MSSD is `+∞` without looking at the points
//!   ([`mssd_bop19`]). It applies to MSSD only: MSPD is always computed (VSD has a shortcut of
//!   its own, on the projected spheres).
//! - Before thresholding (`eval_calc_scores.py`), MSSD is divided by the object diameter
//!   ([`normalise_mssd`]) and MSPD multiplied by `640 / image width` ([`normalise_mspd`]).
//!
//! Exactness: each point is transformed as `(R₀·x + R₁·y) + R₂·z + t`, distances are
//! `sqrt(dx² + dy² + dz²)` summed left to right, and the symmetric ground-truth pose is
//! `R·R_s`, `R·t_s + t`, as numpy evaluates them; numpy's BLAS may fuse multiply-adds, so
//! values agree with bop_toolkit to a few ulps (far inside 1e-9 relative), not always to the bit.
//! The maximum over points is taken on squared distances and the square root once: `sqrt` is
//! correctly rounded and monotone, so this is the same value. A symmetry is abandoned as soon as
//! its running maximum exceeds the best value so far, which cannot change the minimum. NaN
//! follows Python: a NaN distance makes that symmetry's error NaN, and `min` keeps the first
//! value that no later one is below.

use super::symmetry::{SymmetryTransform, mat_mat, mat_vec};
use nalgebra::{Matrix3, Vector3};
use rayon::prelude::*;

/// bop_toolkit's reference image width for MSPD (`640.0 / im_width` in `eval_calc_scores.py`).
pub const MSPD_REFERENCE_WIDTH_PX: f64 = 640.0;

/// `R·p + t` for every point, into `out` (cleared first).
fn transform_into(r: &Matrix3<f64>, t: &Vector3<f64>, pts: &[[f64; 3]], out: &mut Vec<[f64; 3]>) {
    out.clear();
    out.extend(pts.iter().map(|p| transform(r, t, p)));
}

#[inline(always)]
fn transform(r: &Matrix3<f64>, t: &Vector3<f64>, p: &[f64; 3]) -> [f64; 3] {
    [
        r[(0, 0)] * p[0] + r[(0, 1)] * p[1] + r[(0, 2)] * p[2] + t.x,
        r[(1, 0)] * p[0] + r[(1, 1)] * p[1] + r[(1, 2)] * p[2] + t.y,
        r[(2, 0)] * p[0] + r[(2, 1)] * p[1] + r[(2, 2)] * p[2] + t.z,
    ]
}

/// `P = K·[R|t]` (3×4, row-major), entries summed left to right.
fn projection(k: &Matrix3<f64>, r: &Matrix3<f64>, t: &Vector3<f64>) -> [[f64; 4]; 3] {
    let m = |row: usize, col: usize| if col < 3 { r[(row, col)] } else { t[row] };
    let mut p = [[0.0; 4]; 3];
    for (i, prow) in p.iter_mut().enumerate() {
        for (j, v) in prow.iter_mut().enumerate() {
            *v = k[(i, 0)] * m(0, j) + k[(i, 1)] * m(1, j) + k[(i, 2)] * m(2, j);
        }
    }
    p
}

/// `misc.project_pts` for one point: `(P·[x, y, z, 1]ᵀ)` over its third coordinate.
#[inline(always)]
fn project(p: &[[f64; 4]; 3], x: &[f64; 3]) -> [f64; 2] {
    let h = |row: &[f64; 4]| row[0] * x[0] + row[1] * x[1] + row[2] * x[2] + row[3];
    let z = h(&p[2]);
    [h(&p[0]) / z, h(&p[1]) / z]
}

fn project_into(p: &[[f64; 4]; 3], pts: &[[f64; 3]], out: &mut Vec<[f64; 2]>) {
    out.clear();
    out.extend(pts.iter().map(|x| project(p, x)));
}

/// The largest squared distance of one symmetry, or `None` once it exceeds `bound` (the
/// symmetry cannot lower the minimum then). NaN propagates.
#[inline(always)]
fn max_sq<T: Copy, F: Fn(usize, T) -> f64>(
    items: impl Iterator<Item = T>,
    sq: F,
    bound: f64,
) -> Option<f64> {
    let mut m = f64::NEG_INFINITY;
    for (i, item) in items.enumerate() {
        let d = sq(i, item);
        if d > m || d.is_nan() {
            m = d;
            if d.is_nan() {
                return Some(f64::NAN);
            }
            if d > bound {
                return None;
            }
        }
    }
    Some(m)
}

/// Python's `min(es)` over the symmetries, with the early exit; `per_sym(s, bound)` returns the
/// squared error of symmetry `s`, or `None` if it exceeds `bound`.
fn min_over_syms(
    syms: &[SymmetryTransform],
    mut per_sym: impl FnMut(&SymmetryTransform, f64) -> Option<f64>,
) -> f64 {
    let mut best: Option<f64> = None;
    for sym in syms {
        match best {
            None => best = per_sym(sym, f64::INFINITY),
            // Nothing is below NaN: Python's min keeps it.
            Some(b) if b.is_nan() => break,
            Some(b) => {
                if let Some(e) = per_sym(sym, b)
                    && e < b
                {
                    best = Some(e);
                }
            }
        }
    }
    // `syms` is never empty here (the callers check).
    best.map_or(f64::NAN, f64::sqrt)
}

fn mssd_with(
    pts_est: &[[f64; 3]],
    r_gt: &Matrix3<f64>,
    t_gt: &Vector3<f64>,
    pts: &[[f64; 3]],
    syms: &[SymmetryTransform],
) -> f64 {
    if pts.is_empty() {
        return f64::NAN;
    }
    min_over_syms(syms, |sym, bound| {
        let r = mat_mat(r_gt, &sym.r);
        let t = mat_vec(r_gt, &sym.t) + t_gt;
        max_sq(
            pts.iter(),
            |i, p| {
                let g = transform(&r, &t, p);
                let e = &pts_est[i];
                let (dx, dy, dz) = (e[0] - g[0], e[1] - g[1], e[2] - g[2]);
                dx * dx + dy * dy + dz * dz
            },
            bound,
        )
    })
}

fn mspd_with(
    proj_est: &[[f64; 2]],
    r_gt: &Matrix3<f64>,
    t_gt: &Vector3<f64>,
    k: &Matrix3<f64>,
    pts: &[[f64; 3]],
    syms: &[SymmetryTransform],
) -> f64 {
    if pts.is_empty() {
        return f64::NAN;
    }
    min_over_syms(syms, |sym, bound| {
        let r = mat_mat(r_gt, &sym.r);
        let t = mat_vec(r_gt, &sym.t) + t_gt;
        let p = projection(k, &r, &t);
        max_sq(
            pts.iter(),
            |i, x| {
                let g = project(&p, x);
                let e = &proj_est[i];
                let (dx, dy) = (e[0] - g[0], e[1] - g[1]);
                dx * dx + dy * dy
            },
            bound,
        )
    })
}

/// MSSD in millimetres, exactly `pose_error.mssd(R_e, t_e, R_g, t_g, pts, syms)`.
///
/// `pts` are the model points in millimetres (bop_toolkit uses all vertices of the
/// `models_eval` mesh), `syms` the model's [`symmetry_transformations`](super::symmetry_transformations)
/// (at least the identity). No translation shortcut: see [`mssd_bop19`]. NaN for an empty point
/// set or an empty `syms` (bop_toolkit raises on both).
pub fn mssd(
    r_est: &Matrix3<f64>,
    t_est: &Vector3<f64>,
    r_gt: &Matrix3<f64>,
    t_gt: &Vector3<f64>,
    pts: &[[f64; 3]],
    syms: &[SymmetryTransform],
) -> f64 {
    if syms.is_empty() {
        return f64::NAN;
    }
    let mut pts_est = Vec::with_capacity(pts.len());
    transform_into(r_est, t_est, pts, &mut pts_est);
    mssd_with(&pts_est, r_gt, t_gt, pts, syms)
}

/// MSPD in pixels, exactly `pose_error.mspd(R_e, t_e, R_g, t_g, K, pts, syms)`, with `k` the
/// 3×3 intrinsic matrix (`cam_K`). NaN for an empty point set or an empty `syms`.
pub fn mspd(
    r_est: &Matrix3<f64>,
    t_est: &Vector3<f64>,
    r_gt: &Matrix3<f64>,
    t_gt: &Vector3<f64>,
    k: &Matrix3<f64>,
    pts: &[[f64; 3]],
    syms: &[SymmetryTransform],
) -> f64 {
    if syms.is_empty() {
        return f64::NAN;
    }
    let mut proj_est = Vec::with_capacity(pts.len());
    project_into(&projection(k, r_est, t_est), pts, &mut proj_est);
    mspd_with(&proj_est, r_gt, t_gt, k, pts, syms)
}

/// `eval_calc_errors.py`'s bounding-sphere test for MSSD (and AD/ADD/ADI):
/// `‖t̂ − t‖ < diameter`. When it fails, the error is `+∞`.
pub fn spheres_overlap(t_est: &Vector3<f64>, t_gt: &Vector3<f64>, diameter_mm: f64) -> bool {
    let d = t_est - t_gt;
    (d.x * d.x + d.y * d.y + d.z * d.z).sqrt() < diameter_mm
}

/// The MSSD that `eval_calc_errors.py` stores: `+∞` when `‖t̂ − t‖ ≥ diameter`
/// ([`spheres_overlap`] fails), else [`mssd`].
pub fn mssd_bop19(
    r_est: &Matrix3<f64>,
    t_est: &Vector3<f64>,
    r_gt: &Matrix3<f64>,
    t_gt: &Vector3<f64>,
    model: &EvalModel,
) -> f64 {
    if spheres_overlap(t_est, t_gt, model.diameter_mm) {
        mssd(r_est, t_est, r_gt, t_gt, &model.points, &model.symmetries)
    } else {
        f64::INFINITY
    }
}

/// An MSSD in millimetres as `eval_calc_scores.py` thresholds it: `e / diameter`.
pub fn normalise_mssd(mssd_mm: f64, diameter_mm: f64) -> f64 {
    mssd_mm / diameter_mm
}

/// An MSPD in pixels as `eval_calc_scores.py` thresholds it: `(640 / im_width) · e`.
pub fn normalise_mspd(mspd_px: f64, im_width_px: f64) -> f64 {
    (MSPD_REFERENCE_WIDTH_PX / im_width_px) * mspd_px
}

/// What MSSD and MSPD need of one object model.
#[derive(Debug, Clone, PartialEq)]
pub struct EvalModel {
    /// Model points in millimetres: every vertex of the `models_eval` mesh, in file order.
    pub points: Vec<[f64; 3]>,
    /// The model's [`symmetry_transformations`](super::symmetry_transformations), identity first.
    pub symmetries: Vec<SymmetryTransform>,
    /// `diameter` of `models_info.json` (of `models_eval`), millimetres.
    pub diameter_mm: f64,
}

/// One estimate against one ground-truth pose of the same object, for [`pose_errors_batch`].
#[derive(Debug, Clone, Copy)]
pub struct ErrorJob<'a> {
    /// The object's model.
    pub model: &'a EvalModel,
    /// Estimated rotation (`R` of the results CSV).
    pub r_est: Matrix3<f64>,
    /// Estimated translation in millimetres.
    pub t_est: Vector3<f64>,
    /// Ground-truth rotation (`cam_R_m2c`).
    pub r_gt: Matrix3<f64>,
    /// Ground-truth translation in millimetres (`cam_t_m2c`).
    pub t_gt: Vector3<f64>,
    /// The image's intrinsic matrix (`cam_K`).
    pub k: Matrix3<f64>,
}

/// The two BOP19 point-based errors of one [`ErrorJob`], before normalisation.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PoseErrors {
    /// [`mssd_bop19`]: millimetres, `+∞` when the bounding spheres do not overlap.
    pub mssd_mm: f64,
    /// [`mspd`]: pixels.
    pub mspd_px: f64,
}

/// MSSD (with the sphere shortcut, [`mssd_bop19`]) and MSPD of many jobs, in parallel (rayon),
/// in job order. Each worker reuses its point buffers across jobs; the values are those of
/// [`mssd_bop19`] and [`mspd`] bit for bit.
pub fn pose_errors_batch(jobs: &[ErrorJob<'_>]) -> Vec<PoseErrors> {
    jobs.par_iter()
        .map_init(
            || (Vec::new(), Vec::new()),
            |(pts_buf, proj_buf), job| {
                let m = job.model;
                let (pts, syms) = (&m.points[..], &m.symmetries[..]);
                if syms.is_empty() {
                    return PoseErrors {
                        mssd_mm: f64::NAN,
                        mspd_px: f64::NAN,
                    };
                }
                let mssd_mm = if spheres_overlap(&job.t_est, &job.t_gt, m.diameter_mm) {
                    transform_into(&job.r_est, &job.t_est, pts, pts_buf);
                    mssd_with(pts_buf, &job.r_gt, &job.t_gt, pts, syms)
                } else {
                    f64::INFINITY
                };
                project_into(&projection(&job.k, &job.r_est, &job.t_est), pts, proj_buf);
                let mspd_px = mspd_with(proj_buf, &job.r_gt, &job.t_gt, &job.k, pts, syms);
                PoseErrors { mssd_mm, mspd_px }
            },
        )
        .collect()
}
