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
//! Exactness: numpy computes `R·p` (and `K·[R|t]`, `P·x̃`, `R·R_s`) with BLAS, whose x86-64
//! kernels (OpenBLAS's, in the wheels bop_toolkit runs on) accumulate each entry with fused
//! multiply-adds in ascending k: `fma(a₂, b₂, fma(a₁, b₁, a₀·b₀))`. This module does the same
//! (`f64::mul_add`, hardware FMA where the CPU has it, else the exact software fallback), then
//! adds `t` and forms `sqrt(dx² + dy² + dz²)` left to right as numpy does; on the LM-O sample
//! every finite MSSD and MSPD equals bop_toolkit's bit for bit. A numpy on another BLAS may
//! differ from these values by an ulp or so. The maximum over points is taken on squared
//! distances and the square root once: `sqrt` is correctly rounded and monotone, so this is the
//! same value. A symmetry is abandoned as soon as its running maximum exceeds the best value so
//! far, which cannot change the minimum. NaN follows Python: a NaN distance makes that
//! symmetry's error NaN, and `min` keeps the first value that no later one is below.

use super::symmetry::{SymmetryTransform, mat_mat, mat_vec};
use nalgebra::{Matrix3, Vector3};
use rayon::prelude::*;

/// bop_toolkit's reference image width for MSPD (`640.0 / im_width` in `eval_calc_scores.py`).
pub const MSPD_REFERENCE_WIDTH_PX: f64 = 640.0;

type Rows3 = [[f64; 3]; 3];
type Rows34 = [[f64; 4]; 3];

fn rows(r: &Matrix3<f64>) -> Rows3 {
    [
        [r[(0, 0)], r[(0, 1)], r[(0, 2)]],
        [r[(1, 0)], r[(1, 1)], r[(1, 2)]],
        [r[(2, 0)], r[(2, 1)], r[(2, 2)]],
    ]
}

/// One entry of a BLAS dgemm: `fma(a₂, b₂, fma(a₁, b₁, a₀·b₀))`, the accumulation order of
/// OpenBLAS's x86-64 kernels that numpy's matmul calls.
#[inline(always)]
fn dot3(a: &[f64; 3], b0: f64, b1: f64, b2: f64) -> f64 {
    a[2].mul_add(b2, a[1].mul_add(b1, a[0] * b0))
}

/// `R·p + t` (`misc.transform_pts_Rt`: the matmul, then numpy's addition).
#[inline(always)]
fn transform(r: &Rows3, t: &[f64; 3], p: &[f64; 3]) -> [f64; 3] {
    [
        dot3(&r[0], p[0], p[1], p[2]) + t[0],
        dot3(&r[1], p[0], p[1], p[2]) + t[1],
        dot3(&r[2], p[0], p[1], p[2]) + t[2],
    ]
}

/// `P = K·[R|t]` (3×4), as the dgemm computes it.
#[inline(always)]
fn projection(k: &Rows3, r: &Rows3, t: &[f64; 3]) -> Rows34 {
    let mut p = [[0.0; 4]; 3];
    for (i, prow) in p.iter_mut().enumerate() {
        for (j, v) in prow.iter_mut().enumerate() {
            *v = if j < 3 {
                dot3(&k[i], r[0][j], r[1][j], r[2][j])
            } else {
                dot3(&k[i], t[0], t[1], t[2])
            };
        }
    }
    p
}

/// `misc.project_pts` for one point: `P·[x, y, z, 1]ᵀ` (a dgemm with k = 4), over its third
/// coordinate.
#[inline(always)]
fn project(p: &Rows34, x: &[f64; 3]) -> [f64; 2] {
    let z = dot4h(&p[2], x);
    [dot4h(&p[0], x) / z, dot4h(&p[1], x) / z]
}

/// `row · [x, y, z, 1]`: the fourth fused step `fma(row₃, 1, acc)` is a plain addition.
#[inline(always)]
fn dot4h(row: &[f64; 4], x: &[f64; 3]) -> f64 {
    dot3(&[row[0], row[1], row[2]], x[0], x[1], x[2]) + row[3]
}

/// The symmetric ground-truth pose `(R·R_s, R·t_s + t)`.
#[inline(always)]
fn sym_pose(
    r_gt: &Matrix3<f64>,
    t_gt: &Vector3<f64>,
    sym: &SymmetryTransform,
) -> (Rows3, [f64; 3]) {
    let t = mat_vec(r_gt, &sym.t) + t_gt;
    (rows(&mat_mat(r_gt, &sym.r)), [t.x, t.y, t.z])
}

