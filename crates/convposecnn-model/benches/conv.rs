//! Criterion benches: single 3×3 convolutions of the VGG16 backbone at their 640×480 sizes, with
//! bias and ReLU, forward and forward + backward, through im2col + gemm and through Winograd
//! F(4×4, 3×3).
//!
//! `cargo bench -p convposecnn-model --bench conv -- --quick` runs them all; a filter such as
//! `conv4_2` picks one layer.

use candle_core::{Device, Tensor, Var};
use convposecnn_model::conv::{ConvAlgorithm, conv2d_fused_with};
use convposecnn_model::ops::Activation;
use criterion::{Criterion, criterion_group, criterion_main};
use std::time::Duration;

/// Name, input and output channels, and the height and width of the layer at a 640×480 input.
const LAYERS: [(&str, usize, usize, usize, usize); 5] = [
    ("conv1_2", 64, 64, 480, 640),
    ("conv2_2", 128, 128, 240, 320),
    ("conv3_2", 256, 256, 120, 160),
    ("conv4_2", 512, 512, 60, 80),
    ("conv5_2", 512, 512, 30, 40),
];

fn benches(c: &mut Criterion) {
    let dev = Device::Cpu;
    for (name, c_in, c_out, h, w) in LAYERS {
        let x = Var::from_tensor(&Tensor::randn(0f32, 1.0, (1, c_in, h, w), &dev).expect("x"))
            .expect("var");
        let scale = (2.0 / (9.0 * c_in as f64)).sqrt();
        let weight = Var::from_tensor(
            &(Tensor::randn(0f32, 1.0, (c_out, c_in, 3, 3), &dev).expect("w") * scale)
                .expect("scale"),
        )
        .expect("var");
        let bias =
            Var::from_tensor(&Tensor::zeros(c_out, candle_core::DType::F32, &dev).expect("b"))
                .expect("var");
        let mut group = c.benchmark_group(name);
        group
            .sample_size(10)
            .measurement_time(Duration::from_secs(4))
            .warm_up_time(Duration::from_secs(1));
        for algorithm in [ConvAlgorithm::Im2col, ConvAlgorithm::Winograd] {
            let conv = |x: &Tensor| {
                conv2d_fused_with(x, &weight, &bias, Activation::Relu, algorithm).expect("conv")
            };
            group.bench_function(format!("forward/{algorithm}"), |b| {
                b.iter(|| conv(x.as_tensor()))
            });
            group.bench_function(format!("forward_backward/{algorithm}"), |b| {
                b.iter(|| {
                    conv(x.as_tensor())
                        .sum_all()
                        .and_then(|s| s.backward())
                        .expect("backward")
                })
            });
        }
        group.finish();
    }
}

criterion_group!(conv_benches, benches);
criterion_main!(conv_benches);
