//! Running the built binary, and the tiny datasets the tests share.

use std::path::{Path, PathBuf};
use std::process::Output;
use std::sync::OnceLock;

/// Runs `convposecnn` with `args`.
pub(crate) fn run(args: &[&str]) -> Output {
    std::process::Command::new(env!("CARGO_BIN_EXE_convposecnn"))
        .args(args)
        .output()
        .expect("the binary starts")
}

/// Runs `convposecnn` and fails the test with its stderr unless it succeeds; returns stdout.
pub(crate) fn run_ok(args: &[&str]) -> String {
    let out = run(args);
    assert!(
        out.status.success(),
        "convposecnn {args:?} failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8_lossy(&out.stdout).into_owned()
}

/// The path as a `&str` argument.
pub(crate) fn arg(p: &Path) -> &str {
    p.to_str().expect("temporary paths are UTF-8")
}

fn synthesize(
    cell: &'static OnceLock<(tempfile::TempDir, PathBuf)>,
    frames: &str,
    width: &str,
    height: &str,
) -> &'static Path {
    let (_, root) = cell.get_or_init(|| {
        let dir = tempfile::tempdir().expect("a temporary folder");
        let root = dir.path().join("data");
        run_ok(&[
            "synth",
            "--out",
            arg(&root),
            "--frames",
            frames,
            "--width",
            width,
            "--height",
            height,
            "--objects-per-frame",
            "2..3",
            "--seed",
            "3",
        ]);
        (dir, root)
    });
    root
}

/// 16 frames at 160×128, for training and evaluation.
pub(crate) fn small_dataset() -> &'static Path {
    static DIR: OnceLock<(tempfile::TempDir, PathBuf)> = OnceLock::new();
    synthesize(&DIR, "16", "160", "128")
}

/// 8 frames at YCB-Video's 640×480, for the oracle.
pub(crate) fn full_resolution_dataset() -> &'static Path {
    static DIR: OnceLock<(tempfile::TempDir, PathBuf)> = OnceLock::new();
    synthesize(&DIR, "8", "640", "480")
}

/// Parses a JSON file.
pub(crate) fn json(path: &Path) -> serde_json::Value {
    let text = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    serde_json::from_str(&text).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}
