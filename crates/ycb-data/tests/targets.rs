//! Training targets on the real frame and on tiny frames, and downsampling consistency.

use frames::targets::VERTEX_WEIGHT_INSIDE;
use frames::{FrameId, downsample_frame};
use nalgebra::{UnitQuaternion, Vector3};
use ycb_data::Dataset;

use crate::common::{TINY_H, TINY_W, sample_dir, write_tiny_dataset};

fn rotation_from_wxyz(q: [f32; 4]) -> UnitQuaternion<f64> {
    UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(
        f64::from(q[0]),
        f64::from(q[1]),
        f64::from(q[2]),
        f64::from(q[3]),
    ))
}

#[test]
fn real_frame_targets_follow_posecnn() {
    let Some(dir) = sample_dir("real_frame_targets_follow_posecnn") else {
        return;
    };
    let frame = Dataset::open(&dir)
        .expect("open")
        .frame(&FrameId::Video { video: 0, frame: 1 })
        .expect("frame");
    let t = frame.targets().expect("targets");
    let n = t.num_pixels();
    let weighted = t
        .vertex_weight
        .iter()
        .filter(|w| **w == VERTEX_WEIGHT_INSIDE)
        .count();
    assert_eq!(
        weighted,
        18265 + 20100 + 22265,
        "every object pixel is weighted"
    );
    assert_eq!(
        t.vertex_weight
            .iter()
            .filter(|w| **w != 0.0 && **w != VERTEX_WEIGHT_INSIDE)
            .count(),
        0
    );
    for (k, object) in t.objects.iter().enumerate() {
        let z = frame.meta.poses[k][(2, 3)];
        let r = frame.meta.cam_from_obj(k).expect("pose").rotation;
        assert!(object.wxyz[0] >= 0.0);
        assert!(rotation_from_wxyz(object.wxyz).angle_to(&r) < 1e-6);
        assert_eq!(object.pixels, [18265, 20100, 22265][k]);
        let c = object.center_px;
        for p in (0..n)
            .filter(|p| t.label[*p] == object.class_id.0)
            .step_by(101)
        {
            let (u, v) = ((p % t.width) as f64, (p / t.width) as f64);
            let (nx, ny) = (f64::from(t.vertex[p]), f64::from(t.vertex[n + p]));
            assert!(((nx * nx + ny * ny).sqrt() - 1.0).abs() < 1e-5);
            // The direction points at the centre: its cross product with (c − p) vanishes.
            let (dx, dy) = (c[0] - u, c[1] - v);
            assert!(
                (nx * dy - ny * dx).abs() < 1e-4 * (dx.hypot(dy) + 1.0) && nx * dx + ny * dy > 0.0
            );
            assert!((f64::from(t.vertex[2 * n + p]) - z.ln()).abs() < 1e-6);
            for j in 0..4 {
                assert_eq!(t.quaternion[j * n + p], object.wxyz[j]);
            }
        }
    }
    for p in (0..n).filter(|p| t.label[*p] == 0) {
        assert_eq!(t.vertex_weight[p], 0.0);
        assert_eq!(
            (t.vertex[p], t.vertex[n + p], t.vertex[2 * n + p]),
            (0.0, 0.0, 0.0)
        );
        assert_eq!(t.quaternion[p], 0.0);
    }
}

#[test]
fn downsampling_keeps_centres_consistent_with_intrinsics() {
    let dir = tempfile::tempdir().expect("tempdir");
    write_tiny_dataset(dir.path(), 1, 0);
    let frame = Dataset::open(dir.path())
        .expect("open")
        .frame(&FrameId::Video { video: 0, frame: 1 })
        .expect("frame");
    let small = downsample_frame(&frame, 2).expect("downsample");
    assert_eq!((small.width, small.height), (TINY_W / 2, TINY_H / 2));
    let k = small.meta.intrinsic_matrix;
    assert_eq!(k[(0, 0)], frame.meta.intrinsic_matrix[(0, 0)] / 2.0);
    for (i, pose) in small.meta.poses.iter().enumerate() {
        let t: Vector3<f64> = pose.fixed_view::<3, 1>(0, 3).into_owned();
        let c = k * t / t.z;
        assert!(
            (c.x - small.meta.center[i][0]).abs() < 1e-9
                && (c.y - small.meta.center[i][1]).abs() < 1e-9
        );
    }
    // Labels are sampled, never blended; colour is the mean of each 2×2 block.
    assert!(small.label.iter().all(|l| frame.label.contains(l)));
    let (w, sw) = (TINY_W as usize, (TINY_W / 2) as usize);
    for (v, u) in [(0usize, 0usize), (2, 3), (5, 7)] {
        let mean = (0..4)
            .map(|i| u32::from(frame.color.as_raw()[((2 * v + i / 2) * w + 2 * u + i % 2) * 3]))
            .sum::<u32>() as f32
            / 4.0;
        let got = f32::from(small.color.as_raw()[(v * sw + u) * 3]);
        assert!((got - mean).abs() <= 0.5, "({u}, {v}): {got} vs {mean}");
    }
    let targets = small.targets().expect("targets");
    assert_eq!(targets.width, sw);
    assert!(targets.vertex_weight.iter().any(|w| *w > 0.0));
}
