//! Benchmarks: ADD-S over a YCB-sized model (k-d tree vs brute force), a whole test-set evaluation,
//! and the BOP19 errors (`bop19.rs`).

mod bop19;

use adds_metrics::{
    InstanceErrors, InstanceJob, MethodInstances, ModelPoints, SegmentationCounts, add_s,
    add_s_brute_force, build_report, instance_errors_batch,
};
use criterion::{BenchmarkId, Criterion, criterion_group, criterion_main};
use nalgebra::{Isometry3, Point3, Translation3, UnitQuaternion, Vector3};
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use std::hint::black_box;

/// Points per model in YCB-Video's `points.xyz` (2,620 for master_chef_can, 2,621 otherwise).
const MODEL_POINTS: usize = 2620;
/// The PoseCNN keyframe test set: 2,949 frames with about five objects each.
const TEST_INSTANCES: usize = 15_000;
/// Error computation is timed on a tenth of the test set, so that criterion's ten samples stay short;
/// its cost is linear in the number of instances.
const TIMED_SHARE: usize = 10;
const METHODS: [&str; 3] = ["markley-norm", "wransac(0.2)", "pruned(0.75)"];
const CLASSES: usize = 21;

/// Points sampled uniformly on the surface of a box of the given extents (m), like a scanned model.
fn surface_points(rng: &mut StdRng, extents: [f32; 3]) -> Vec<Point3<f32>> {
    let half = extents.map(|e| e / 2.0);
    (0..MODEL_POINTS)
        .map(|_| {
            let axis = rng.random_range(0..3);
            let mut p = [0.0f32; 3];
            for (k, coord) in p.iter_mut().enumerate() {
                *coord = rng.random_range(-half[k]..half[k]);
            }
            p[axis] = if rng.random_bool(0.5) {
                half[axis]
            } else {
                -half[axis]
            };
            Point3::new(p[0], p[1], p[2])
        })
        .collect()
}

fn random_pose(rng: &mut StdRng) -> Isometry3<f32> {
    let axis_angle = Vector3::new(
        rng.random_range(-3.0..3.0),
        rng.random_range(-3.0..3.0),
        rng.random_range(-3.0..3.0),
    );
    Isometry3::from_parts(
        Translation3::new(
            rng.random_range(-0.2..0.2),
            rng.random_range(-0.2..0.2),
            rng.random_range(0.6..1.2),
        ),
        UnitQuaternion::from_scaled_axis(axis_angle),
    )
}

/// An estimate up to `trans_m` and `rot_rad` per axis off the ground truth, about the object's
/// own origin.
fn perturbed(rng: &mut StdRng, gt: &Isometry3<f32>, trans_m: f32, rot_rad: f32) -> Isometry3<f32> {
    let small = |rng: &mut StdRng, s: f32| {
        Vector3::new(
            rng.random_range(-s..s),
            rng.random_range(-s..s),
            rng.random_range(-s..s),
        )
    };
    let delta = Isometry3::new(small(rng, trans_m), small(rng, rot_rad));
    gt * delta
}

/// A trained network's typical error: the paper's mean translation error is about 4 cm, and
/// rotation errors are around ten degrees.
const TYPICAL_TRANS_M: f32 = 0.025;
const TYPICAL_ROT_RAD: f32 = 0.15;

fn bench_adds(c: &mut Criterion) {
    let mut rng = StdRng::seed_from_u64(7);
    let model = ModelPoints::new(&surface_points(&mut rng, [0.1, 0.07, 0.2]))
        .expect("sampled points are finite");
    let gt = random_pose(&mut rng);
    let est = perturbed(&mut rng, &gt, TYPICAL_TRANS_M, TYPICAL_ROT_RAD);
    let close = perturbed(&mut rng, &gt, 0.005, 0.03);
    let far = perturbed(&mut rng, &gt, 0.1, 0.5);
    let mut group = c.benchmark_group("adds");
    // `adds/2620`: the k-d tree at a typical error, the figure the 0.5 ms target refers to.
    group.bench_function(BenchmarkId::from_parameter(MODEL_POINTS), |b| {
        b.iter(|| add_s(black_box(&model), black_box(&est), black_box(&gt)))
    });
    group.bench_function(BenchmarkId::new("kdtree_close", MODEL_POINTS), |b| {
        b.iter(|| add_s(black_box(&model), black_box(&close), black_box(&gt)))
    });
    group.bench_function(BenchmarkId::new("kdtree_far", MODEL_POINTS), |b| {
        b.iter(|| add_s(black_box(&model), black_box(&far), black_box(&gt)))
    });
    group.bench_function(BenchmarkId::new("brute_force", MODEL_POINTS), |b| {
        b.iter(|| add_s_brute_force(black_box(&model), black_box(&est), black_box(&gt)))
    });
    group.finish();
}

