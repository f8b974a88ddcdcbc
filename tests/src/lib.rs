//! End-to-end tests of the workspace, and the locators of the real YCB-Video sample frame and of
//! the real LM-O sample in the BOP format.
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

/// Environment variable that points at the real LM-O sample folder (BOP format).
pub const BOP_LMO_SAMPLE_ENV: &str = "BOP_LMO_SAMPLE";

/// The real LM-O sample (`BOP_LMO_SAMPLE`, default `../shared/data/bop-lmo-sample` relative to the
/// workspace root) when it holds the golden files and image 3's depth; `None` after printing why
/// `test` skips.
pub fn bop_lmo_sample(test: &str) -> Option<PathBuf> {
    let dir = std::env::var_os(BOP_LMO_SAMPLE_ENV)
        .map(PathBuf::from)
        .unwrap_or_else(|| workspace_root().join("../shared/data/bop-lmo-sample"));
    if dir.join("golden/expected.json").is_file()
        && dir.join("test/000002/depth/000003.png").is_file()
    {
        return Some(dir);
    }
    #[allow(clippy::print_stderr, reason = "a skipped test must say why")]
    {
        eprintln!(
            "{test}: skipped, the LM-O sample is not at {} (set {BOP_LMO_SAMPLE_ENV})",
            dir.display()
        );
    }
    None
}
