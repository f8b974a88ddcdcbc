//! Shared helpers: the locator of the real LM-O sample and a scratch folder for bad files.

use std::path::{Path, PathBuf};

/// The environment variable that points at the BOP LM-O sample folder.
pub(crate) const SAMPLE_ENV: &str = "BOP_LMO_SAMPLE";

/// The real sample folder (`BOP_LMO_SAMPLE`, else `../shared/data/bop-lmo-sample` beside the
/// workspace), or `None` after printing why the calling test returns early.
pub(crate) fn sample_dir(test: &str) -> Option<PathBuf> {
    let dir = std::env::var_os(SAMPLE_ENV)
        .map(PathBuf::from)
        .unwrap_or_else(|| {
            PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../../shared/data/bop-lmo-sample")
        });
    if dir.join("test/000002/scene_gt.json").is_file() {
        Some(dir)
    } else {
        #[allow(
            clippy::print_stderr,
            reason = "a test that returns early must say why"
        )]
        {
            eprintln!(
                "{test}: skipped, the BOP LM-O sample is not at {} (set {SAMPLE_ENV})",
                dir.display()
            );
        }
        None
    }
}

/// Writes `bytes` to `name` in `dir` and returns the path.
pub(crate) fn write(dir: &Path, name: &str, bytes: impl AsRef<[u8]>) -> PathBuf {
    let path = dir.join(name);
    std::fs::write(&path, bytes).expect("writing a test file");
    path
}

/// The error's message, which must name `path`.
pub(crate) fn message_naming<T: std::fmt::Debug>(
    result: bop_data::Result<T>,
    path: &Path,
) -> String {
    let message = result.expect_err("the input must be refused").to_string();
    assert!(
        message.contains(&path.display().to_string()),
        "`{message}` does not name {}",
        path.display()
    );
    message
}
