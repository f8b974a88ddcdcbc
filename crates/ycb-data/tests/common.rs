//! Shared helpers: the locator of the real YCB-Video sample and small synthetic metas.

use std::path::PathBuf;

use frames::{ClassId, FrameMeta};
use nalgebra::{Matrix3, Matrix3x4, Rotation3, Vector3};
use ycb_data::{MetaFile, Vertmap};

/// The real sample folder (`YCB_SAMPLE_DIR`, else `../shared/data/ycb-video-sample` beside the
/// workspace), or `None` after printing why the calling test returns early.
pub(crate) fn sample_dir(test: &str) -> Option<PathBuf> {
    let dir = std::env::var_os("YCB_SAMPLE_DIR")
        .map(PathBuf::from)
        .unwrap_or_else(|| {
            PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../../shared/data/ycb-video-sample")
        });
    if dir.join("data/0000/000001-meta.mat").is_file() {
        Some(dir)
    } else {
        #[allow(
            clippy::print_stderr,
            reason = "a test that returns early must say why"
        )]
        {
            eprintln!(
                "{test}: skipped, the real YCB-Video sample is not at {} (set YCB_SAMPLE_DIR)",
                dir.display()
            );
        }
        None
    }
}

/// A meta with `n` objects, non-trivial poses and an optional small vertmap.
pub(crate) fn synthetic_meta(n: usize, vertmap: Option<(usize, usize)>) -> MetaFile {
    let classes: Vec<ClassId> = (0..n).map(|k| ClassId((k * 5 % 21 + 1) as u8)).collect();
    let poses = (0..n)
        .map(|k| {
            let r = Rotation3::from_scaled_axis(
                Vector3::new(1.0, 2.0, 0.5 + k as f64).normalize() * (0.3 + k as f64),
            );
            let mut m = Matrix3x4::zeros();
            m.fixed_view_mut::<3, 3>(0, 0).copy_from(r.matrix());
            m.fixed_view_mut::<3, 1>(0, 3).copy_from(&Vector3::new(
                0.01 * k as f64 - 0.02,
                -0.0312345678901,
                0.6 + 0.1 * k as f64,
            ));
            m
        })
        .collect();
    let center = (0..n)
        .map(|k| [300.123456789 + k as f64, 200.5 - k as f64 * 3.25])
        .collect();
    MetaFile {
        frame: FrameMeta {
            cls_indexes: classes,
            poses,
            center,
            intrinsic_matrix: Matrix3::new(
                1066.778, 0.0, 312.9869, 0.0, 1067.487, 241.3109, 0.0, 0.0, 1.0,
            ),
        },
        factor_depth: 10000.0,
        rotation_translation_matrix: Some(Matrix3x4::from_fn(|r, c| {
            (r * 4 + c) as f64 * 0.1 - 0.55
        })),
        vertmap: vertmap.map(|(width, height)| Vertmap {
            width,
            height,
            data: (0..width * height * 3)
                .map(|i| (i as f32 * 0.37).sin() * 0.05)
                .collect(),
        }),
    }
}

/// Frame size of the tiny generated datasets.
pub(crate) const TINY_W: u32 = 16;
pub(crate) const TINY_H: u32 = 12;

/// The label of a tiny frame: class `classes[0]` in the left block, `classes[1]` in the right one.
pub(crate) fn tiny_label(meta: &FrameMeta) -> Vec<u8> {
    (0..TINY_H)
        .flat_map(|v| (0..TINY_W).map(move |u| (u, v)))
        .map(|(u, v)| {
            if (3..9).contains(&v) && (2..7).contains(&u) {
                meta.cls_indexes[0].0
            } else if (4..10).contains(&v) && (9..14).contains(&u) && meta.cls_indexes.len() > 1 {
                meta.cls_indexes[1].0
            } else {
                0
            }
        })
        .collect()
}

