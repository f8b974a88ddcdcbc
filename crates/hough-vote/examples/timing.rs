//! Times the layer on `synthetic_frame(seed)` and prints the minimum and median wall time with a
//! fingerprint of the result, so that a change can be checked for speed and for identical output.
//!
//! `cargo run --release -p hough-vote --example timing -- [single|accumulate|multi] [iterations]`
#![allow(clippy::print_stdout, reason = "a command-line timing tool")]

use std::collections::hash_map::DefaultHasher;
use std::hash::{Hash, Hasher};
use std::hint::black_box;
use std::time::Instant;

use hough_vote::testing::synthetic_frame;
use hough_vote::{HoughConfig, VoteField, accumulate, vote};

fn main() -> Result<(), hough_vote::Error> {
    let mut args = std::env::args().skip(1);
    let mode = args.next().unwrap_or_else(|| "single".to_owned());
    let iterations: usize = args.next().and_then(|n| n.parse().ok()).unwrap_or(20);
    let frame = synthetic_frame(1);
    let field_of = || {
        VoteField::new(
            frame.width,
            frame.height,
            frame.num_classes,
            &frame.labels,
            &frame.vertex,
        )
    };
    let cfg = match mode.as_str() {
        "multi" => HoughConfig::posecnn_multi_instance(),
        _ => HoughConfig::posecnn(),
    };
    let mut times = Vec::with_capacity(iterations);
    let mut fingerprint = 0u64;
    for _ in 0..iterations.max(1) {
        let start = Instant::now();
        let mut hasher = DefaultHasher::new();
        if mode == "accumulate" {
            let space = accumulate(&field_of()?, &frame.extents_m, &frame.camera, &cfg)?;
            for class in &black_box(&space).classes {
                (class.class_id, &class.votes).hash(&mut hasher);
            }
        } else {
            let detections = vote(&field_of()?, &frame.extents_m, &frame.camera, &cfg);
            for d in black_box(&detections) {
                let floats = d.center_px.iter().chain(&d.translation_m).chain(&d.bbox_px);
                (d.class_id, d.depth_m.to_bits(), d.votes, &d.inliers).hash(&mut hasher);
                floats.for_each(|f| f.to_bits().hash(&mut hasher));
            }
            detections.len().hash(&mut hasher);
        }
        times.push(start.elapsed().as_secs_f64() * 1e3);
        fingerprint = hasher.finish();
    }
    times.sort_by(f64::total_cmp);
    println!(
        "{mode}: min {:.2} ms, median {:.2} ms over {} runs, result {fingerprint:016x}",
        times[0],
        times[times.len() / 2],
        times.len()
    );
    Ok(())
}
