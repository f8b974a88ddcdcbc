//! Missing or malformed inputs give a one-line error that names the input, a non-zero exit and no panic.

use crate::common::{arg, assert_clean_failure, oracle_eval_args, run, small_dataset};

#[test]
fn missing_and_malformed_inputs_fail_cleanly() {
    let tmp = tempfile::tempdir().unwrap();
    let missing = tmp.path().join("no-such-dataset");
    let out = tmp.path().join("out");
    assert_clean_failure(
        &[
            "eval",
            "--data",
            arg(&missing),
            "--oracle",
            "--out",
            arg(&out),
        ],
        &["no-such-dataset"],
    );
    assert_clean_failure(
        &["train", "--data", arg(&missing), "--out", arg(&out)],
        &["no-such-dataset"],
    );
    assert_clean_failure(
        &[
            "train",
            "--data",
            "d",
            "--out",
            arg(&out),
            "--preset",
            "huge",
        ],
        &["huge"],
    );
    let data = small_dataset();
    assert_clean_failure(
        &[
            "eval",
            "--data",
            arg(data),
            "--oracle",
            "--agg",
            "markley,bogus(1)",
            "--out",
            arg(&out),
        ],
        &["bogus(1)"],
    );
    assert_clean_failure(
        &[
            "eval",
            "--data",
            arg(data),
            "--split",
            "nosuchsplit",
            "--oracle",
            "--out",
            arg(&out),
        ],
        &["nosuchsplit"],
    );
    assert_clean_failure(
        &[
            "eval",
            "--data",
            arg(data),
            "--checkpoint",
            arg(&tmp.path().join("no-run")),
            "--out",
            arg(&out),
        ],
        &["no-run"],
    );
    let not_png = tmp.path().join("broken.png");
    std::fs::write(&not_png, b"not a png").unwrap();
    assert_clean_failure(
        &[
            "infer",
            "--checkpoint",
            arg(&missing),
            "--image",
            arg(&not_png),
            "--out",
            arg(&out),
        ],
        &["no-such-dataset"],
    );
    assert_clean_failure(
        &[
            "infer",
            "--checkpoint",
            "c",
            "--image",
            arg(&not_png),
            "--intrinsics",
            "1,2",
            "--out",
            arg(&out),
        ],
        &["1,2"],
    );
    assert_clean_failure(
        &["synth", "--out", arg(&out), "--objects-per-frame", "5..2"],
        &["5..2"],
    );
    assert_clean_failure(
        &["synth", "--out", arg(&out), "--classes", "2,nope"],
        &["nope"],
    );
    assert_clean_failure(
        &[
            "synth",
            "--out",
            arg(&out),
            "--classes",
            "13",
            "--objects-per-frame",
            "2..3",
        ],
        &["class subset 13"],
    );
    assert_clean_failure(&["bench", "--width", "0", "--height", "48"], &["0x48"]);
}

#[test]
fn every_subcommand_has_help() {
    for sub in ["synth", "train", "eval", "infer", "bench"] {
        let out = run(&[sub, "--help"]);
        assert!(out.status.success(), "{sub} --help failed");
        let text = String::from_utf8_lossy(&out.stdout);
        assert!(
            text.contains("--") && text.lines().count() > 10,
            "{sub} --help is too short: {text}"
        );
    }
}

#[test]
fn a_reader_that_goes_away_is_no_panic() {
    let out = tempfile::tempdir().unwrap();
    let mut child = std::process::Command::new(env!("CARGO_BIN_EXE_convposecnn"))
        .args(oracle_eval_args(small_dataset(), out.path()))
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .expect("the binary starts");
    // Closed before the evaluation ends, as `convposecnn eval … | head -0` would.
    drop(child.stdout.take());
    let done = child.wait_with_output().unwrap();
    let stderr = String::from_utf8_lossy(&done.stderr);
    assert!(!stderr.contains("panicked"), "{stderr}");
    assert!(done.status.success(), "{stderr}");
    assert!(out.path().join("report.json").is_file());
}

#[test]
fn a_full_stderr_still_gives_the_errors_exit_status_and_no_panic() {
    let full = std::path::Path::new("/dev/full");
    if !full.exists() {
        #[allow(
            clippy::print_stderr,
            reason = "a test that returns early must say why"
        )]
        {
            eprintln!(
                "a_full_stderr_still_gives_the_errors_exit_status_and_no_panic: skipped, there is no /dev/full"
            );
        }
        return;
    }
    let tmp = tempfile::tempdir().unwrap();
    let missing = tmp.path().join("no-such-dataset");
    let out = tmp.path().join("out");
    let stderr = std::fs::OpenOptions::new().write(true).open(full).unwrap();
    let status = std::process::Command::new(env!("CARGO_BIN_EXE_convposecnn"))
        .args([
            "eval",
            "--data",
            arg(&missing),
            "--oracle",
            "--out",
            arg(&out),
        ])
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::from(stderr))
        .status()
        .expect("the binary starts");
    // The error's own status (1), as with a writable stderr; a panic would give 101.
    assert_eq!(status.code(), Some(1), "{status}");
    assert_eq!(
        run(&[
            "eval",
            "--data",
            arg(&missing),
            "--oracle",
            "--out",
            arg(&out)
        ])
        .status
        .code(),
        Some(1)
    );
}
