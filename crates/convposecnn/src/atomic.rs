//! Atomic file output for the commands: every artefact is written to a temporary sibling, synced and
//! renamed into place by `frames::files`, and interrupted writes are cleaned up.

use crate::error::{Error, Result};
use std::io::Write;
use std::path::Path;

/// Writes `bytes` to `path` atomically and durably (see [`frames::files::write_atomic`], the one
/// implementation).
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    Ok(frames::files::write_atomic(path, bytes)?)
}

/// Like [`write_atomic`], with the content produced by `fill` into a buffered writer.
pub fn write_atomic_with(
    path: &Path,
    fill: impl FnOnce(&mut dyn Write) -> std::io::Result<()>,
) -> Result<()> {
    Ok(frames::files::write_atomic_with(path, fill)?)
}

/// Creates the output folder `dir` when missing and checks that files can be created in it, so that
/// a command stops before its work, not after it, when its results could not be saved.
pub fn prepare_output_dir(dir: &Path) -> Result<()> {
    let fail = |source| Error::OutputDir {
        path: dir.to_path_buf(),
        source,
    };
    std::fs::create_dir_all(dir).map_err(fail)?;
    let probe = frames::files::temporary_path(&dir.join("write-probe"));
    std::fs::File::create(&probe).map_err(fail)?;
    std::fs::remove_file(&probe).map_err(fail)
}

/// Removes `path` if it exists; a missing file is not an error.
pub fn remove_if_present(path: &Path) -> Result<()> {
    Ok(frames::files::remove_if_present(path)?)
}

/// Serialises `value` as pretty JSON into `path`, atomically.
pub fn write_json_atomic(path: &Path, value: &impl serde::Serialize) -> Result<()> {
    let bytes = serde_json::to_vec_pretty(value).map_err(|source| Error::Json {
        path: path.to_path_buf(),
        source,
    })?;
    write_atomic(path, &bytes)
}

/// Removes the temporary files (`.name.<pid>.tmp`) that writes interrupted by a killed process left
/// in `dir`; they are never complete files, so nothing of value is lost.
pub fn remove_interrupted_writes(dir: &Path) -> Result<()> {
    let entries = std::fs::read_dir(dir).map_err(|e| crate::Error::io(dir, e))?;
    for entry in entries.flatten() {
        let name = entry.file_name();
        let name = name.to_string_lossy();
        if frames::files::is_interrupted_write(&name) {
            let path = entry.path();
            std::fs::remove_file(&path).map_err(|e| crate::Error::io(&path, e))?;
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_write_replaces_the_file_and_leaves_no_temporary() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("sub/out.txt");
        write_atomic(&path, b"one").unwrap();
        write_atomic(&path, b"two").unwrap();
        assert_eq!(std::fs::read(&path).unwrap(), b"two");
        let names: Vec<_> = std::fs::read_dir(path.parent().unwrap())
            .unwrap()
            .map(|e| e.unwrap().file_name())
            .collect();
        assert_eq!(names, vec![std::ffi::OsString::from("out.txt")]);
    }

    #[test]
    fn an_output_folder_under_a_file_is_refused_by_name() {
        let dir = tempfile::tempdir().unwrap();
        prepare_output_dir(&dir.path().join("new/out")).unwrap();
        assert!(dir.path().join("new/out").is_dir());
        assert_eq!(
            std::fs::read_dir(dir.path().join("new/out"))
                .unwrap()
                .count(),
            0
        );
        let file = dir.path().join("file");
        std::fs::write(&file, b"").unwrap();
        let err = prepare_output_dir(&file.join("out")).unwrap_err();
        assert!(
            err.to_string().starts_with(&format!(
                "cannot write to the output folder {}",
                file.join("out").display()
            )),
            "{err}"
        );
    }

    #[test]
    fn a_failing_writer_keeps_the_old_file_and_removes_the_temporary() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("out.txt");
        write_atomic(&path, b"old").unwrap();
        let err = write_atomic_with(&path, |w| {
            w.write_all(b"partial")?;
            Err(std::io::Error::other("disk full"))
        })
        .unwrap_err();
        assert!(err.to_string().contains("out.txt"), "{err}");
        assert_eq!(std::fs::read(&path).unwrap(), b"old");
        assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 1);
    }
}
