//! BOP19 evaluation (`adds_metrics::bop19`): symmetry sets, MSSD/MSPD laws, the matching rules,
//! numpy's sums and bop_toolkit's threshold sequences. The golden comparison against
//! bop_toolkit's files is in the end-to-end tests (`tests/tests/bop19.rs`).

use adds_metrics::bop19::{
    ContinuousSymmetry, ErrorJob, EvalModel, GtInstance, MAX_SYM_DISC_STEP, MatchEstimate,
    MatchGroup, SymmetryTransform, Target, average_recall, bop19_average_recall,
    continuous_step_count, match_poses, mspd, mspd_thresholds, mssd, mssd_bop19, mssd_thresholds,
    normalise_mspd, normalise_mssd, numpy_arange, numpy_mean, numpy_sum, pose_errors_batch, recall,
    recalls, symmetry_transformations, top_estimates, true_positives, valid_gts, vsd_taus,
};
use nalgebra::{Matrix3, Matrix4, Rotation3, Vector3};
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};

// ---------------------------------------------------------------------------------------------
// Fixtures

/// Points on a box surface (mm), centred at the origin, deterministic.
fn box_points(rng: &mut StdRng, half: [f64; 3], n: usize) -> Vec<[f64; 3]> {
    (0..n)
        .map(|_| {
            let axis = rng.random_range(0..3);
            let mut p = [0.0; 3];
            for (k, c) in p.iter_mut().enumerate() {
                *c = rng.random_range(-half[k]..half[k]);
            }
            p[axis] = if rng.random_bool(0.5) {
                half[axis]
            } else {
                -half[axis]
            };
            p
        })
        .collect()
}

/// A ring of `n` points of radius `r` (mm) in the plane z = `z`.
fn ring(n: usize, r: f64, z: f64) -> Vec<[f64; 3]> {
    (0..n)
        .map(|k| {
            let a = std::f64::consts::TAU * k as f64 / n as f64;
            [r * a.cos(), r * a.sin(), z]
        })
        .collect()
}

fn random_rotation(rng: &mut StdRng) -> Matrix3<f64> {
    let axis = Vector3::new(
        rng.random_range(-1.0..1.0),
        rng.random_range(-1.0..1.0),
        rng.random_range(-1.0..1.0),
    );
    let angle = rng.random_range(-3.0..3.0);
    Rotation3::new(axis.normalize() * angle).into_inner()
}

fn lmo_k() -> Matrix3<f64> {
    Matrix3::new(
        572.4114, 0.0, 325.2611, 0.0, 573.57043, 242.04899, 0.0, 0.0, 1.0,
    )
}

/// 180° about z, as a `symmetries_discrete` entry (translation 0).
fn half_turn_z() -> Matrix4<f64> {
    Matrix4::new(
        -1.0, 0.0, 0.0, 0.0, 0.0, -1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0,
    )
}

fn z_axis() -> ContinuousSymmetry {
    ContinuousSymmetry {
        axis: Vector3::new(0.0, 0.0, 1.0),
        offset: Vector3::zeros(),
    }
}

/// bop_toolkit's MSSD without any early exit or squared-distance shortcut: a reference, with
/// numpy's products as OpenBLAS's dgemm accumulates them (fused, k ascending).
fn mssd_naive(
    r_e: &Matrix3<f64>,
    t_e: &Vector3<f64>,
    r_g: &Matrix3<f64>,
    t_g: &Vector3<f64>,
    pts: &[[f64; 3]],
    syms: &[SymmetryTransform],
) -> f64 {
    let dot = |a: [f64; 3], b: [f64; 3]| a[2].mul_add(b[2], a[1].mul_add(b[1], a[0] * b[0]));
    let row = |m: &Matrix3<f64>, i: usize| [m[(i, 0)], m[(i, 1)], m[(i, 2)]];
    let col = |m: &Matrix3<f64>, j: usize| [m[(0, j)], m[(1, j)], m[(2, j)]];
    let tf = |r: &Matrix3<f64>, t: &Vector3<f64>, p: &[f64; 3]| {
        [0, 1, 2].map(|i| dot(row(r, i), *p) + t[i])
    };
    let mut es = Vec::new();
    for s in syms {
        let r = Matrix3::from_fn(|i, j| dot(row(r_g, i), col(&s.r, j)));
        let t = Vector3::from_fn(|i, _| dot(row(r_g, i), [s.t.x, s.t.y, s.t.z])) + t_g;
        let mut m = f64::NEG_INFINITY;
        for p in pts {
            let (e, g) = (tf(r_e, t_e, p), tf(&r, &t, p));
            let d = ((e[0] - g[0]).powi(2) + (e[1] - g[1]).powi(2) + (e[2] - g[2]).powi(2)).sqrt();
            m = m.max(d);
        }
        es.push(m);
    }
    es.into_iter().fold(f64::INFINITY, f64::min)
}

