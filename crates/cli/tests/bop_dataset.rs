//! Every command on a dataset in the BOP layout, end to end through the binary: `synth --format
//! bop`, the oracle, `train`, `eval` with the BOP19 scores, `infer`, and the errors of a folder
//! in neither layout and of a run evaluated on other objects.

use crate::common::{arg, assert_clean_failure, json, run_ok, train_small};
use std::path::Path;

/// A 96×64 BOP dataset of 16 images (train_pbr and test scenes) drawn from three objects.
fn synth_bop(root: &Path) {
    run_ok(&[
        "synth",
        "--format",
        "bop",
        "--out",
        arg(root),
        "--frames",
        "16",
        "--width",
        "96",
        "--height",
        "64",
        "--classes",
        "3,5,13",
        "--seed",
        "3",
    ]);
}

#[test]
fn a_synthetic_bop_dataset_trains_evaluates_and_infers() {
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("synbop");
    synth_bop(&data);

    // The oracle with exact centres scores every BOP19 error at 1: the reader, the writer's
    // renders and the evaluator's depth renders agree.
    let oracle = dir.path().join("oracle");
    let stdout = run_ok(&[
        "eval",
        "--data",
        arg(&data),
        "--oracle",
        "--agg",
        "markley",
        "--refine-centre",
        "rays",
        "--min-pixels",
        "8",
        "--out",
        arg(&oracle),
    ]);
    assert!(stdout.contains("BOP19 average recall"), "{stdout}");
    let report = json(&oracle.join("report.json"));
    let bop = &report["bop19"];
    assert!(bop["targets"].as_u64().unwrap() > 0, "{bop}");
    for key in ["average_recall_mssd", "average_recall_mspd"] {
        assert_eq!(bop[key].as_f64(), Some(1.0), "{key}: {bop}");
    }
    assert!(bop["average_recall_vsd"].as_f64().unwrap() >= 0.99, "{bop}");
    assert!(oracle.join("bop19/scores_bop19.json").is_file());
    let all_targets = bop["targets"].as_u64().unwrap();

    // --max-frames scores the targets of the frames evaluated only, not the others as misses.
    let first_two = dir.path().join("oracle-2");
    run_ok(&[
        "eval",
        "--data",
        arg(&data),
        "--oracle",
        "--agg",
        "markley",
        "--refine-centre",
        "rays",
        "--min-pixels",
        "8",
        "--max-frames",
        "2",
        "--bop-errors",
        "mssd,mspd",
        "--out",
        arg(&first_two),
    ]);
    let report = json(&first_two.join("report.json"));
    let targets = report["bop19"]["targets"].as_u64().unwrap();
    assert!(
        0 < targets && targets < all_targets,
        "{targets} of {all_targets}"
    );
    assert_eq!(report["bop19"]["average_recall_mssd"].as_f64(), Some(1.0));
    assert!(first_two.join("targets_evaluated.json").is_file());
    assert!(oracle.join("convposecnn_synbop-test.csv").is_file());

    // Training takes train_pbr and records the dataset's objects; eval and infer use them.
    let run = dir.path().join("run");
    train_small(&data, &run, "2", &[]);
    let config = json(&run.join("run.json"));
    assert_eq!(config["train_split"], "train_pbr");
    let ids: Vec<u64> = config["objects"]["objects"]
        .as_array()
        .unwrap()
        .iter()
        .map(|o| o["dataset_id"].as_u64().unwrap())
        .collect();
    assert_eq!(ids.len(), 21, "models_info.json lists the 21 stand-ins");
    let eval = dir.path().join("eval");
    run_ok(&[
        "eval",
        "--data",
        arg(&data),
        "--checkpoint",
        arg(&run),
        "--agg",
        "markley",
        "--bop-errors",
        "mssd,mspd",
        "--out",
        arg(&eval),
    ]);
    let report = json(&eval.join("report.json"));
    assert!(report["bop19"]["average_recall_vsd"].is_null());
    assert!(report["bop19"]["average_recall_mssd"].is_number());
    // The first image of the first test scene.
    let first = |dir: &Path| {
        let mut entries: Vec<_> = std::fs::read_dir(dir)
            .unwrap()
            .map(|e| e.unwrap().path())
            .collect();
        entries.sort();
        entries.remove(0)
    };
    let image = first(&first(&data.join("test")).join("rgb"));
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
    assert!(infer.join("poses.json").is_file());
}

