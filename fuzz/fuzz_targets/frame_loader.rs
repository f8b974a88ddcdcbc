//! Fuzz target: loading a frame and building its training targets must never panic when any one of
//! the frame's five files (colour, depth, label PNG, meta.mat, box.txt) holds arbitrary bytes.
//!
//! The first input byte picks the file, the rest is its content; the other four files stay valid.
#![no_main]

use libfuzzer_sys::fuzz_target;
use nalgebra::{Matrix3, Matrix3x4};
use std::path::PathBuf;
use std::sync::OnceLock;
use frames::files::{write_depth_png, write_label_png, write_rgb8_png};
use frames::{ClassId, FrameId, FrameMeta};
use ycb_data::mat::write_meta;
use ycb_data::{Dataset, MetaFile};

const W: u32 = 8;
const H: u32 = 6;
const SUFFIXES: [&str; 5] = ["color.png", "depth.png", "label.png", "meta.mat", "box.txt"];

/// A one-frame dataset in a per-process scratch folder, and the valid bytes of each of its files.
fn fixture() -> &'static (PathBuf, Vec<Vec<u8>>) {
    static FIXTURE: OnceLock<(PathBuf, Vec<Vec<u8>>)> = OnceLock::new();
    FIXTURE.get_or_init(|| {
        let root = std::env::temp_dir().join(format!("convposecnn-fuzz-frame-{}", std::process::id()));
        let dir = root.join("data/0000");
        std::fs::create_dir_all(&dir).expect("scratch folder");
        let stem = dir.join("000001-");
        let mut label = vec![0u8; (W * H) as usize];
        label[10..20].fill(14);
        write_rgb8_png(&PathBuf::from(format!("{}color.png", stem.display())), &vec![90; (W * H * 3) as usize], W, H)
            .expect("colour");
        write_depth_png(&PathBuf::from(format!("{}depth.png", stem.display())), &vec![6000; (W * H) as usize], W, H)
            .expect("depth");
        write_label_png(&PathBuf::from(format!("{}label.png", stem.display())), &label, W, H).expect("label");
        let mut pose = Matrix3x4::zeros();
        pose.fixed_view_mut::<3, 3>(0, 0).copy_from(&Matrix3::identity());
        pose[(2, 3)] = 0.6;
        let meta = MetaFile {
            frame: FrameMeta {
                cls_indexes: vec![ClassId(14)],
                poses: vec![pose],
                center: vec![[4.0, 3.0]],
                intrinsic_matrix: Matrix3::new(13.3, 0.0, 3.9, 0.0, 13.3, 3.0, 0.0, 0.0, 1.0),
            },
            factor_depth: 10000.0,
            rotation_translation_matrix: Some(Matrix3x4::identity()),
            vertmap: None,
        };
        write_meta(&PathBuf::from(format!("{}meta.mat", stem.display())), &meta).expect("meta");
        std::fs::write(format!("{}box.txt", stem.display()), "025_mug 1 1 6 4\n").expect("box");
        let originals = SUFFIXES
            .iter()
            .map(|s| std::fs::read(format!("{}{s}", stem.display())).expect("fixture file"))
            .collect();
        (root, originals)
    })
}

fuzz_target!(|data: &[u8]| {
    let Some((&selector, content)) = data.split_first() else { return };
    let (root, originals) = fixture();
    let which = selector as usize % SUFFIXES.len();
    let path = root.join(format!("data/0000/000001-{}", SUFFIXES[which]));
    std::fs::write(&path, content).expect("scratch write");
    if let Ok(dataset) = Dataset::open(root) {
        if let Ok(frame) = dataset.frame(&FrameId::Video { video: 0, frame: 1 }) {
            let _ = frame.targets();
        }
    }
    std::fs::write(&path, &originals[which]).expect("scratch restore");
});