/// Writes one frame's files at `stem` (`…/000001`): colour (RGBA when `alpha`), depth, label, meta, box.
pub(crate) fn write_tiny_frame(stem: &std::path::Path, meta: &MetaFile, alpha: bool) {
    use frames::files::{
        depth_png_from_m, write_depth_png, write_label_png, write_rgb8_png, write_rgba8_png,
    };
    let file = |suffix: &str| {
        let mut s = stem.as_os_str().to_os_string();
        s.push(suffix);
        PathBuf::from(s)
    };
    std::fs::create_dir_all(stem.parent().expect("a parent")).expect("mkdir");
    let label = tiny_label(&meta.frame);
    let n = (TINY_W * TINY_H) as usize;
    if alpha {
        let rgba: Vec<u8> = (0..n)
            .flat_map(|i| {
                [
                    (i * 7 % 256) as u8,
                    (i * 3 % 256) as u8,
                    200,
                    if label[i] == 0 { 0 } else { 255 },
                ]
            })
            .collect();
        write_rgba8_png(&file("-color.png"), &rgba, TINY_W, TINY_H).expect("color");
    } else {
        let rgb: Vec<u8> = (0..n)
            .flat_map(|i| [(i * 7 % 256) as u8, (i * 3 % 256) as u8, 100])
            .collect();
        write_rgb8_png(&file("-color.png"), &rgb, TINY_W, TINY_H).expect("color");
    }
    let depth_m: Vec<f32> = (0..n)
        .map(|i| {
            if label[i] == 0 {
                0.0
            } else {
                0.5 + i as f32 * 1e-3
            }
        })
        .collect();
    write_depth_png(
        &file("-depth.png"),
        &depth_png_from_m(&depth_m, meta.factor_depth),
        TINY_W,
        TINY_H,
    )
    .expect("depth");
    write_label_png(&file("-label.png"), &label, TINY_W, TINY_H).expect("label");
    ycb_data::mat::write_meta(&file("-meta.mat"), meta).expect("meta");
    if !alpha {
        let boxes: String = meta
            .frame
            .cls_indexes
            .iter()
            .map(|c| format!("{} 1.25 2.5 8.0 9.75\n", ycb_data::class_name(*c)))
            .collect();
        std::fs::write(file("-box.txt"), boxes).expect("box");
    }
}

/// A tiny dataset: `real` frames `0000/00000k` listed in `train.txt`, `synthetic` frames in `data_syn/`.
pub(crate) fn write_tiny_dataset(root: &std::path::Path, real: usize, synthetic: usize) {
    let classes: String = ycb_data::CLASS_NAMES[1..]
        .iter()
        .map(|n| format!("{n}\n"))
        .collect();
    std::fs::write(root.join("classes.txt"), classes).expect("classes");
    std::fs::create_dir_all(root.join("image_sets")).expect("mkdir");
    let train: String = (1..=real).map(|k| format!("0000/{k:06}\n")).collect();
    std::fs::write(root.join("image_sets/train.txt"), train).expect("train");
    for k in 1..=real {
        let mut meta = tiny_meta(k);
        meta.factor_depth = 10000.0;
        write_tiny_frame(&root.join(format!("data/0000/{k:06}")), &meta, false);
    }
    for k in 0..synthetic {
        let mut meta = tiny_meta(k + 100);
        meta.factor_depth = 1000.0;
        write_tiny_frame(&root.join(format!("data_syn/{k:06}")), &meta, true);
    }
}

/// A two-object meta whose centres lie inside the tiny frame.
pub(crate) fn tiny_meta(seed: usize) -> MetaFile {
    let mut file = synthetic_meta(2, None);
    let meta = &mut file.frame;
    meta.cls_indexes = vec![
        ClassId((seed % 21 + 1) as u8),
        ClassId(((seed + 7) % 21 + 1) as u8),
    ];
    meta.intrinsic_matrix = Matrix3::new(20.0, 0.0, 7.5, 0.0, 20.0, 5.5, 0.0, 0.0, 1.0);
    for (k, pose) in meta.poses.iter_mut().enumerate() {
        let t = Vector3::new(if k == 0 { -0.1 } else { 0.1 }, 0.02, 0.8);
        pose.fixed_view_mut::<3, 1>(0, 3).copy_from(&t);
        let c = meta.intrinsic_matrix * t / t.z;
        meta.center[k] = [c.x, c.y];
    }
    file
}
