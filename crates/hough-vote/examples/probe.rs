//! Scratch probe.
use hough_vote::testing::*;
use hough_vote::*;
fn main() {
    for seed in [1,2,3,4,5,6] {
    let frame = synthetic_frame(seed);
    let vertex = ground_truth_vertex(frame.width, frame.height, frame.num_classes, &frame.labels, &frame.objects).unwrap();
    let field = VoteField::new(frame.width, frame.height, frame.num_classes, &frame.labels, &vertex).unwrap();
    for r in [0usize, 1, 2, 3] {
        let cfg = HoughConfig { subpixel: if r > 0 { Some(SubpixelRefinement { radius_px: r }) } else { None }, ..HoughConfig::posecnn() };
        let d = vote(&field, &frame.extents_m, &frame.camera, &cfg);
        let worst = frame.objects.iter().map(|o| { let x = d.iter().find(|d| d.class_id == o.class_id).unwrap(); (x.center_px[0]-o.center_px[0]).abs().max((x.center_px[1]-o.center_px[1]).abs()) }).fold(0f32, f32::max);
        print!("seed {seed} r {r} worst {worst:.3}  ");
    }
    println!();
    }
}
