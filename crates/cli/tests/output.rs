//! Output that cannot be written: an unwritable output folder, and a disk that fills up during a
//! checkpoint write (simulated with the file-size limit of `ulimit -f`).

use crate::common::{
    arg, assert_clean_failure, oracle_eval_args, run, small_dataset, strs, train_losses,
    train_small, train_small_args,
};
use std::os::unix::fs::PermissionsExt;
use std::path::{Path, PathBuf};

/// Output folders that cannot be created or written: one below a regular file (refused to every
/// user), and, where permissions are enforced (not for root), one inside a read-only folder and
/// the read-only folder itself.
fn unwritable_folders(dir: &Path) -> Vec<PathBuf> {
    let file = dir.join("a-file");
    std::fs::write(&file, b"").unwrap();
    let mut folders = vec![file.join("out")];
    let read_only = dir.join("read-only");
    std::fs::create_dir(&read_only).unwrap();
    std::fs::set_permissions(&read_only, std::fs::Permissions::from_mode(0o555)).unwrap();
    if std::fs::write(read_only.join("probe"), b"").is_err() {
        folders.push(read_only.join("out"));
        folders.push(read_only);
    }
    folders
}

#[test]
fn an_unwritable_output_folder_is_named_before_any_work() {
    let tmp = tempfile::tempdir().unwrap();
    let data = small_dataset();
    let run_dir = tmp.path().join("run");
    train_small(data, &run_dir, "0", &[]);
    let first = std::fs::read_to_string(data.join("image_sets/keyframe.txt")).unwrap();
    let image = data
        .join("data")
        .join(format!("{}-color.png", first.lines().next().unwrap()));
    for out in unwritable_folders(tmp.path()) {
        let out_arg = arg(&out);
        let eval = oracle_eval_args(data, &out);
        assert_clean_failure(&eval, &["cannot write to the output folder", out_arg]);
        let infer = [
            "infer",
            "--checkpoint",
            arg(&run_dir),
            "--image",
            arg(&image),
            "--out",
            out_arg,
        ];
        assert_clean_failure(&infer, &["cannot write to the output folder", out_arg]);
        let train = [
            "train",
            "--data",
            arg(data),
            "--out",
            out_arg,
            "--iters",
            "1",
        ];
        assert_clean_failure(&train, &[out_arg]);
        let synth = ["synth", "--out", out_arg, "--frames", "2"];
        assert_clean_failure(&synth, &[out_arg]);
    }
    let read_only = tmp.path().join("read-only");
    std::fs::set_permissions(&read_only, std::fs::Permissions::from_mode(0o755)).unwrap();
    let leftovers: Vec<_> = std::fs::read_dir(&read_only)
        .unwrap()
        .flatten()
        .map(|e| e.file_name())
        .filter(|n| n != "probe")
        .collect();
    assert!(leftovers.is_empty(), "{leftovers:?}");
}

/// 512-byte blocks a process under [`with_file_size_limit`] may write per file: room for the
/// run's configuration, log and state, not for a small-preset checkpoint (about 4 MiB).
const FILE_SIZE_LIMIT_BLOCKS: &str = "256";

/// Runs `convposecnn args` with files limited to [`FILE_SIZE_LIMIT_BLOCKS`] and SIGXFSZ ignored,
/// so that a write past the limit fails with EFBIG ("File too large") as on a full disk.
fn with_file_size_limit(args: &[&str]) -> std::process::Output {
    with_blocks_per_file(FILE_SIZE_LIMIT_BLOCKS, args)
}

/// [`with_file_size_limit`] with `blocks` 512-byte blocks per file.
fn with_blocks_per_file(blocks: &str, args: &[&str]) -> std::process::Output {
    let script = format!("trap '' XFSZ; ulimit -f {blocks}; exec \"$@\"");
    std::process::Command::new("sh")
        .arg("-c")
        .arg(script)
        .arg("sh")
        .arg(env!("CARGO_BIN_EXE_convposecnn"))
        .args(args)
        .output()
        .expect("sh starts")
}

/// Checks a failed checkpoint write: one error line naming the checkpoint and the cause, no panic,
/// and no temporary file left in the run folder.
fn assert_checkpoint_write_failed(out: &std::process::Output, run: &Path) {
    assert_write_failed(out, run, arg(&run.join("checkpoint.safetensors")));
}