/// Python's `min(es)` over the symmetries, fed one symmetry at a time, on squared errors.
struct MinOverSyms {
    best: Option<f64>,
}

impl MinOverSyms {
    /// The bound above which a symmetry cannot lower the minimum; `None` when nothing can any
    /// more (the first value was NaN: nothing is below NaN, Python's `min` keeps it).
    #[inline(always)]
    fn bound(&self) -> Option<f64> {
        match self.best {
            None => Some(f64::INFINITY),
            Some(b) if b.is_nan() => None,
            Some(b) => Some(b),
        }
    }

    /// One symmetry's squared error, `None` if it was abandoned above the bound.
    #[inline(always)]
    fn offer(&mut self, e: Option<f64>) {
        match (self.best, e) {
            (None, e) => self.best = e,
            (Some(b), Some(e)) if e < b => self.best = Some(e),
            _ => {}
        }
    }

    fn error(&self) -> f64 {
        // `syms` is never empty here (the callers check), so `best` is set.
        self.best.map_or(f64::NAN, f64::sqrt)
    }
}

/// Notes the squared distance `d` in the running maximum `m`; `Err` once the symmetry is
/// decided: `Err(None)` above `bound` (abandoned), `Err(Some(NaN))` for a NaN (numpy's `max`
/// propagates it).
#[inline(always)]
fn note(m: &mut f64, d: f64, bound: f64) -> Result<(), Option<f64>> {
    if d > *m {
        *m = d;
        if d > bound {
            return Err(None);
        }
    } else if d.is_nan() {
        return Err(Some(f64::NAN));
    }
    Ok(())
}

#[inline(always)]
fn mssd_impl(
    r_est: &Matrix3<f64>,
    t_est: &Vector3<f64>,
    r_gt: &Matrix3<f64>,
    t_gt: &Vector3<f64>,
    pts: &[[f64; 3]],
    syms: &[SymmetryTransform],
    pts_est: &mut Vec<[f64; 3]>,
) -> f64 {
    if syms.is_empty() || pts.is_empty() {
        return f64::NAN;
    }
    let (re, te) = (rows(r_est), [t_est.x, t_est.y, t_est.z]);
    pts_est.clear();
    for p in pts {
        pts_est.push(transform(&re, &te, p));
    }
    let mut min = MinOverSyms { best: None };
    for sym in syms {
        let Some(bound) = min.bound() else { break };
        let (r, t) = sym_pose(r_gt, t_gt, sym);
        let mut m = f64::NEG_INFINITY;
        let mut decided = Ok(());
        for (p, e) in pts.iter().zip(pts_est.iter()) {
            let g = transform(&r, &t, p);
            let (dx, dy, dz) = (e[0] - g[0], e[1] - g[1], e[2] - g[2]);
            decided = note(&mut m, dx * dx + dy * dy + dz * dz, bound);
            if decided.is_err() {
                break;
            }
        }
        min.offer(decided.map_or_else(|e| e, |()| Some(m)));
    }
    min.error()
}

#[inline(always)]
#[allow(
    clippy::too_many_arguments,
    reason = "the private kernel behind `mspd`"
)]
fn mspd_impl(
    r_est: &Matrix3<f64>,
    t_est: &Vector3<f64>,
    r_gt: &Matrix3<f64>,
    t_gt: &Vector3<f64>,
    k: &Matrix3<f64>,
    pts: &[[f64; 3]],
    syms: &[SymmetryTransform],
    proj_est: &mut Vec<[f64; 2]>,
) -> f64 {
    if syms.is_empty() || pts.is_empty() {
        return f64::NAN;
    }
    let k = rows(k);
    let p_est = projection(&k, &rows(r_est), &[t_est.x, t_est.y, t_est.z]);
    proj_est.clear();
    for x in pts {
        proj_est.push(project(&p_est, x));
    }
    let mut min = MinOverSyms { best: None };
    for sym in syms {
        let Some(bound) = min.bound() else { break };
        let (r, t) = sym_pose(r_gt, t_gt, sym);
        let p = projection(&k, &r, &t);
        let mut m = f64::NEG_INFINITY;
        let mut decided = Ok(());
        for (x, e) in pts.iter().zip(proj_est.iter()) {
            let g = project(&p, x);
            let (dx, dy) = (e[0] - g[0], e[1] - g[1]);
            decided = note(&mut m, dx * dx + dy * dy, bound);
            if decided.is_err() {
                break;
            }
        }
        min.offer(decided.map_or_else(|e| e, |()| Some(m)));
    }
    min.error()
}

