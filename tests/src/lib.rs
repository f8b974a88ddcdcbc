//! End-to-end tests of the workspace, and the locator of the real YCB-Video sample frame.
//!
//! The sample is read where it lies (`YCB_SAMPLE_DIR`, default `../shared/data/ycb-video-sample`
//! relative to the workspace root) and is never copied into the repository.

use std::path::{Path, PathBuf};

/// Environment variable that points at the real YCB-Video sample folder.
pub const YCB_SAMPLE_ENV: &str = "YCB_SAMPLE_DIR";

/// The workspace root (the parent of this package's folder).
pub fn workspace_root() -> PathBuf {
    let here = PathBuf::from(env!("CARGO_MANIFEST_DIR"));
    here.parent().map(PathBuf::from).unwrap_or(here)
}

/// Where the sample is looked for: `dir` if given, else the workspace default.
/// `Ok` when the folder holds the sample frame's meta file, `Err` with the folder looked at otherwise.
pub fn locate_sample(dir: Option<&Path>) -> Result<PathBuf, PathBuf> {
    let dir = match dir {
        Some(d) => d.to_path_buf(),
        None => workspace_root().join("../shared/data/ycb-video-sample"),
    };
    if dir.join("data/0000/000001-meta.mat").is_file() {
        Ok(dir)
    } else {
        Err(dir)
    }
}

/// The real YCB-Video sample folder, or `None` after printing why the calling test skips.
pub fn ycb_sample_dir(test: &str) -> Option<PathBuf> {
    let env = std::env::var_os(YCB_SAMPLE_ENV).map(PathBuf::from);
    match locate_sample(env.as_deref()) {
        Ok(dir) => Some(dir),
        Err(dir) => {
            #[allow(clippy::print_stderr, reason = "a skipped test must say why")]
            {
                eprintln!(
                    "{test}: skipped, the real YCB-Video sample is not at {} (set {YCB_SAMPLE_ENV})",
                    dir.display()
                );
            }
            None
        }
    }
}
