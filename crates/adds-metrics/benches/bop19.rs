//! Benchmarks of the BOP19 errors: one MSSD and one MSPD on an LM-O-sized model, the continuous
//! symmetry case (315 rotations), and a whole LM-O results file's worth of (estimate, ground
//! truth) pairs through `pose_errors_batch`.

use adds_metrics::bop19::{
    ContinuousSymmetry, ErrorJob, EvalModel, MAX_SYM_DISC_STEP, mspd, mssd, pose_errors_batch,
    symmetry_transformations,
};
use criterion::{BenchmarkId, Criterion};
use nalgebra::{Matrix3, Matrix4, Rotation3, Vector3};
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use std::hint::black_box;

/// Vertices of LM-O's eight `models_eval` meshes (objects 1, 5, 6, 8, 9, 10, 11, 12).
const LMO_VERTICES: [usize; 8] = [2825, 9342, 4671, 10215, 3529, 7862, 3417, 6910];
/// Evaluated (estimate, ground truth) pairs of the megapose LM-O results file (BOP19 targets).
const LMO_PAIRS: usize = 1205;
/// LM-O's camera.
fn lmo_k() -> Matrix3<f64> {
    Matrix3::new(
        572.4114, 0.0, 325.2611, 0.0, 573.57043, 242.04899, 0.0, 0.0, 1.0,
    )
}

fn surface_points(rng: &mut StdRng, half_mm: [f64; 3], n: usize) -> Vec<[f64; 3]> {
    (0..n)
        .map(|_| {
            let axis = rng.random_range(0..3);
            let mut p = [0.0; 3];
            for (k, c) in p.iter_mut().enumerate() {
                *c = rng.random_range(-half_mm[k]..half_mm[k]);
            }
            p[axis] = if rng.random_bool(0.5) {
                half_mm[axis]
            } else {
                -half_mm[axis]
            };
            p
        })
        .collect()
}

fn rotation(rng: &mut StdRng, max_rad: f64) -> Matrix3<f64> {
    let v = Vector3::new(
        rng.random_range(-max_rad..max_rad),
        rng.random_range(-max_rad..max_rad),
        rng.random_range(-max_rad..max_rad),
    );
    Rotation3::new(v).into_inner()
}

fn half_turn_z() -> Matrix4<f64> {
    Matrix4::new(
        -1.0, 0.0, 0.0, 0.0, 0.0, -1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0,
    )
}

/// An estimate about 10 mm and 10° off (a typical BOP error), in front of an LM-O camera.
fn pose_pair(rng: &mut StdRng) -> (Matrix3<f64>, Vector3<f64>, Matrix3<f64>, Vector3<f64>) {
    let r_gt = rotation(rng, 3.0);
    let t_gt = Vector3::new(
        rng.random_range(-150.0..150.0),
        rng.random_range(-100.0..100.0),
        rng.random_range(700.0..1200.0),
    );
    let r_est = r_gt * rotation(rng, 0.1);
    let t_est = t_gt
        + Vector3::new(
            rng.random_range(-10.0..10.0),
            rng.random_range(-10.0..10.0),
            rng.random_range(-20.0..20.0),
        );
    (r_est, t_est, r_gt, t_gt)
}

pub(crate) fn bench_bop19(c: &mut Criterion) {
    let mut rng = StdRng::seed_from_u64(19);
    let n = 5000;
    let pts = surface_points(&mut rng, [50.0, 40.0, 45.0], n);
    let discrete = symmetry_transformations(&[half_turn_z()], &[], MAX_SYM_DISC_STEP);
    let axis = ContinuousSymmetry {
        axis: Vector3::z(),
        offset: Vector3::zeros(),
    };
    let continuous = symmetry_transformations(&[], &[axis], MAX_SYM_DISC_STEP);
    let (r_e, t_e, r_g, t_g) = pose_pair(&mut rng);
    let k = lmo_k();

    let mut group = c.benchmark_group("bop19");
    group.bench_function(BenchmarkId::new("mssd", n), |b| {
        b.iter(|| mssd(&r_e, &t_e, &r_g, &t_g, black_box(&pts), &discrete))
    });
    group.bench_function(BenchmarkId::new("mspd", n), |b| {
        b.iter(|| mspd(&r_e, &t_e, &r_g, &t_g, &k, black_box(&pts), &discrete))
    });
    // bop_toolkit's slow case: 315 symmetries, most abandoned after a few points.
    group.bench_function(BenchmarkId::new("mssd_continuous_315", n), |b| {
        b.iter(|| mssd(&r_e, &t_e, &r_g, &t_g, black_box(&pts), &continuous))
    });
    group.bench_function(BenchmarkId::new("mspd_continuous_315", n), |b| {
        b.iter(|| mspd(&r_e, &t_e, &r_g, &t_g, &k, black_box(&pts), &continuous))
    });

    // A whole LM-O results file: 1,205 pairs over the eight models, two of them with a
    // discrete symmetry (objects 10 and 11), MSSD and MSPD each.
    let models: Vec<EvalModel> = LMO_VERTICES
        .iter()
        .enumerate()
        .map(|(i, &n)| EvalModel {
            points: surface_points(&mut rng, [50.0, 40.0, 45.0], n),
            symmetries: if i == 5 || i == 6 {
                discrete.clone()
            } else {
                symmetry_transformations(&[], &[], MAX_SYM_DISC_STEP)
            },
            diameter_mm: 160.0,
        })
        .collect();
    let jobs: Vec<ErrorJob<'_>> = (0..LMO_PAIRS)
        .map(|i| {
            let (r_est, t_est, r_gt, t_gt) = pose_pair(&mut rng);
            ErrorJob {
                model: &models[i % models.len()],
                r_est,
                t_est,
                r_gt,
                t_gt,
                k,
            }
        })
        .collect();
    group.sample_size(20);
    group.bench_function(BenchmarkId::new("lmo_file", LMO_PAIRS), |b| {
        b.iter(|| pose_errors_batch(black_box(&jobs)))
    });
    group.finish();
}
