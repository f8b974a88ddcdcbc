//! The real sample frame through `Dataset`, and the dataset layout on generated tiny datasets.

use std::collections::BTreeMap;

use frames::FrameId;
use ycb_data::{Dataset, EXTENTS_M, class_name, frame_file};

use crate::common::{TINY_H, TINY_W, sample_dir, tiny_label, tiny_meta, write_tiny_dataset};

#[test]
fn real_frame_png_statistics_match_pil() {
    let Some(dir) = sample_dir("real_frame_png_statistics_match_pil") else {
        return;
    };
    let want: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(dir.join("expected-000001.json")).expect("json"),
    )
    .expect("json");
    let dataset = Dataset::open(&dir).expect("open");
    let id: FrameId = "0000/000001".parse().expect("id");
    let frame = dataset.frame(&id).expect("the sample frame loads");
    assert_eq!((frame.width, frame.height), (640, 480));

    let color_sum: u64 = frame.color.as_raw().iter().map(|v| u64::from(*v)).sum();
    assert_eq!(color_sum, want["color_png"]["sum"].as_u64().expect("sum"));

    let (_, _, depth) =
        frames::files::read_depth_png(&frame_file(&dir, &id, "-depth.png")).expect("depth");
    let depth_sum: u64 = depth.iter().map(|v| u64::from(*v)).sum();
    assert_eq!(depth_sum, want["depth_png"]["sum"].as_u64().expect("sum"));
    let nonzero = depth.iter().filter(|v| **v > 0).count() as u64;
    assert_eq!(
        nonzero,
        want["depth_png"]["nonzero"].as_u64().expect("nonzero")
    );
    assert_eq!(
        u64::from(depth[240 * 640 + 320]),
        want["depth_png"]["value_at_240_320"].as_u64().expect("v")
    );
    // depth_m is the raw value over factor_depth.
    for i in (0..depth.len()).step_by(997) {
        assert!((f64::from(frame.depth_m[i]) - f64::from(depth[i]) / 10000.0).abs() < 1e-6);
    }

    let mut counts = BTreeMap::new();
    for l in &frame.label {
        *counts.entry(l.to_string()).or_insert(0u64) += 1;
    }
    let want_counts: BTreeMap<String, u64> = want["label_png"]["pixel_counts"]
        .as_object()
        .expect("counts")
        .iter()
        .map(|(k, v)| (k.clone(), v.as_u64().expect("count")))
        .collect();
    assert_eq!(counts, want_counts);

    let names: Vec<&str> = frame.boxes.iter().map(|b| class_name(b.class_id)).collect();
    assert_eq!(names, ["009_gelatin_box", "025_mug", "061_foam_brick"]);
    assert_eq!(frame.boxes[0].box_px, [185.27, 131.89, 324.51, 322.94]);
}

#[test]
fn real_models_and_image_sets() {
    let Some(dir) = sample_dir("real_models_and_image_sets") else {
        return;
    };
    let dataset = Dataset::open(&dir).expect("open");
    assert_eq!(
        dataset.image_set("val").expect("val"),
        vec![FrameId::Video { video: 0, frame: 1 }]
    );
    assert_eq!(dataset.image_set("keyframe").expect("keyframe").len(), 1);
    let models = dataset.models().expect("models");
    assert_eq!(models.len(), 21);
    for model in &models {
        assert_eq!(model.points.len(), 2621, "{}", model.name);
        let table = EXTENTS_M[model.class_id.index()];
        for (axis, (found, want)) in model.extents_m.iter().zip(table).enumerate() {
            let diff = (f64::from(*found) - want).abs();
            assert!(diff < 2e-3, "{} axis {axis}: {found} vs {want}", model.name);
        }
    }
}

#[test]
fn tiny_dataset_reads_back_what_was_written() {
    let dir = tempfile::tempdir().expect("tempdir");
    write_tiny_dataset(dir.path(), 2, 1);
    let dataset = Dataset::open(dir.path()).expect("open");
    let train = dataset.image_set("train").expect("train");
    assert_eq!(train.len(), 2);
    assert_eq!(
        dataset.synthetic_frames().expect("syn"),
        vec![FrameId::Synthetic { index: 0 }]
    );

    let real = dataset.frame(&train[1]).expect("real frame");
    let meta = tiny_meta(2).frame;
    assert_eq!(real.meta.cls_indexes, meta.cls_indexes);
    assert_eq!(real.label, tiny_label(&meta));
    assert_eq!((real.width, real.height), (TINY_W, TINY_H));
    assert!(real.alpha.is_none());
    assert_eq!(real.boxes.len(), 2);
    // Depth went through 16-bit PNG units at factor 10000: 0.1 mm resolution.
    let first_fg = real
        .label
        .iter()
        .position(|l| *l != 0)
        .expect("an object pixel");
    assert!((real.depth_m[first_fg] - (0.5 + first_fg as f32 * 1e-3)).abs() < 6e-5);

    let syn = dataset
        .frame(&FrameId::Synthetic { index: 0 })
        .expect("synthetic frame");
    let alpha = syn.alpha.as_ref().expect("synthetic colour is RGBA");
    for (a, l) in alpha.iter().zip(&syn.label) {
        assert_eq!(*a == 0, *l == 0);
    }
    assert_eq!(
        syn.background_mask(),
        syn.label.iter().map(|l| *l == 0).collect::<Vec<_>>()
    );
    assert!(syn.boxes.is_empty());
    let syn_meta = ycb_data::mat::read_meta(&frame_file(dir.path(), &syn.id, "-meta.mat"))
        .expect("synthetic meta");
    assert_eq!(syn_meta.factor_depth, 1000.0);
}