#[inline(always)]
fn job_impl(
    job: &ErrorJob<'_>,
    pts_buf: &mut Vec<[f64; 3]>,
    proj_buf: &mut Vec<[f64; 2]>,
) -> PoseErrors {
    let m = job.model;
    let mssd_mm = if spheres_overlap(&job.t_est, &job.t_gt, m.diameter_mm) {
        mssd_impl(
            &job.r_est,
            &job.t_est,
            &job.r_gt,
            &job.t_gt,
            &m.points,
            &m.symmetries,
            pts_buf,
        )
    } else {
        f64::INFINITY
    };
    let mspd_px = mspd_impl(
        &job.r_est,
        &job.t_est,
        &job.r_gt,
        &job.t_gt,
        &job.k,
        &m.points,
        &m.symmetries,
        proj_buf,
    );
    PoseErrors { mssd_mm, mspd_px }
}

/// The kernels compiled with hardware FMA: `mul_add` is exact either way, only faster here.
#[cfg(target_arch = "x86_64")]
mod fma {
    use super::{ErrorJob, PoseErrors, SymmetryTransform, job_impl, mspd_impl, mssd_impl};
    use nalgebra::{Matrix3, Vector3};

    pub(super) fn available() -> bool {
        std::is_x86_feature_detected!("fma")
    }

    #[target_feature(enable = "fma")]
    pub(super) fn mssd(
        r_est: &Matrix3<f64>,
        t_est: &Vector3<f64>,
        r_gt: &Matrix3<f64>,
        t_gt: &Vector3<f64>,
        pts: &[[f64; 3]],
        syms: &[SymmetryTransform],
        buf: &mut Vec<[f64; 3]>,
    ) -> f64 {
        mssd_impl(r_est, t_est, r_gt, t_gt, pts, syms, buf)
    }

    #[target_feature(enable = "fma")]
    #[allow(
        clippy::too_many_arguments,
        reason = "the private kernel behind `mspd`"
    )]
    pub(super) fn mspd(
        r_est: &Matrix3<f64>,
        t_est: &Vector3<f64>,
        r_gt: &Matrix3<f64>,
        t_gt: &Vector3<f64>,
        k: &Matrix3<f64>,
        pts: &[[f64; 3]],
        syms: &[SymmetryTransform],
        buf: &mut Vec<[f64; 2]>,
    ) -> f64 {
        mspd_impl(r_est, t_est, r_gt, t_gt, k, pts, syms, buf)
    }

    #[target_feature(enable = "fma")]
    pub(super) fn job(
        job: &ErrorJob<'_>,
        pts_buf: &mut Vec<[f64; 3]>,
        proj_buf: &mut Vec<[f64; 2]>,
    ) -> PoseErrors {
        job_impl(job, pts_buf, proj_buf)
    }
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
    let mut buf = Vec::with_capacity(pts.len());
    #[cfg(target_arch = "x86_64")]
    if fma::available() {
        // SAFETY: the CPU has FMA, checked just above.
        return unsafe { fma::mssd(r_est, t_est, r_gt, t_gt, pts, syms, &mut buf) };
    }
    mssd_impl(r_est, t_est, r_gt, t_gt, pts, syms, &mut buf)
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
    let mut buf = Vec::with_capacity(pts.len());
    #[cfg(target_arch = "x86_64")]
    if fma::available() {
        // SAFETY: the CPU has FMA, checked just above.
        return unsafe { fma::mspd(r_est, t_est, r_gt, t_gt, k, pts, syms, &mut buf) };
    }
    mspd_impl(r_est, t_est, r_gt, t_gt, k, pts, syms, &mut buf)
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
    #[cfg(target_arch = "x86_64")]
    let use_fma = fma::available();
    jobs.par_iter()
        .map_init(
            || (Vec::new(), Vec::new()),
            |(pts_buf, proj_buf), job| {
                #[cfg(target_arch = "x86_64")]
                if use_fma {
                    // SAFETY: the CPU has FMA, checked before the loop.
                    return unsafe { fma::job(job, pts_buf, proj_buf) };
                }
                job_impl(job, pts_buf, proj_buf)
            },
        )
        .collect()
}
