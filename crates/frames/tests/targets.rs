//! Training targets of frames built in memory: the compact per-pixel form and instance maps.

use frames::build_targets;
use frames::targets::VERTEX_WEIGHT_INSIDE;

use crate::common::{TINY_H, TINY_W, tiny_label, tiny_meta};

#[test]
fn dense_view_puts_targets_only_in_the_gt_class_channel() {
    let meta = tiny_meta(4);
    let label = tiny_label(&meta);
    let t = build_targets(&meta, &label, None, TINY_W as usize, TINY_H as usize).expect("targets");
    for (p, gt) in label.iter().enumerate() {
        for class in 0..22 {
            let (value, weight) = t.dense_vertex(class, 0, p);
            if class != usize::from(*gt) || *gt == 0 {
                assert_eq!((value, weight), (0.0, 0.0));
            } else {
                assert_eq!(weight, VERTEX_WEIGHT_INSIDE);
            }
        }
    }
}

#[test]
fn an_instance_map_gives_two_instances_of_one_class_their_own_targets() {
    // Both objects are of one class, at different centres and depths; the label map alone
    // cannot tell them apart, the instance map can.
    let mut meta = tiny_meta(4);
    meta.cls_indexes[1] = meta.cls_indexes[0];
    meta.poses[1][(2, 3)] = 1.6;
    let label = tiny_label(&meta);
    let n = (TINY_W * TINY_H) as usize;
    let instance: Vec<u8> = (0..n)
        .map(|p| match (label[p], p % TINY_W as usize) {
            (0, _) => 0,
            (_, u) if u < 8 => 1,
            _ => 2,
        })
        .collect();
    let (w, h) = (TINY_W as usize, TINY_H as usize);
    let t = build_targets(&meta, &label, Some(&instance), w, h).expect("targets");
    let by_class = build_targets(&meta, &label, None, w, h).expect("targets");
    assert_eq!(t.objects.len(), 2);
    for k in 0..2 {
        let pixels = instance
            .iter()
            .filter(|i| usize::from(**i) == k + 1)
            .count();
        assert!(pixels > 0);
        assert_eq!(t.objects[k].pixels, pixels);
        let c = meta.center[k];
        for p in (0..n).filter(|p| usize::from(instance[*p]) == k + 1) {
            let (u, v) = ((p % w) as f64, (p / w) as f64);
            let (nx, ny) = (f64::from(t.vertex[p]), f64::from(t.vertex[n + p]));
            // Each pixel points at its own instance's centre and carries its depth.
            assert!(nx * (c[0] - u) + ny * (c[1] - v) > 0.0);
            let z: f64 = meta.poses[k][(2, 3)];
            assert!((f64::from(t.vertex[2 * n + p]) - z.ln()).abs() < 1e-6);
        }
    }
    // Without the map, the second instance's pixels take the first entry of their class.
    let second = (0..n).find(|p| instance[*p] == 2).expect("a pixel");
    let z0: f64 = meta.poses[0][(2, 3)];
    assert!((f64::from(by_class.vertex[2 * n + second]) - z0.ln()).abs() < 1e-6);
    assert!(build_targets(&meta, &label, Some(&instance[1..]), w, h).is_err());
}

#[test]
fn objects_missing_from_the_label_still_appear_with_zero_pixels() {
    let meta = tiny_meta(5);
    let label = vec![0u8; (TINY_W * TINY_H) as usize];
    let t = build_targets(&meta, &label, None, TINY_W as usize, TINY_H as usize).expect("targets");
    assert_eq!(t.objects.len(), 2);
    assert!(t.objects.iter().all(|o| o.pixels == 0));
    assert!(t.vertex_weight.iter().all(|w| *w == 0.0));
}