// ---------------------------------------------------------------------------------------------
// Symmetry transformations

#[test]
fn continuous_symmetries_use_315_steps_whatever_the_object() {
    assert_eq!(continuous_step_count(MAX_SYM_DISC_STEP), 315);
    assert_eq!(
        symmetry_transformations(&[], &[], MAX_SYM_DISC_STEP).len(),
        1
    );
    assert_eq!(
        symmetry_transformations(&[half_turn_z()], &[], MAX_SYM_DISC_STEP).len(),
        2
    );
    assert_eq!(
        symmetry_transformations(&[], &[z_axis()], MAX_SYM_DISC_STEP).len(),
        315
    );
    // Discrete × continuous, the identity among the discrete ones.
    assert_eq!(
        symmetry_transformations(&[half_turn_z()], &[z_axis()], MAX_SYM_DISC_STEP).len(),
        630
    );
}

#[test]
fn the_identity_comes_first() {
    let axis = ContinuousSymmetry {
        axis: Vector3::new(0.3, -0.2, 0.9),
        offset: Vector3::new(1.5, -2.0, 0.25),
    };
    for syms in [
        symmetry_transformations(&[], &[], MAX_SYM_DISC_STEP),
        symmetry_transformations(&[half_turn_z()], &[], MAX_SYM_DISC_STEP),
        symmetry_transformations(&[half_turn_z()], &[axis], MAX_SYM_DISC_STEP),
    ] {
        assert_eq!(syms[0], SymmetryTransform::identity());
    }
}

#[test]
fn discrete_symmetries_keep_their_order_and_translation() {
    let mut m = half_turn_z();
    m[(0, 3)] = 1.25;
    m[(1, 3)] = -3.5;
    let syms = symmetry_transformations(&[m], &[], MAX_SYM_DISC_STEP);
    assert_eq!(
        syms[1].r,
        Matrix3::new(-1.0, 0.0, 0.0, 0.0, -1.0, 0.0, 0.0, 0.0, 1.0)
    );
    assert_eq!(syms[1].t, Vector3::new(1.25, -3.5, 0.0));
}

#[test]
fn discretised_rotations_are_rotations_about_the_axis_through_the_offset() {
    let sym = ContinuousSymmetry {
        axis: Vector3::new(0.0, 2.0, 0.0),
        offset: Vector3::new(5.0, 0.0, -7.0),
    };
    let syms = symmetry_transformations(&[], &[sym], MAX_SYM_DISC_STEP);
    let step = std::f64::consts::TAU / 315.0;
    for (i, s) in syms.iter().enumerate() {
        let expected = Rotation3::from_axis_angle(&Vector3::y_axis(), i as f64 * step);
        assert!((s.r - expected.matrix()).abs().max() < 1e-12, "step {i}");
        // The offset is a fixed point.
        let fixed = s.r * sym.offset + s.t;
        assert!((fixed - sym.offset).abs().max() < 1e-12, "step {i}");
    }
}

#[test]
fn discrete_are_composed_after_continuous_discrete_major() {
    let syms = symmetry_transformations(&[half_turn_z()], &[z_axis()], MAX_SYM_DISC_STEP);
    let half = Matrix3::new(-1.0, 0.0, 0.0, 0.0, -1.0, 0.0, 0.0, 0.0, 1.0);
    // Entry 315 + i is R_c(i)·R_d: rotation by i·step then the half turn.
    for i in [0usize, 1, 100, 314] {
        let expected = syms[i].r * half;
        assert!((syms[315 + i].r - expected).abs().max() < 1e-15, "i = {i}");
    }
}

// ---------------------------------------------------------------------------------------------
// MSSD and MSPD