fn bench_test_set(c: &mut Criterion) {
    let mut rng = StdRng::seed_from_u64(11);
    let models: Vec<ModelPoints> = (0..CLASSES)
        .map(|_| {
            let extents = [
                rng.random_range(0.03..0.25),
                rng.random_range(0.03..0.25),
                rng.random_range(0.03..0.25),
            ];
            ModelPoints::new(&surface_points(&mut rng, extents)).expect("finite")
        })
        .collect();
    let truths: Vec<(usize, Isometry3<f32>)> = (0..TEST_INSTANCES)
        .map(|_| (rng.random_range(0..CLASSES), random_pose(&mut rng)))
        .collect();
    // Each method misses about 5 % of the instances.
    let jobs: Vec<Vec<InstanceJob<'_>>> = METHODS
        .iter()
        .map(|_| {
            truths
                .iter()
                .map(|(class, gt)| InstanceJob {
                    model: &models[*class],
                    class_id: (*class + 1) as u8,
                    est: (!rng.random_bool(0.05))
                        .then(|| perturbed(&mut rng, gt, TYPICAL_TRANS_M, TYPICAL_ROT_RAD)),
                    gt: *gt,
                })
                .collect()
        })
        .collect();
    let names: Vec<String> = std::iter::once("__background__".to_string())
        .chain((1..=CLASSES).map(|k| format!("object_{k:02}")))
        .collect();
    let name_refs: Vec<&str> = names.iter().map(String::as_str).collect();
    let symmetric = [13, 16, 19, 20, 21];
    let segmentation = SegmentationCounts::new();
    let evaluate = |jobs: &[Vec<InstanceJob<'_>>]| {
        let errors: Vec<Vec<InstanceErrors>> =
            jobs.iter().map(|j| instance_errors_batch(j)).collect();
        let methods: Vec<MethodInstances<'_>> = METHODS
            .iter()
            .zip(&errors)
            .map(|(name, instances)| MethodInstances { name, instances })
            .collect();
        build_report(2949, &segmentation, &name_refs, &symmetric, &methods)
            .expect("class ids come from the table")
    };
    let errors: Vec<Vec<InstanceErrors>> = jobs.iter().map(|j| instance_errors_batch(j)).collect();

    let mut group = c.benchmark_group("test_set");
    group.sample_size(10);
    let tenth: Vec<Vec<InstanceJob<'_>>> = jobs
        .iter()
        .map(|j| j[..TEST_INSTANCES / TIMED_SHARE].to_vec())
        .collect();
    group.bench_function("errors_and_report/1500x3", |b| {
        b.iter(|| evaluate(black_box(&tenth)))
    });
    // The whole keyframe test set; about 15 s per sample, so run it on its own:
    // `cargo bench -p adds-metrics --bench metrics -- test_set/errors_and_report/15000x3`.
    group.bench_function("errors_and_report/15000x3", |b| {
        b.iter(|| evaluate(black_box(&jobs)))
    });
    group.bench_function("report_only/15000x3", |b| {
        b.iter(|| {
            let methods: Vec<MethodInstances<'_>> = METHODS
                .iter()
                .zip(&errors)
                .map(|(name, instances)| MethodInstances { name, instances })
                .collect();
            build_report(
                2949,
                &segmentation,
                &name_refs,
                &symmetric,
                black_box(&methods),
            )
        })
    });
    group.finish();
}

criterion_group!(benches, bench_adds, bench_test_set, bop19::bench_bop19);
criterion_main!(benches);
