//! The orchestrator tests' fixtures: tiny synthetic datasets generated once per test binary.

use convposecnn::options::{ObjectsPerFrame, SynthOptions};
use convposecnn::progress::Silent;
use std::path::{Path, PathBuf};
use std::sync::OnceLock;

fn synthesize(
    cell: &'static OnceLock<(tempfile::TempDir, PathBuf)>,
    frames: usize,
    width: u32,
    height: u32,
) -> &'static Path {
    let (_, root) = cell.get_or_init(|| {
        let dir = tempfile::tempdir().expect("a temporary folder");
        let root = dir.path().join("tiny");
        let opts = SynthOptions {
            out: root.clone(),
            frames,
            seed: 7,
            width,
            height,
            objects_per_frame: ObjectsPerFrame::new(2, 3).expect("a valid range"),
            classes: convposecnn::ClassSubset::all(),
            backgrounds: None,
            format: convposecnn::options::DatasetFormat::Ycb,
        };
        convposecnn::synth(&opts, &mut Silent).expect("synthesis of a tiny dataset");
        (dir, root)
    });
    root
}

/// A 160×128 dataset of 24 frames (train, val and keyframes), for training; kept for the whole run.
pub(crate) fn tiny_dataset() -> &'static Path {
    static DIR: OnceLock<(tempfile::TempDir, PathBuf)> = OnceLock::new();
    synthesize(&DIR, 24, 160, 128)
}

/// A 640×480 dataset of 8 frames: YCB-Video's resolution, at which the Hough layer's integer centres are exact enough.
pub(crate) fn full_resolution_dataset() -> &'static Path {
    static DIR: OnceLock<(tempfile::TempDir, PathBuf)> = OnceLock::new();
    synthesize(&DIR, 8, 640, 480)
}