#[test]
fn mssd_of_a_pure_translation_is_its_length() {
    let mut rng = StdRng::seed_from_u64(1);
    let pts = box_points(&mut rng, [30.0, 40.0, 50.0], 500);
    let syms = symmetry_transformations(&[], &[], MAX_SYM_DISC_STEP);
    let r = random_rotation(&mut rng);
    let t = Vector3::new(10.0, -20.0, 800.0);
    let e = mssd(&r, &(t + Vector3::new(0.0, 3.0, 4.0)), &r, &t, &pts, &syms);
    assert!((e - 5.0).abs() < 1e-9, "{e}");
    assert_eq!(mssd(&r, &t, &r, &t, &pts, &syms), 0.0);
}

#[test]
fn a_symmetric_object_has_zero_mssd_under_its_symmetry() {
    let mut rng = StdRng::seed_from_u64(2);
    // A box is symmetric under the half turn about z.
    let pts = box_points(&mut rng, [30.0, 40.0, 50.0], 400);
    let pts: Vec<[f64; 3]> = pts
        .iter()
        .flat_map(|p| [*p, [-p[0], -p[1], p[2]]])
        .collect();
    let syms = symmetry_transformations(&[half_turn_z()], &[], MAX_SYM_DISC_STEP);
    let r_gt = random_rotation(&mut rng);
    let t_gt = Vector3::new(-30.0, 15.0, 700.0);
    let r_est = r_gt * Matrix3::new(-1.0, 0.0, 0.0, 0.0, -1.0, 0.0, 0.0, 0.0, 1.0);
    assert_eq!(mssd(&r_est, &t_gt, &r_gt, &t_gt, &pts, &syms), 0.0);
    assert!(mspd(&r_est, &t_gt, &r_gt, &t_gt, &lmo_k(), &pts, &syms) < 1e-9);
    // Without the symmetry the same estimate is far off.
    let identity_only = &syms[..1];
    assert!(mssd(&r_est, &t_gt, &r_gt, &t_gt, &pts, identity_only) > 10.0);

    // A ring is symmetric about its axis: any multiple of the discretisation step is exact,
    // any other angle within the step's chord.
    let ring_pts = ring(360, 50.0, 5.0);
    let syms = symmetry_transformations(&[], &[z_axis()], MAX_SYM_DISC_STEP);
    let step = std::f64::consts::TAU / 315.0;
    for angle in [7.0 * step, 0.3, 2.0] {
        let r_est = r_gt * Rotation3::from_axis_angle(&Vector3::z_axis(), angle).into_inner();
        let e = mssd(&r_est, &t_gt, &r_gt, &t_gt, &ring_pts, &syms);
        assert!(e <= 50.0 * step / 2.0 + 1e-9, "angle {angle}: {e}");
    }
}

#[test]
fn mspd_of_an_in_plane_shift_of_a_flat_object() {
    // All points at the same depth: a shift (dx, dy) parallel to the image moves every
    // projection by (fx·dx/z, fy·dy/z).
    let pts: Vec<[f64; 3]> = (0..100)
        .map(|i| {
            [
                f64::from(i % 10) * 4.0 - 18.0,
                f64::from(i / 10) * 3.0 - 13.5,
                0.0,
            ]
        })
        .collect();
    let syms = symmetry_transformations(&[], &[], MAX_SYM_DISC_STEP);
    let k = lmo_k();
    let r = Matrix3::identity();
    let t_gt = Vector3::new(20.0, -10.0, 900.0);
    let (dx, dy) = (6.0, -2.5);
    let t_est = t_gt + Vector3::new(dx, dy, 0.0);
    let e = mspd(&r, &t_est, &r, &t_gt, &k, &pts, &syms);
    let expected = ((k[(0, 0)] * dx / 900.0).powi(2) + (k[(1, 1)] * dy / 900.0).powi(2)).sqrt();
    assert!((e - expected).abs() < 1e-9 * expected, "{e} vs {expected}");
}

#[test]
fn mssd_is_infinite_once_the_centres_are_a_diameter_apart() {
    let mut rng = StdRng::seed_from_u64(3);
    let model = EvalModel {
        points: box_points(&mut rng, [30.0, 40.0, 50.0], 200),
        symmetries: symmetry_transformations(&[], &[], MAX_SYM_DISC_STEP),
        diameter_mm: 100.0,
    };
    let r = Matrix3::identity();
    let t = Vector3::new(0.0, 0.0, 1000.0);
    let at = |d: f64| mssd_bop19(&r, &(t + Vector3::new(0.0, d, 0.0)), &r, &t, &model);
    assert_eq!(at(100.0), f64::INFINITY);
    assert_eq!(at(150.0), f64::INFINITY);
    assert!((at(99.0) - 99.0).abs() < 1e-9);
    // MSPD has no such shortcut.
    let far = t + Vector3::new(0.0, 300.0, 0.0);
    let job = ErrorJob {
        model: &model,
        r_est: r,
        t_est: far,
        r_gt: r,
        t_gt: t,
        k: lmo_k(),
    };
    let errs = pose_errors_batch(&[job]);
    assert_eq!(errs[0].mssd_mm, f64::INFINITY);
    assert!(errs[0].mspd_px.is_finite() && errs[0].mspd_px > 100.0);
}

