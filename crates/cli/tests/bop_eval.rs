//! `convposecnn bop-eval` on the real LM-O sample: it prints the average recalls and writes
//! `scores_bop19.json`; malformed results files fail naming the file and line, with nothing written.

use crate::common::{arg, assert_clean_failure, lmo_sample, run_ok};
use std::path::Path;

/// The first estimate of the ground-truth results file of image 3, as a CSV line.
fn golden_row(sample: &Path) -> String {
    let text = std::fs::read_to_string(sample.join("golden/gtim3_lmo-test.csv")).unwrap();
    text.lines().nth(1).unwrap().to_string()
}

#[test]
fn bop_eval_prints_the_average_recalls_and_writes_the_scores() {
    let Some(sample) = lmo_sample("bop_eval_prints_the_average_recalls_and_writes_the_scores")
    else {
        return;
    };
    let out = tempfile::tempdir().unwrap();
    let stdout = run_ok(&[
        "bop-eval",
        "--dataset",
        arg(&sample),
        "--results",
        arg(&sample.join("golden/pertim3_lmo-test.csv")),
        "--targets",
        arg(&sample.join("golden/test_targets_im3.json")),
        "--out",
        arg(out.path()),
    ]);
    assert!(
        stdout.contains("BOP19 average recall 0.6804") && stdout.contains("mssd   0.7625"),
        "{stdout}"
    );
    let scores: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out.path().join("scores_bop19.json")).unwrap())
            .unwrap();
    assert_eq!(scores["bop19_average_recall_mspd"], 0.8375);
    assert!(out.path().join("errors/vsd_tau0.050_000002.json").is_file());
}

#[test]
fn malformed_results_files_fail_naming_the_file_and_line() {
    let Some(sample) = lmo_sample("malformed_results_files_fail_naming_the_file_and_line") else {
        return;
    };
    let tmp = tempfile::tempdir().unwrap();
    let row = golden_row(&sample);
    let header = "scene_id,im_id,obj_id,score,R,t,time";
    let fields: Vec<&str> = row.split(',').collect();
    let with = |obj: &str, time: &str| {
        let mut f = fields.clone();
        f[2] = obj;
        f[6] = time;
        f.join(",")
    };
    let cases: [(&str, String, usize, &[&str]); 5] = [
        (
            "header_lmo-test.csv",
            format!("scene,im\n{row}\n"),
            1,
            &["header"],
        ),
        (
            "numbers_lmo-test.csv",
            format!("{header}\n{}\n", row.replacen(' ', " 1 ", 1)),
            2,
            &["R"],
        ),
        (
            "times_lmo-test.csv",
            format!("{header}\n{row}\n{}\n", with("5", "7.5")),
            3,
            &["time"],
        ),
        (
            "duplicate_lmo-test.csv",
            format!("{header}\n{row}\n{row}\n"),
            3,
            &[],
        ),
        (
            "unknown_lmo-test.csv",
            format!("{header}\n{}\n", with("99", fields[6])),
            2,
            &["99"],
        ),
    ];
    for (name, text, line, needles) in cases {
        let csv = tmp.path().join(name);
        std::fs::write(&csv, text).unwrap();
        let out = tmp.path().join(format!("out-{name}"));
        let at = format!("{}:{line}:", csv.display());
        let mut expected = vec![at.as_str()];
        expected.extend_from_slice(needles);
        assert_clean_failure(
            &[
                "bop-eval",
                "--dataset",
                arg(&sample),
                "--results",
                arg(&csv),
                "--targets",
                arg(&sample.join("golden/test_targets_im3.json")),
                "--out",
                arg(&out),
            ],
            &expected,
        );
        assert!(!out.join("scores_bop19.json").exists(), "{name}");
    }
    // A file not named as BOP results are cannot say which dataset it is for.
    let csv = tmp.path().join("results.csv");
    std::fs::write(&csv, format!("{header}\n{row}\n")).unwrap();
    assert_clean_failure(
        &[
            "bop-eval",
            "--dataset",
            arg(&sample),
            "--results",
            arg(&csv),
            "--out",
            arg(&tmp.path().join("out")),
        ],
        &[arg(&csv), "METHOD_DATASET-SPLIT"],
    );
}
