//! Criterion benches of every aggregation, named `<spec>/<N>`, on noisy samples with 20 % outliers.

use std::hint::black_box;

use criterion::{BenchmarkId, Criterion, criterion_group, criterion_main};
use nalgebra::{UnitQuaternion, Vector3};
use quat_agg::{AggSpec, DenseSample, aggregate};
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};

/// Sample counts per object; a large YCB-Video object covers about 30,000 pixels.
const SIZES: [usize; 3] = [1_000, 10_000, 50_000];

/// The fraction of samples that are uniformly random rotations.
const OUTLIER_FRACTION: f64 = 0.2;

/// Inliers are the true rotation perturbed by up to about 0.1 rad per axis, with random sign and norm.
fn samples(n: usize, rng: &mut StdRng) -> Vec<DenseSample> {
    let truth = UnitQuaternion::from_euler_angles(0.3, -1.1, 2.0);
    (0..n)
        .map(|_| {
            let (q, norm) = if rng.random_bool(OUTLIER_FRACTION) {
                let v: [f32; 4] = std::array::from_fn(|_| rng.random_range(-1.0..1.0));
                (
                    UnitQuaternion::from_quaternion(v.into()),
                    rng.random_range(0.05..0.5),
                )
            } else {
                let noise = Vector3::from_fn(|_, _| rng.random_range(-0.1..0.1));
                (
                    truth * UnitQuaternion::new(noise),
                    rng.random_range(0.5..1.5),
                )
            };
            let sign = if rng.random_bool(0.5) { -1.0 } else { 1.0 };
            let wxyz = [q.w, q.i, q.j, q.k].map(|c| c * norm * sign);
            DenseSample::new(wxyz, rng.random_range(0.5..1.0))
        })
        .collect()
}

fn aggregation(c: &mut Criterion) {
    let specs = [
        "naive",
        "markley",
        "markley-norm",
        "markley-segm",
        "pruned(0.75)",
        "single",
        "ransac(0.2)",
        "wransac(0.2)",
    ];
    let mut data_rng = StdRng::seed_from_u64(2020);
    let inputs: Vec<(usize, Vec<DenseSample>)> = SIZES
        .iter()
        .map(|&n| (n, samples(n, &mut data_rng)))
        .collect();
    for name in specs {
        let spec: AggSpec = name.parse().expect("bench spec names are valid");
        let mut group = c.benchmark_group(spec.to_string());
        for (n, input) in &inputs {
            let mut rng = StdRng::seed_from_u64(7);
            group.bench_with_input(BenchmarkId::from_parameter(n), input, |b, input| {
                b.iter(|| aggregate(black_box(&spec), black_box(input), &mut rng))
            });
        }
        group.finish();
    }
}

criterion_group!(benches, aggregation);
criterion_main!(benches);
