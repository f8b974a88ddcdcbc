//! The PoseCNN baseline through the binary: `train --arch posecnn` records its architecture and
//! loss, `eval` scores its one method `roi` (also with `--gt-seg`), `infer` draws its poses,
//! `bench --arch posecnn` times its RoI head, and a loss it cannot train with is refused.

use crate::common::{arg, assert_clean_failure, json, run_ok, small_dataset, train_small};

#[test]
fn a_posecnn_run_trains_evaluates_infers_and_is_timed() {
    if !crate::common::run_slow_tests("a_posecnn_run_trains_evaluates_infers_and_is_timed") {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let data = small_dataset();
    let run = dir.path().join("run");
    train_small(data, &run, "2", &["--arch", "posecnn"]);
    let config = json(&run.join("run.json"));
    assert_eq!(config["arch"], "posecnn");
    assert_eq!(
        config["rot_loss"], "shape-posecnn",
        "PoseCNN's own ShapeMatch by default"
    );

    for (name, extra) in [("eval", &[][..]), ("eval-gt-seg", &["--gt-seg"][..])] {
        let out = dir.path().join(name);
        let mut args = vec![
            "eval",
            "--data",
            arg(data),
            "--checkpoint",
            arg(&run),
            "--max-frames",
            "2",
            "--out",
            arg(&out),
        ];
        args.extend_from_slice(extra);
        run_ok(&args);
        let report = json(&out.join("report.json"));
        let methods: Vec<&str> = report["methods"]
            .as_array()
            .unwrap()
            .iter()
            .map(|m| m["name"].as_str().unwrap())
            .collect();
        assert_eq!(methods, ["roi"], "{name}");
    }

    let image = crate::common::frame_file(
        data,
        &crate::common::first_frame(data, "keyframe"),
        "-color.png",
    );
    let infer = dir.path().join("infer");
    run_ok(&[
        "infer",
        "--checkpoint",
        arg(&run),
        "--image",
        arg(&image),
        "--out",
        arg(&infer),
    ]);
    assert_eq!(json(&infer.join("poses.json"))["aggregation"], "roi");

    let stdout = run_ok(&[
        "bench",
        "--arch",
        "posecnn",
        "--width",
        "64",
        "--height",
        "48",
        "--train-iters",
        "1",
        "--frames",
        "1",
    ]);
    assert!(
        stdout.contains("RoI head") && stdout.contains("posecnn"),
        "{stdout}"
    );
}

#[test]
fn posecnn_with_a_dense_loss_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let run = dir.path().join("run");
    assert_clean_failure(
        &[
            "train",
            "--data",
            arg(small_dataset()),
            "--out",
            arg(&run),
            "--arch",
            "posecnn",
            "--rot-loss",
            "qloss",
            "--iters",
            "1",
        ],
        &["rot-loss", "ShapeMatch"],
    );
    assert!(!run.join("run.json").exists());
}
