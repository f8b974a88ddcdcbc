//! Throughput of the rasterizer alone and of whole-dataset generation at 640×480, files included.

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use rand::SeedableRng;
use ycb_synth::{
    ClassSubset, Light, ObjectPose, ObjectsPerFrame, SceneOptions, SynthConfig, generate,
    render_frame, sample_camera, sample_scene,
};

/// Frames written per generation iteration.
const FRAMES: usize = 20;

fn bench(c: &mut Criterion) {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
    let options = SceneOptions {
        objects_per_frame: ObjectsPerFrame::new(5, 5).unwrap_or_else(|e| panic!("{e}")),
        classes: ClassSubset::all(),
        table_plane: true,
    };
    let scene = sample_scene(&options, &mut rng);
    let cam_from_world = sample_camera(&scene, &mut rng);
    let poses: Vec<ObjectPose> = scene
        .objects
        .iter()
        .map(|(class, world_from_obj)| ObjectPose {
            class: *class,
            cam_from_obj: cam_from_world * world_from_obj,
        })
        .collect();
    let k = ycb_data::ycb_first_camera(640, 480);
    let mut group = c.benchmark_group("synth_640x480");
    group.throughput(Throughput::Elements(1));
    group.bench_function("render_frame_5_objects", |b| {
        b.iter(|| render_frame(&poses, &k, 640, 480, &Light::headlight()))
    });

    let dir = tempfile::tempdir().unwrap_or_else(|e| panic!("tempdir: {e}"));
    let mut cfg = SynthConfig::small(dir.path()).with_resolution(640, 480);
    cfg.frames = FRAMES;
    cfg.syn_frames = 0;
    group.throughput(Throughput::Elements(FRAMES as u64));
    group.sample_size(10);
    group.bench_function("generate_20_frames", |b| {
        b.iter(|| generate(&cfg, &mut |_, _| {}).unwrap_or_else(|e| panic!("generate: {e}")))
    });
    group.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