#[test]
fn the_early_exit_gives_bop_toolkits_minimum_bit_for_bit() {
    let mut rng = StdRng::seed_from_u64(4);
    let pts = box_points(&mut rng, [35.0, 20.0, 45.0], 700);
    let mut disc = half_turn_z();
    disc[(0, 3)] = 0.5;
    let syms = symmetry_transformations(&[disc], &[z_axis()], MAX_SYM_DISC_STEP);
    for _ in 0..20 {
        let r_gt = random_rotation(&mut rng);
        let t_gt = Vector3::new(rng.random_range(-100.0..100.0), 0.0, 900.0);
        let r_est = r_gt * Rotation3::new(Vector3::new(0.05, -0.1, 1.3)).into_inner();
        let t_est = t_gt + Vector3::new(rng.random_range(-9.0..9.0), 2.0, -4.0);
        let fast = mssd(&r_est, &t_est, &r_gt, &t_gt, &pts, &syms);
        let naive = mssd_naive(&r_est, &t_est, &r_gt, &t_gt, &pts, &syms);
        assert_eq!(fast.to_bits(), naive.to_bits(), "{fast} vs {naive}");
    }
}

#[test]
fn the_batch_agrees_with_single_calls_bit_for_bit() {
    let mut rng = StdRng::seed_from_u64(5);
    let (disc, cont) = ([half_turn_z()], [z_axis()]);
    let models: Vec<EvalModel> = (0..3)
        .map(|m| EvalModel {
            points: box_points(&mut rng, [20.0 + 10.0 * m as f64, 30.0, 40.0], 300),
            symmetries: symmetry_transformations(
                if m == 1 { &[] } else { &disc },
                if m == 2 { &cont } else { &[] },
                MAX_SYM_DISC_STEP,
            ),
            diameter_mm: 80.0,
        })
        .collect();
    let k = lmo_k();
    let jobs: Vec<ErrorJob<'_>> = (0..60)
        .map(|i| {
            let r_gt = random_rotation(&mut rng);
            let t_gt = Vector3::new(0.0, 10.0, 800.0);
            ErrorJob {
                model: &models[i % 3],
                r_est: random_rotation(&mut rng),
                t_est: t_gt + Vector3::new(rng.random_range(-120.0..120.0), 0.0, 0.0),
                r_gt,
                t_gt,
                k,
            }
        })
        .collect();
    let batch = pose_errors_batch(&jobs);
    for (job, got) in jobs.iter().zip(&batch) {
        let m = job.model;
        let e_mssd = mssd_bop19(&job.r_est, &job.t_est, &job.r_gt, &job.t_gt, m);
        let e_mspd = mspd(
            &job.r_est,
            &job.t_est,
            &job.r_gt,
            &job.t_gt,
            &k,
            &m.points,
            &m.symmetries,
        );
        assert_eq!(got.mssd_mm.to_bits(), e_mssd.to_bits());
        assert_eq!(got.mspd_px.to_bits(), e_mspd.to_bits());
    }
    assert!(batch.iter().any(|e| e.mssd_mm.is_infinite()));
    assert!(batch.iter().any(|e| e.mssd_mm.is_finite()));
}

#[test]
fn normalisation_follows_eval_calc_scores() {
    assert_eq!(normalise_mssd(30.0, 120.0), 0.25);
    assert_eq!(normalise_mspd(12.0, 640.0), 12.0);
    assert_eq!(normalise_mspd(12.0, 1280.0), 6.0);
}

// ---------------------------------------------------------------------------------------------
// Matching

fn est(score: f64, errors: &[(usize, f64)]) -> MatchEstimate {
    MatchEstimate {
        score,
        errors: errors.to_vec(),
    }
}

