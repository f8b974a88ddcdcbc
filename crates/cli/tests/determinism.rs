//! One seed, one input, one set of files: on the CPU, two trainings give byte-identical run folders
//! (with one worker thread or two) and two evaluations byte-identical reports (with `--no-timings`, which leaves the BOP19 time
//! column at -1, BOP's "not measured").

use crate::common::{arg, full_resolution_dataset, run_ok, small_dataset, strs, train_small_args};
use std::collections::BTreeMap;
use std::path::Path;

/// Every file of `dir` (not recursive) by name, with its bytes.
fn files(dir: &Path) -> BTreeMap<String, Vec<u8>> {
    std::fs::read_dir(dir)
        .unwrap()
        .flatten()
        .map(|e| {
            (
                e.file_name().to_string_lossy().into_owned(),
                std::fs::read(e.path()).unwrap(),
            )
        })
        .collect()
}

/// Fails unless both folders hold the same file names with the same bytes, and hold `expected`.
fn assert_identical(a: &Path, b: &Path, expected: &[&str]) {
    let (fa, fb) = (files(a), files(b));
    for name in expected {
        assert!(fa.contains_key(*name), "{} lacks {name}", a.display());
    }
    assert_eq!(fa.keys().collect::<Vec<_>>(), fb.keys().collect::<Vec<_>>());
    for (name, bytes) in &fa {
        assert!(
            bytes == &fb[name],
            "{name} differs between two runs with one seed"
        );
    }
}

fn eval(data: &Path, checkpoint: Option<&Path>, out: &Path, extra: &[&str]) {
    let mut args = vec!["eval", "--data", arg(data), "--out", arg(out)];
    match checkpoint {
        Some(run) => args.extend(["--checkpoint", arg(run)]),
        None => args.push("--oracle"),
    }
    args.extend_from_slice(extra);
    run_ok(&args);
}

#[test]
fn one_seed_gives_byte_identical_checkpoints_and_reports() {
    if !crate::common::run_slow_tests("one_seed_gives_byte_identical_checkpoints_and_reports") {
        return;
    }
    let data = small_dataset();
    let tmp = tempfile::tempdir().unwrap();
    let runs = [tmp.path().join("a"), tmp.path().join("b")];
    // One and two worker threads: the files do not depend on how the work is split.
    for (run, threads) in runs.iter().zip(["1", "2"]) {
        let out = std::process::Command::new(env!("CARGO_BIN_EXE_convposecnn"))
            .args(strs(&train_small_args(data, run, "3", &[])))
            .env("RAYON_NUM_THREADS", threads)
            .output()
            .expect("the binary starts");
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
    }
    assert_identical(
        &runs[0],
        &runs[1],
        &[
            "checkpoint.safetensors",
            "best.safetensors",
            "train.jsonl",
            "train_state.json",
        ],
    );

    let reports = [tmp.path().join("report-a"), tmp.path().join("report-b")];
    for (run, out) in runs.iter().zip(&reports) {
        let aggs = ["--agg", "markley,wransac(0.2)", "--no-timings"];
        eval(data, Some(run), out, &aggs);
    }
    let report_files = [
        "report.json",
        "report.md",
        "curves.csv",
        "curve_add.png",
        "convposecnn_data-keyframe.csv",
    ];
    assert_identical(&reports[0], &reports[1], &report_files);
}

#[test]
fn the_bop_time_column_is_measured_unless_timings_are_off() {
    if !crate::common::run_slow_tests("the_bop_time_column_is_measured_unless_timings_are_off") {
        return;
    }
    // The oracle with noisy quaternions detects every object, so the BOP19 file has rows, and
    // RANSAC draws from the seeded generator.
    let data = full_resolution_dataset();
    let tmp = tempfile::tempdir().unwrap();
    let noisy = ["--agg", "wransac(0.2),markley", "--oracle-noise-deg", "10"];
    let reports = [tmp.path().join("a"), tmp.path().join("b")];
    for out in &reports {
        eval(data, None, out, &[&noisy[..], &["--no-timings"]].concat());
    }
    assert_identical(
        &reports[0],
        &reports[1],
        &["report.json", "convposecnn_data-keyframe.csv"],
    );
    let bop =
        |dir: &Path| std::fs::read_to_string(dir.join("convposecnn_data-keyframe.csv")).unwrap();
    let time = |line: &str| line.rsplit(',').next().unwrap().parse::<f64>().unwrap();
    let rows = bop(&reports[0]);
    assert!(rows.lines().count() > 2, "{rows}");
    assert!(rows.lines().skip(1).all(|l| time(l) == -1.0), "{rows}");

    let timed = tmp.path().join("timed");
    eval(data, None, &timed, &noisy);
    let rows = bop(&timed);
    assert!(rows.lines().skip(1).all(|l| time(l) > 0.0), "{rows}");
    // Only the time column differs from the untimed file.
    let strip = |text: &str| -> Vec<String> {
        text.lines()
            .skip(1)
            .map(|l| l.rsplit_once(',').unwrap().0.to_string())
            .collect()
    };
    assert_eq!(strip(&rows), strip(&bop(&reports[0])));
    assert_eq!(
        std::fs::read(timed.join("report.json")).unwrap(),
        std::fs::read(reports[0].join("report.json")).unwrap(),
        "report.json holds no timing"
    );
}