#[test]
fn a_full_disk_during_a_checkpoint_write_keeps_the_previous_checkpoint() {
    if !crate::common::run_slow_tests(
        "a_full_disk_during_a_checkpoint_write_keeps_the_previous_checkpoint",
    ) {
        return;
    }
    let data = small_dataset();
    let tmp = tempfile::tempdir().unwrap();
    // A fresh run whose first checkpoint does not fit: it leaves no checkpoint, and once there
    // is room again the same command starts the run.
    let fresh = tmp.path().join("fresh");
    let out = with_file_size_limit(&strs(&train_small_args(data, &fresh, "1", &[])));
    assert_checkpoint_write_failed(&out, &fresh);
    assert!(!fresh.join("checkpoint.safetensors").exists());
    let rerun = run(&strs(&train_small_args(data, &fresh, "1", &[])));
    assert!(
        rerun.status.success(),
        "{}",
        String::from_utf8_lossy(&rerun.stderr)
    );

    // A run with a complete checkpoint at step 1, continued to step 2 with no room: the step-1
    // checkpoint is untouched and loads, and --resume with room again reproduces an
    // uninterrupted run.
    let straight = tmp.path().join("straight");
    train_small(data, &straight, "2", &[]);
    let run_dir = tmp.path().join("run");
    train_small(data, &run_dir, "1", &[]);
    let checkpoint = run_dir.join("checkpoint.safetensors");
    let before = std::fs::read(&checkpoint).unwrap();
    let out = with_file_size_limit(&strs(&train_small_args(data, &run_dir, "2", &["--resume"])));
    assert_checkpoint_write_failed(&out, &run_dir);
    assert!(
        std::fs::read(&checkpoint).unwrap() == before,
        "the previous checkpoint is untouched"
    );
    let report = tmp.path().join("report");
    let eval = [
        "eval",
        "--data",
        arg(data),
        "--checkpoint",
        arg(&checkpoint),
        "--agg",
        "markley",
        "--out",
        arg(&report),
    ];
    let evaluated = run(&eval);
    assert!(
        evaluated.status.success(),
        "the kept checkpoint loads: {}",
        String::from_utf8_lossy(&evaluated.stderr)
    );
    let resumed = run(&strs(&train_small_args(data, &run_dir, "2", &["--resume"])));
    assert!(
        resumed.status.success(),
        "{}",
        String::from_utf8_lossy(&resumed.stderr)
    );
    assert_eq!(train_losses(&run_dir), train_losses(&straight));
    assert_eq!(train_losses(&run_dir).len(), 2);
}

/// Every file below `dir`, recursively.
fn files_below(dir: &Path) -> Vec<PathBuf> {
    let mut files = Vec::new();
    let mut pending = vec![dir.to_path_buf()];
    while let Some(d) = pending.pop() {
        for entry in std::fs::read_dir(&d).unwrap().flatten() {
            let path = entry.path();
            if path.is_dir() {
                pending.push(path);
            } else {
                files.push(path);
            }
        }
    }
    files
}

/// One `error:` line containing `named` and the cause (EFBIG), no panic, and no temporary file
/// anywhere below `dir`.
fn assert_write_failed(out: &std::process::Output, dir: &Path, named: &str) {
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "the write past the limit failed");
    assert!(!stderr.contains("panicked"), "{stderr}");
    let errors: Vec<&str> = stderr.lines().filter(|l| l.starts_with("error:")).collect();
    assert_eq!(errors.len(), 1, "{stderr}");
    assert!(
        errors[0].contains(named) && errors[0].contains("File too large"),
        "{stderr}"
    );
    let leftovers: Vec<_> = files_below(dir)
        .into_iter()
        .filter(|p| p.to_string_lossy().ends_with(".tmp"))
        .collect();
    assert!(leftovers.is_empty(), "{leftovers:?}");
}

/// [`assert_write_failed`] for a file somewhere below `dir`.
fn assert_write_failed_below(out: &std::process::Output, dir: &Path) {
    assert_write_failed(out, dir, &format!("{}/", arg(dir)));
}

#[test]
fn a_full_disk_during_synth_or_a_report_leaves_nothing_that_looks_complete() {
    let tmp = tempfile::tempdir().unwrap();
    let data = tmp.path().join("data");
    let synth = [
        "synth",
        "--out",
        arg(&data),
        "--frames",
        "16",
        "--width",
        "160",
        "--height",
        "128",
        "--seed",
        "4",
    ];
    let lists = ["train.txt", "val.txt", "keyframe.txt", "trainval.txt"];
    let list_paths = || lists.map(|l| data.join("image_sets").join(l));
    // A fresh dataset that does not fit stops at its first large file and has no image sets.
    let out = with_blocks_per_file("8", &synth);
    assert_write_failed_below(&out, &data);
    assert!(list_paths().iter().all(|p| !p.exists()));
    // With room the same command completes; rewriting it without room removes its image sets
    // first, so the mix of old and new files is not taken for a dataset.
    assert!(run(&synth).status.success());
    assert!(list_paths().iter().all(|p| p.is_file()));
    let out = with_blocks_per_file("8", &synth);
    assert_write_failed_below(&out, &data);
    assert!(list_paths().iter().all(|p| !p.exists()));
    assert!(run(&synth).status.success());

    // A report folder holding a complete report, rewritten without room: report.json, the mark
    // of a complete report, is gone, and the failing file is named.
    let report = tmp.path().join("report");
    let eval = oracle_eval_args(&data, &report);
    assert!(run(&eval).status.success());
    assert!(report.join("report.json").is_file());
    let out = with_blocks_per_file("4", &eval);
    assert_write_failed_below(&out, &report);
    assert!(!report.join("report.json").exists());
}