#[test]
fn the_higher_score_is_matched_first() {
    // Both estimates fit gt 0 best; the second (higher score) takes it, the first gets gt 1.
    let ests = [
        est(0.5, &[(0, 0.1), (1, 0.2)]),
        est(0.9, &[(0, 0.15), (1, 0.4)]),
    ];
    assert_eq!(
        match_poses(&ests, &[true, true], 0.3),
        vec![Some(1), Some(0)]
    );
    // With gt 1 out of reach, the lower-scored one gets nothing.
    assert_eq!(match_poses(&ests, &[true, true], 0.18), vec![None, Some(0)]);
}

#[test]
fn equal_scores_keep_the_input_order() {
    let ests = [est(0.7, &[(0, 0.2)]), est(0.7, &[(0, 0.1)])];
    assert_eq!(match_poses(&ests, &[true], 0.3), vec![Some(0), None]);
    assert_eq!(
        top_estimates(&[0.7, 0.9, 0.7, 0.7, -0.0, 0.0], Some(4)),
        vec![1, 0, 2, 3]
    );
    assert_eq!(top_estimates(&[0.1, -0.0, 0.0], None), vec![0, 1, 2]);
}

#[test]
fn equal_errors_go_to_the_lower_gt_id() {
    let ests = [est(0.9, &[(3, 0.1), (1, 0.1), (2, 0.1)])];
    assert_eq!(match_poses(&ests, &[true; 4], 0.3), vec![Some(1)]);
    let ests = [est(0.9, &[(10, 0.1), (2, 0.1)])];
    assert_eq!(match_poses(&ests, &[true; 11], 0.3), vec![Some(2)]);
}

#[test]
fn an_error_equal_to_the_threshold_does_not_match() {
    let ests = [est(0.9, &[(0, 0.25)])];
    assert_eq!(match_poses(&ests, &[true], 0.25), vec![None]);
    assert_eq!(
        match_poses(&ests, &[true], 0.250_000_000_000_000_06),
        vec![Some(0)]
    );
    let ests = [est(0.9, &[(0, f64::INFINITY)]), est(0.8, &[(0, f64::NAN)])];
    assert_eq!(match_poses(&ests, &[true], f64::MAX), vec![None, None]);
}

#[test]
fn invalid_and_taken_ground_truths_are_skipped() {
    let ests = [est(0.9, &[(0, 0.01), (1, 0.2)]), est(0.8, &[(1, 0.05)])];
    assert_eq!(match_poses(&ests, &[false, true], 0.3), vec![Some(1), None]);
    let groups = [MatchGroup {
        estimates: &ests,
        gt_valid: &[true, true],
    }];
    assert_eq!(true_positives(&groups, 0.3), 2);
    assert_eq!(true_positives(&groups, 0.1), 2);
    assert_eq!(true_positives(&groups, 0.02), 1);
}

#[test]
fn the_most_visible_instances_are_the_valid_ones() {
    let gts = [
        GtInstance {
            obj_id: 1,
            visib_fract: 0.3,
        },
        GtInstance {
            obj_id: 1,
            visib_fract: 0.8,
        },
        GtInstance {
            obj_id: 2,
            visib_fract: 0.05,
        },
        GtInstance {
            obj_id: 1,
            visib_fract: 0.8,
        },
        GtInstance {
            obj_id: 3,
            visib_fract: 0.9,
        },
    ];
    let targets = [
        Target {
            obj_id: 1,
            inst_count: 2,
        },
        Target {
            obj_id: 2,
            inst_count: 1,
        },
    ];
    // Object 1: the two at 0.8 (ties in gt order), object 2: its one instance however little
    // of it shows, object 3: not a target.
    assert_eq!(
        valid_gts(&gts, &targets, -1.0),
        vec![false, true, true, true, false]
    );
    let one = [Target {
        obj_id: 1,
        inst_count: 1,
    }];
    assert_eq!(
        valid_gts(&gts, &one, -1.0),
        vec![false, true, false, false, false]
    );
    // A threshold on visibility instead (visib_gt_min ≥ 0).
    assert_eq!(
        valid_gts(&gts, &targets, 0.1),
        vec![true, true, false, true, false]
    );
}

// ---------------------------------------------------------------------------------------------
// Scores

#[test]
fn numpy_sum_agrees_with_a_naive_sum_below_eight_values() {
    let mut rng = StdRng::seed_from_u64(6);
    for n in 0..8 {
        let v: Vec<f64> = (0..n).map(|_| rng.random_range(-1.0..1.0)).collect();
        let naive = v.iter().fold(0.0, |a, b| a + b);
        assert_eq!(numpy_sum(&v).to_bits(), naive.to_bits());
    }
    // Exactly representable sums agree at any length, recursion included.
    for n in [8, 9, 17, 128, 129, 300, 1000] {
        let v: Vec<f64> = (0..n).map(|i| f64::from(i % 7) - 2.0).collect();
        let naive: f64 = v.iter().sum();
        assert_eq!(numpy_sum(&v), naive, "n = {n}");
    }
}

