//! Shared helpers: the locator of the real YCB-Video sample and small synthetic metas.

use std::path::PathBuf;

use nalgebra::{Matrix3, Matrix3x4, Rotation3, Vector3};
use ycb_data::{ClassId, FrameMeta, Vertmap};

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
pub(crate) fn synthetic_meta(n: usize, vertmap: Option<(usize, usize)>) -> FrameMeta {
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
    FrameMeta {
        cls_indexes: classes,
        poses,
        center,
        factor_depth: 10000.0,
        intrinsic_matrix: Matrix3::new(
            1066.778, 0.0, 312.9869, 0.0, 1067.487, 241.3109, 0.0, 0.0, 1.0,
        ),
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
