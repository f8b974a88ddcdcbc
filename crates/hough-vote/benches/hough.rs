//! Criterion benchmark of the whole layer on a synthetic 640×480 frame with 5 objects.

use criterion::{Criterion, criterion_group, criterion_main};
use hough_vote::testing::synthetic_frame;
use hough_vote::{HoughConfig, VoteField, accumulate, vote};
use std::hint::black_box;

fn hough(c: &mut Criterion) {
    let frame = synthetic_frame(1);
    let cfg = HoughConfig::posecnn();
    let field_of = || {
        VoteField::new(
            frame.width,
            frame.height,
            frame.num_classes,
            &frame.labels,
            &frame.vertex,
        )
        .unwrap_or_else(|e| panic!("synthetic frame is valid: {e}"))
    };
    // The full layer: pixel lists, accumulator, maxima, depth, box and inliers.
    c.bench_function("hough/640x480/5-objects", |b| {
        b.iter(|| {
            vote(
                black_box(&field_of()),
                &frame.extents_m,
                &frame.camera,
                &cfg,
            )
        })
    });
    let field = field_of();
    c.bench_function("hough/640x480/5-objects/accumulate-only", |b| {
        b.iter(|| accumulate(black_box(&field), &frame.extents_m, &frame.camera, &cfg))
    });
    let multi = HoughConfig::posecnn_multi_instance();
    c.bench_function("hough/640x480/5-objects/multi-instance", |b| {
        b.iter(|| vote(black_box(&field), &frame.extents_m, &frame.camera, &multi))
    });
}

criterion_group!(benches, hough);
criterion_main!(benches);
