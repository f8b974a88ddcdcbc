//! Criterion benches: the forward pass and one training step of both presets on the CPU.
//!
//! Environment: `CONVPOSECNN_BENCH_STEP_HW=HxW` sets the full preset's training-step size
//! (default 240x320, a quarter of 480×640, because a full-size step needs several GiB of
//! im2col buffers and minutes of samples on a 2-core machine).

use candle_core::{DType, Device, Tensor};
use candle_nn::{VarBuilder, VarMap};
use convposecnn_model::{
    ConvPoseCnn, LossConfig, ModelConfig, RotationLoss, SgdConfig, SgdMomentum, TargetTensors,
    compute_losses, initialise_seeded, trainable_vars,
};
use criterion::{Criterion, criterion_group, criterion_main};
use std::time::Duration;

fn build(cfg: &ModelConfig) -> (VarMap, ConvPoseCnn) {
    let varmap = VarMap::new();
    let vb = VarBuilder::from_varmap(&varmap, DType::F32, &Device::Cpu);
    let model = ConvPoseCnn::new(cfg, vb).expect("model builds");
    initialise_seeded(&varmap, 1).expect("seeded init");
    (varmap, model)
}

fn images(b: usize, h: usize, w: usize) -> Tensor {
    (Tensor::rand(0f32, 1f32, (b, 3, h, w), &Device::Cpu).expect("rand") * 100.0).expect("scale")
}

/// Targets with one square object of class 1 in the middle of each image.
fn targets(b: usize, h: usize, w: usize) -> TargetTensors {
    let mut label = vec![0u32; b * h * w];
    for bi in 0..b {
        for y in h / 4..3 * h / 4 {
            for x in w / 4..3 * w / 4 {
                label[bi * h * w + y * w + x] = 1;
            }
        }
    }
    let dev = Device::Cpu;
    let label = Tensor::from_vec(label, (b, h, w), &dev).expect("label");
    let object = label
        .ne(0u32)
        .and_then(|m| m.to_dtype(DType::F32))
        .and_then(|m| m.unsqueeze(1))
        .expect("mask");
    let quat = Tensor::new(&[1f32, 0.0, 0.0, 0.0], &dev)
        .and_then(|q| q.reshape((1, 4, 1, 1)))
        .expect("q");
    TargetTensors {
        vertex: Tensor::zeros((b, 3, h, w), DType::F32, &dev).expect("vertex"),
        vertex_weight: (&object * 10.0).expect("weight"),
        quaternion: quat.broadcast_mul(&object).expect("quaternion"),
        label,
    }
}

fn step_size() -> (usize, usize) {
    std::env::var("CONVPOSECNN_BENCH_STEP_HW")
        .ok()
        .and_then(|s| {
            let (h, w) = s.split_once('x')?;
            Some((h.parse().ok()?, w.parse().ok()?))
        })
        .unwrap_or((240, 320))
}

fn bench_preset(
    c: &mut Criterion,
    name: &str,
    cfg: &ModelConfig,
    forward_hw: (usize, usize),
    step_hw: (usize, usize),
) {
    let (varmap, model) = build(cfg);
    let mut group = c.benchmark_group(name);
    group
        .sample_size(10)
        .measurement_time(Duration::from_secs(10))
        .warm_up_time(Duration::from_secs(1));
    let x = images(1, forward_hw.0, forward_hw.1);
    group.bench_function(
        format!("forward_1x3x{}x{}", forward_hw.0, forward_hw.1),
        |b| b.iter(|| model.forward_t(&x, false).expect("forward")),
    );
    let (h, w) = step_hw;
    let x = images(2, h, w);
    let t = targets(2, h, w);
    let mut sgd = SgdMomentum::new(trainable_vars(&varmap, &[]), SgdConfig::posecnn());
    let loss_cfg = LossConfig::paper(RotationLoss::L2);
    group.bench_function(format!("train_step_2x3x{h}x{w}"), |b| {
        b.iter(|| {
            let out = model.forward_t(&x, true).expect("forward");
            let loss = compute_losses(&out, &t, &[], &loss_cfg).expect("loss");
            sgd.backward_step(&loss.total).expect("step");
        })
    });
    group.finish();
}

fn benches(c: &mut Criterion) {
    bench_preset(c, "small", &ModelConfig::small(), (192, 256), (192, 256));
    bench_preset(
        c,
        "ycb_video",
        &ModelConfig::full(),
        (480, 640),
        step_size(),
    );
}

criterion_group!(model_benches, benches);
criterion_main!(model_benches);
