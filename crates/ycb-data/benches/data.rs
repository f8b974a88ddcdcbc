//! Benchmarks: loading one 640×480 frame with its targets, and the loader's steady-state throughput.
//!
//! The real sample frame is used when `YCB_SAMPLE_DIR` (or `../shared/data/ycb-video-sample`
//! beside the workspace) holds it; otherwise a generated 640×480 frame of the same layout.

use std::hint::black_box;
use std::path::{Path, PathBuf};

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use frames::files::{depth_png_from_m, write_depth_png, write_label_png, write_rgb8_png};
use frames::{BatchSampler, ClassId, FrameId, FrameMeta, FrameOptions, Loader, LoaderConfig};
use nalgebra::{Matrix3, Matrix3x4, Rotation3, Vector3};
use ycb_data::{Dataset, MetaFile, Vertmap};

const W: u32 = 640;
const H: u32 = 480;

/// The real sample root, when present.
fn real_sample() -> Option<PathBuf> {
    let dir = std::env::var_os("YCB_SAMPLE_DIR")
        .map(PathBuf::from)
        .unwrap_or_else(|| {
            PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../../shared/data/ycb-video-sample")
        });
    dir.join("data/0000/000001-meta.mat")
        .is_file()
        .then_some(dir)
}

/// Writes a 640×480 frame `0000/000001` with three objects and a `train.txt` listing it.
fn generated_root(root: &Path) {
    let stem = root.join("data/0000");
    std::fs::create_dir_all(&stem).expect("mkdir");
    std::fs::create_dir_all(root.join("image_sets")).expect("mkdir");
    std::fs::write(root.join("image_sets/train.txt"), "0000/000001\n").expect("train");
    let k = Matrix3::new(
        1066.778, 0.0, 312.9869, 0.0, 1067.487, 241.3109, 0.0, 0.0, 1.0,
    );
    let classes = [ClassId(8), ClassId(14), ClassId(21)];
    let translations = [
        Vector3::new(-0.05, -0.01, 0.6),
        Vector3::new(0.09, -0.03, 0.62),
        Vector3::new(0.13, 0.07, 0.55),
    ];
    let poses: Vec<Matrix3x4<f64>> = translations
        .iter()
        .enumerate()
        .map(|(i, t)| {
            let r = Rotation3::from_scaled_axis(Vector3::new(0.3, 1.0 + i as f64, 0.2));
            let mut m = Matrix3x4::zeros();
            m.fixed_view_mut::<3, 3>(0, 0).copy_from(r.matrix());
            m.fixed_view_mut::<3, 1>(0, 3).copy_from(t);
            m
        })
        .collect();
    let center: Vec<[f64; 2]> = translations
        .iter()
        .map(|t| {
            let c = k * t / t.z;
            [c.x, c.y]
        })
        .collect();
    let n = (W * H) as usize;
    let label: Vec<u8> = (0..n)
        .map(|i| {
            let (u, v) = ((i % W as usize) as f64, (i / W as usize) as f64);
            center
                .iter()
                .position(|c| (u - c[0]).hypot(v - c[1]) < 80.0)
                .map_or(0, |k| classes[k].0)
        })
        .collect();
    let rgb: Vec<u8> = (0..n)
        .flat_map(|i| [(i % 251) as u8, (i / 640 % 256) as u8, (i * 7 % 253) as u8])
        .collect();
    let depth_m: Vec<f32> = (0..n).map(|i| 0.5 + (i % 1000) as f32 * 1e-4).collect();
    let meta = MetaFile {
        frame: FrameMeta {
            cls_indexes: classes.to_vec(),
            poses,
            center,
            intrinsic_matrix: k,
        },
        factor_depth: 10000.0,
        rotation_translation_matrix: Some(Matrix3x4::identity()),
        vertmap: Some(Vertmap {
            width: W as usize,
            height: H as usize,
            data: (0..n * 3)
                .map(|i| {
                    if label[i / 3] == 0 {
                        0.0
                    } else {
                        (i % 97) as f32 * 1e-3
                    }
                })
                .collect(),
        }),
    };
    let file = |s: &str| stem.join(format!("000001{s}"));
    write_rgb8_png(&file("-color.png"), &rgb, W, H).expect("color");
    write_depth_png(
        &file("-depth.png"),
        &depth_png_from_m(&depth_m, 10000.0),
        W,
        H,
    )
    .expect("depth");
    write_label_png(&file("-label.png"), &label, W, H).expect("label");
    ycb_data::mat::write_meta(&file("-meta.mat"), &meta).expect("meta");
}

fn bench_data(c: &mut Criterion) {
    let tmp = tempfile::tempdir().expect("tempdir");
    let (root, source) = match real_sample() {
        Some(dir) => (dir, "real_sample"),
        None => {
            generated_root(tmp.path());
            (tmp.path().to_path_buf(), "generated")
        }
    };
    let dataset = Dataset::open(&root).expect("open");
    let id = FrameId::Video { video: 0, frame: 1 };

    let mut group = c.benchmark_group("frame_640x480");
    group.throughput(Throughput::Elements(1));
    group.bench_function(format!("{source}/load_for_training_and_targets"), |b| {
        b.iter(|| {
            let frame = dataset
                .frame_with(&id, &FrameOptions::for_training())
                .expect("frame");
            black_box(frame.targets().expect("targets"))
        })
    });
    group.bench_function(
        format!("{source}/load_full_with_vertmap_and_targets"),
        |b| {
            b.iter(|| {
                let frame = dataset.frame(&id).expect("frame");
                black_box(frame.targets().expect("targets"))
            })
        },
    );
    group.finish();

    // Real frames only (the sample has no data_syn/), PoseCNN augmentation, 2 workers, batches of 2.
    let mut config = LoaderConfig::posecnn(1);
    config.real_image_set = if source == "real_sample" {
        "val".to_string()
    } else {
        "train".to_string()
    };
    config.workers = 2;
    let sampler = BatchSampler::new(std::sync::Arc::new(dataset), config).expect("sampler");
    let mut loader = Loader::start(sampler).expect("loader");
    let mut group = c.benchmark_group("loader_640x480");
    group.throughput(Throughput::Elements(2));
    group.bench_function(format!("{source}/batch_of_2_two_workers_augmented"), |b| {
        b.iter(|| black_box(loader.next_batch().expect("batch")))
    });
    group.finish();
}

criterion_group!(benches, bench_data);
criterion_main!(benches);
