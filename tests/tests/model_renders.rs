//! `synth --models-of`: renders of the real LM-O models (the sample's PLY meshes in their vertex
//! colours, through its camera) as a `train_pbr` split that the BOP reader and the loader take.

use std::path::Path;
use std::sync::Arc;

use bop_data::{BopFrames, read_mask, read_scene_gt};
use frames::{BatchSampler, FrameOptions, FrameSource, LoaderConfig};
use nalgebra::Vector3;
use ycb_synth::{ModelRenderConfig, render_models};

/// A BOP dataset of the sample's camera and models alone.
fn models_only(sample: &Path, out: &Path) {
    std::fs::create_dir_all(out.join("models")).expect("models/");
    std::fs::copy(sample.join("camera.json"), out.join("camera.json")).expect("camera.json");
    for entry in std::fs::read_dir(sample.join("models")).expect("models/") {
        let path = entry.expect("an entry").path();
        let name = path.file_name().expect("a name").to_owned();
        std::fs::copy(&path, out.join("models").join(name)).expect("a model");
    }
}

#[test]
fn renders_of_the_lm_o_models_are_a_split_that_the_reader_and_the_loader_take() {
    let Some(sample) = convposecnn_e2e::bop_lmo_sample("renders of the LM-O models") else {
        return;
    };
    let dir = tempfile::tempdir().expect("tempdir");
    models_only(&sample, dir.path());
    let cfg = ModelRenderConfig {
        images_per_scene: 2,
        ..ModelRenderConfig::lm_o(dir.path(), 4)
    };
    let summary = render_models(&cfg, &mut |_, _| {}).expect("render");
    assert_eq!(
        (
            summary.scenes,
            summary.images,
            summary.instances,
            summary.objects
        ),
        (2, 4, 32, 8)
    );
    assert_eq!((summary.width, summary.height), (640, 480));
    let leftovers: Vec<_> = std::fs::read_dir(dir.path())
        .expect("the dataset")
        .flatten()
        .filter(|e| {
            e.file_name()
                .to_string_lossy()
                .starts_with(".train_pbr.partial")
        })
        .collect();
    assert!(leftovers.is_empty(), "{leftovers:?}");

    let frames = BopFrames::open(dir.path()).expect("the reader opens the dataset");
    let ids = frames.image_set("train_pbr").expect("train_pbr");
    assert_eq!(ids.len(), 4);
    let mut ape_pixels = 0;
    let mut ape_rgb = [0f64; 3];
    for scene in 0..2u32 {
        let scene_dir = dir.path().join(format!("train_pbr/{scene:06}"));
        let gt = read_scene_gt(&scene_dir.join("scene_gt.json")).expect("scene_gt.json");
        for (im_id, poses) in &gt {
            // Every object origin in the image, at the LM-O distances (the scene is at most
            // 0.42 m across, and the aim strays by 6 cm).
            for pose in poses {
                let t = pose.t_mm;
                let (u, v) = (
                    572.4114 * t.x / t.z + 325.2611,
                    573.57043 * t.y / t.z + 242.04899,
                );
                assert!(
                    (0.0..640.0).contains(&u) && (0.0..480.0).contains(&v),
                    "{u} {v}"
                );
                assert!(
                    (346.0 - 500.0..1500.0 + 500.0).contains(&t.norm()),
                    "{}",
                    t.norm()
                );
            }
            // Upright: the model z axes of a scene's objects lean at most 10° each from one up.
            let z = |k: usize| -> Vector3<f64> { poses[k].r.column(2).into() };
            for k in 1..poses.len() {
                let angle = z(0).dot(&z(k)).clamp(-1.0, 1.0).acos().to_degrees();
                assert!(angle <= 20.0 + 1e-9, "objects 0 and {k} differ by {angle}°");
            }
            // The ape's visible pixels show its brown-red vertex colours.
            let frame = frames
                .frame_with(
                    &format!("train_pbr/{scene:06}/{im_id:06}")
                        .parse()
                        .expect("the image's id"),
                    &FrameOptions::for_training(),
                )
                .expect("the frame loads");
            let ape = poses.iter().position(|p| p.obj_id == 1).expect("the ape");
            let (_, _, mask) =
                read_mask(&scene_dir.join(format!("mask_visib/{im_id:06}_{ape:06}.png")))
                    .expect("its mask");
            for (i, _) in mask.iter().enumerate().filter(|(_, m)| **m) {
                ape_pixels += 1;
                for (k, sum) in ape_rgb.iter_mut().enumerate() {
                    *sum += f64::from(frame.color.as_raw()[3 * i + k]);
                }
            }
        }
    }
    assert!(ape_pixels > 100, "{ape_pixels} ape pixels");
    let [r, g, b] = ape_rgb.map(|s| s / f64::from(ape_pixels));
    assert!(
        r > g + 15.0 && r > b + 15.0,
        "the ape's mean colour {r:.0} {g:.0} {b:.0}"
    );

    // The loader takes the split as synthetic frames, with the backgrounds they were drawn with.
    let config = LoaderConfig {
        synthetic_probability: 1.0,
        real_image_set: "train_pbr".to_string(),
        synthetic_image_set: Some("train_pbr".to_string()),
        augment: None,
        workers: 1,
        ..LoaderConfig::posecnn(3)
    };
    let source: Arc<dyn FrameSource> = Arc::new(frames);
    let sampler = BatchSampler::new(source.clone(), config).expect("sampler");
    for sample in sampler.batch(0).expect("a batch").samples {
        let frame = source
            .frame_with(&sample.id, &FrameOptions::for_training())
            .expect("frame");
        assert_eq!(sample.image.as_raw(), frame.color.as_raw(), "{}", sample.id);
    }

    // A second render refuses the split it would overwrite and leaves it as it was.
    let before = std::fs::read(dir.path().join("train_pbr/000000/rgb/000000.png")).expect("rgb");
    let refused = render_models(&cfg, &mut |_, _| {}).expect_err("the split exists");
    assert!(refused.to_string().contains("train_pbr"), "{refused}");
    let after = std::fs::read(dir.path().join("train_pbr/000000/rgb/000000.png")).expect("rgb");
    assert_eq!(before, after);
}