#[test]
fn numpy_sum_reproduces_numpys_order() {
    // 1e16 + 1 rounds back to 1e16, so the order decides what the ones add up to.
    let mut v = vec![1e16];
    v.extend([1.0; 8]);
    let naive = v.iter().fold(0.0, |a, b| a + b);
    assert_eq!(naive, 1e16);
    // ((1e16+1) + (1+1)) + ((1+1) + (1+1)) = 1e16 + 6, then + 1 + 1 (each a tie to even).
    let blocks = ((1e16f64 + 1.0) + (1.0 + 1.0)) + ((1.0 + 1.0) + (1.0 + 1.0));
    assert_eq!(numpy_sum(&v), blocks + 1.0 + 1.0);
    assert_ne!(numpy_sum(&v), naive);

    // Recursion above 128: halves at a multiple of 8.
    let v: Vec<f64> = (0..300).map(|i| 1.0 / f64::from(i + 1)).collect();
    let (a, b) = v.split_at(144);
    let (a1, a2) = a.split_at(72);
    let (b1, b2) = b.split_at(72);
    let leaf = |s: &[f64]| {
        let mut r = [0.0; 8];
        r.copy_from_slice(&s[..8]);
        let whole = s.len() - s.len() % 8;
        for chunk in s[8..whole].chunks(8) {
            for j in 0..8 {
                r[j] += chunk[j];
            }
        }
        let mut res = ((r[0] + r[1]) + (r[2] + r[3])) + ((r[4] + r[5]) + (r[6] + r[7]));
        for x in &s[whole..] {
            res += x;
        }
        res
    };
    assert_eq!(numpy_sum(&v), (leaf(a1) + leaf(a2)) + (leaf(b1) + leaf(b2)));
}

#[test]
fn bop_toolkits_average_recalls_from_its_true_positive_counts() {
    // LM-O scene 2, the megapose results, 1445 targets (golden/expected.json).
    let mssd_tp = [140, 396, 589, 708, 791, 848, 886, 912, 932, 938];
    let mspd_tp = [387, 833, 900, 926, 941, 944, 949, 956, 961, 970];
    assert_eq!(
        average_recall(&recalls(&mssd_tp, 1445)),
        0.494_117_647_058_823_44
    );
    let r = recalls(&mspd_tp, 1445);
    assert_eq!(average_recall(&r), 0.606_712_802_768_166_1);
    // A naive left-to-right sum gets the last digit wrong here.
    let naive = r.iter().fold(0.0, |a, b| a + b) / 10.0;
    assert_eq!(naive, 0.606_712_802_768_166_2);
    // pertim3's overall score.
    assert_eq!(
        bop19_average_recall(0.44125, 0.7625, 0.8375),
        0.680_416_666_666_666_6
    );
    assert!(numpy_mean(&[]).is_nan());
    assert_eq!(recall(3, 0), 0.0);
}

#[test]
fn threshold_sequences_are_numpys_aranges() {
    let expected = [
        0.05,
        0.1,
        0.150_000_000_000_000_02,
        0.2,
        0.25,
        0.3,
        0.350_000_000_000_000_03,
        0.4,
        0.45,
        0.5,
    ];
    assert_eq!(mssd_thresholds(), expected);
    assert_eq!(vsd_taus(), expected);
    assert_eq!(
        mspd_thresholds(),
        [5.0, 10.0, 15.0, 20.0, 25.0, 30.0, 35.0, 40.0, 45.0, 50.0]
    );
    // numpy's fill uses δ = (start + step) − start.
    let (start, step) = (0.3, 0.1);
    let delta = (start + step) - start;
    assert_ne!(delta, step);
    let got = numpy_arange(start, 1.0, step);
    assert_eq!(got.len(), 7);
    // np.arange(0.3, 1.0, 0.1)[4:6]; 0.3 + 4·0.1 would be 0.7.
    assert_eq!(
        got[4..6],
        [0.700_000_000_000_000_2, 0.800_000_000_000_000_3]
    );
    assert!(numpy_arange(1.0, 0.0, 0.1).is_empty());
}