#[test]
fn a_folder_in_neither_layout_is_refused_saying_what_was_looked_for() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("out");
    let message = assert_clean_failure(
        &[
            "eval",
            "--data",
            arg(dir.path()),
            "--oracle",
            "--out",
            arg(&out),
        ],
        &["models_info.json", "data/"],
    );
    assert!(message.contains("neither"), "{message}");
}

#[test]
fn a_run_of_ycb_videos_layout_is_refused_on_a_bop_dataset_of_the_same_ids() {
    let dir = tempfile::tempdir().unwrap();
    // The BOP stand-ins carry YCB-Video's class ids 1..=21, named obj_000001 …
    let data = dir.path().join("synbop");
    synth_bop(&data);
    let run = dir.path().join("run");
    train_small(crate::common::small_dataset(), &run, "1", &[]);
    let out = dir.path().join("eval");
    let message = assert_clean_failure(
        &[
            "eval",
            "--data",
            arg(&data),
            "--checkpoint",
            arg(&run),
            "--out",
            arg(&out),
        ],
        &[
            "trained for 21 objects",
            "002_master_chef_can",
            "obj_000001",
        ],
    );
    assert!(!out.join("report.json").exists(), "{message}");
}

/// The sample's camera and models alone: a BOP dataset with no images yet.
fn lmo_models_only(sample: &Path, out: &Path) {
    std::fs::create_dir_all(out.join("models")).expect("models/");
    std::fs::copy(sample.join("camera.json"), out.join("camera.json")).expect("camera.json");
    for entry in std::fs::read_dir(sample.join("models")).expect("models/") {
        let path = entry.expect("an entry").path();
        let name = path.file_name().expect("a name").to_owned();
        std::fs::copy(&path, out.join("models").join(name)).expect("a model");
    }
}

#[test]
fn renders_of_a_datasets_models_train_as_synthetic_frames_selected_on_the_validation_iou() {
    let Some(sample) = crate::common::lmo_sample("synth --models-of and train --syn-split") else {
        return;
    };
    let dir = tempfile::tempdir().expect("tempdir");
    let data = dir.path().join("lmo");
    lmo_models_only(&sample, &data);
    for (split, frames, seed) in [("train_pbr", "4", "0"), ("val_pbr", "2", "1")] {
        let said = run_ok(&[
            "synth",
            "--models-of",
            arg(&data),
            "--split",
            split,
            "--frames",
            frames,
            "--images-per-scene",
            "2",
            "--seed",
            seed,
            "--distance-mm",
            "600,1200",
            "--elevation-deg",
            "-5,80",
        ]);
        assert!(said.contains(&format!("{frames} images")), "{said}");
    }
    let run = dir.path().join("run");
    let said = run_ok(&[
        "train",
        "--data",
        arg(&data),
        "--out",
        arg(&run),
        "--train-split",
        "val_pbr",
        "--syn-split",
        "train_pbr",
        "--syn-ratio",
        "0.5",
        "--val-split",
        "val_pbr",
        "--val-frames",
        "2",
        "--select-on",
        "val-iou",
        "--preset",
        "small",
        "--downsample",
        "8",
        "--seg-score",
        "linear",
        "--iters",
        "6",
        "--val-every",
        "2",
        "--checkpoint-every",
        "6",
    ]);
    assert!(said.contains("by val-iou"), "{said}");
    let config = json(&run.join("run.json"));
    assert_eq!(config["syn_split"], "train_pbr");
    assert_eq!(config["select_on"], "val-iou");
    // best.safetensors is the step of the first highest validation IoU.
    let vals: Vec<(u64, f64)> = std::fs::read_to_string(run.join("train.jsonl"))
        .expect("train.jsonl")
        .lines()
        .map(|l| serde_json::from_str::<serde_json::Value>(l).expect("JSON"))
        .filter(|v| v["kind"] == "val")
        .map(|v| {
            (
                v["step"].as_u64().expect("step"),
                v["seg_iou"].as_f64().unwrap_or(0.0),
            )
        })
        .collect();
    assert_eq!(vals.len(), 3, "{vals:?}");
    let best = vals
        .iter()
        .fold(None::<(u64, f64)>, |b, &(s, i)| match b {
            Some((_, bi)) if bi >= i => b,
            _ => Some((s, i)),
        })
        .expect("a validation");
    assert!(
        said.contains(&format!("best.safetensors: step {}", best.0)),
        "{said} {vals:?}"
    );
    // A split that exists is refused, naming it.
    assert_clean_failure(
        &["synth", "--models-of", arg(&data), "--frames", "1"],
        &["train_pbr", "already exists"],
    );
}
