//! `cargo xtask demo`: the README's main job, end to end on generated data.
//!
//! Synthesizes a small dataset, evaluates the untrained small model, trains it on the CPU,
//! evaluates it again on the held-out keyframes and prints both AUC tables side by side.
//! Every number printed is read from the two `report.json` files the CLI wrote.

use crate::project_root;
use crate::run::cli;
use anyhow::{Context, Result, bail};
use serde_json::Value;
use std::path::{Path, PathBuf};

/// The demo's sizes: the full run, and `--quick` for a smoke test of the whole chain.
pub(crate) struct Plan {
    pub(crate) frames: &'static str,
    iters: &'static str,
    time_limit_min: &'static str,
    /// Whether the run must show learning; the smoke test only checks that the chain runs.
    require_gain: bool,
}

pub(crate) const FULL: Plan = Plan {
    frames: "400",
    iters: "4000",
    time_limit_min: "16",
    require_gain: true,
};
pub(crate) const QUICK: Plan = Plan {
    frames: "40",
    iters: "20",
    time_limit_min: "3",
    require_gain: false,
};

/// Resolution of the generated frames: small enough for CPU training, divisible by 16.
pub(crate) const WIDTH: &str = "160";
pub(crate) const HEIGHT: &str = "128";
/// The aggregations compared in the demo's table (the paper's best of each family).
const AGGS: &str = "markley-norm,pruned(0.75),wransac(0.2)";
/// With a warm-up, 0.01 trains from random initialisation stably and lowers the validation loss
/// about twice as fast as the paper's 0.001.
pub(crate) const LEARNING_RATE: &str = "0.01";
/// The demo's warm-up, which neither the paper nor PoseCNN has: without it the first updates from
/// random weights at lr 0.01 are large enough to kill the segmentation score's ReLU.
pub(crate) const WARMUP_STEPS: &str = "100";
/// The demo's gradient clipping, which neither the paper nor PoseCNN has: a guard against rare
/// spikes, well above the norms of ordinary steps (about 1 to 10 for the small preset).
pub(crate) const MAX_GRAD_NORM: &str = "100";
/// The objects of the demo's scenes: a can, a box, a bottle, the symmetric bowl and the drill.
/// From random weights, 16 CPU minutes teach the small network five classes; with all 21 each
/// class is seen too rarely in that time to be told apart.
pub(crate) const CLASSES: &str = "1,2,5,13,15";
/// The training options of the demo (and of `reproduce`) beyond the dataset, run folder, preset and
/// length: the learning rate with its warm-up and clipping, and validation and checkpoints every
/// 100 steps on 8 frames.
pub(crate) const CPU_TRAINING: [&str; 12] = [
    "--lr",
    LEARNING_RATE,
    "--warmup-steps",
    WARMUP_STEPS,
    "--max-grad-norm",
    MAX_GRAD_NORM,
    "--val-every",
    "100",
    "--val-frames",
    "8",
    "--checkpoint-every",
    "100",
];
/// Objects per frame: at most four of the five classes, so that scenes differ.
pub(crate) const OBJECTS_PER_FRAME: &str = "2..4";
/// Trained ADD-S AUC must exceed the untrained one by this many points for every method.
const REQUIRED_GAIN: f64 = 10.0;

pub(crate) fn step(what: &str, args: &[&str], sub: &str) -> Result<()> {
    eprintln!("\n== {what}");
    let args: Vec<String> = args.iter().map(|s| s.to_string()).collect();
    crate::run_checked(cli(sub, &args))
}

pub(crate) fn read_report(path: &Path) -> Result<Value> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    serde_json::from_str(&text).with_context(|| format!("parsing {}", path.display()))
}

pub(crate) fn number(v: &Value, key: &str) -> f64 {
    v[key].as_f64().unwrap_or(f64::NAN)
}

pub(crate) fn run(args: &[String]) -> Result<()> {
    let plan = if args.iter().any(|a| a == "--quick") {
        QUICK
    } else {
        FULL
    };
    let root = project_root().join("runs/demo");
    let data = root.join("data");
    let untrained = root.join("untrained");
    let trained = root.join("trained");
    for dir in [&data, &untrained, &trained] {
        if dir.exists() {
            std::fs::remove_dir_all(dir)
                .with_context(|| format!("removing the previous {}", dir.display()))?;
        }
    }
    let p = |p: &PathBuf| p.display().to_string();
    let started = std::time::Instant::now();

    step(
        "synthesize the dataset",
        &[
            "--out",
            &p(&data),
            "--frames",
            plan.frames,
            "--width",
            WIDTH,
            "--height",
            HEIGHT,
            "--classes",
            CLASSES,
            "--objects-per-frame",
            OBJECTS_PER_FRAME,
            "--seed",
            "0",
        ],
        "synth",
    )?;
    step(
        "the untrained small network",
        &[
            "--data",
            &p(&data),
            "--out",
            &p(&untrained),
            "--preset",
            "small",
            "--iters",
            "0",
        ],
        "train",
    )?;
    let untrained_eval = untrained.join("eval");
    step(
        "evaluate the untrained network on the held-out keyframes",
        &[
            "--data",
            &p(&data),
            "--split",
            "keyframe",
            "--checkpoint",
            &p(&untrained),
            "--agg",
            AGGS,
            "--out",
            &p(&untrained_eval),
        ],
        "eval",
    )?;
    let train_started = std::time::Instant::now();
    step(
        "train the small preset on the CPU",
        &[
            "--data",
            &p(&data),
            "--out",
            &p(&trained),
            "--preset",
            "small",
            "--iters",
            plan.iters,
            "--time-limit-min",
            plan.time_limit_min,
        ]
        .iter()
        .chain(&CPU_TRAINING)
        .copied()
        .collect::<Vec<_>>(),
        "train",
    )?;
    let train_minutes = train_started.elapsed().as_secs_f64() / 60.0;
    let trained_eval = trained.join("eval");
    step(
        "evaluate the trained network on the held-out keyframes",
        &[
            "--data",
            &p(&data),
            "--split",
            "keyframe",
            "--checkpoint",
            &p(&trained),
            "--agg",
            AGGS,
            "--out",
            &p(&trained_eval),
        ],
        "eval",
    )?;
    let keyframes = std::fs::read_to_string(data.join("image_sets/keyframe.txt"))
        .context("reading the keyframe list")?;
    let Some(first) = keyframes.lines().find(|l| !l.trim().is_empty()) else {
        bail!("the synthesized dataset has no keyframes");
    };
    let image = data
        .join("data")
        .join(format!("{}-color.png", first.trim()));
    let infer_out = trained.join("infer");
    step(
        "pictures of one held-out keyframe",
        &[
            "--checkpoint",
            &p(&trained),
            "--image",
            &p(&image),
            "--agg",
            "markley-norm",
            "--out",
            &p(&infer_out),
        ],
        "infer",
    )?;

    let before = read_report(&untrained_eval.join("report.json"))?;
    let after = read_report(&trained_eval.join("report.json"))?;
    println!(
        "\nConvPoseCNN small preset, {} held-out keyframes ({} instances), AUC in % (untrained -> trained)",
        before["frames"], before["instances"]
    );
    println!(
        "segmentation IoU: {:.3} -> {:.3}",
        number(&before, "segmentation_iou"),
        number(&after, "segmentation_iou")
    );
    println!(
        "| method | ADD | ADD-S | rotation-only ADD | rotation-only ADD-S | translation error [cm] |"
    );
    println!("| --- | ---: | ---: | ---: | ---: | ---: |");
    let empty = Vec::new();
    let methods_after = after["methods"].as_array().unwrap_or(&empty);
    let mut improved = true;
    for (b, a) in before["methods"]
        .as_array()
        .unwrap_or(&empty)
        .iter()
        .zip(methods_after)
    {
        let pair = |key: &str| format!("{:.1} -> {:.1}", number(b, key), number(a, key));
        let cm = |v: &Value| {
            v["mean_translation_error_m"]
                .as_f64()
                .map_or("-".to_string(), |t| format!("{:.1}", t * 100.0))
        };
        println!(
            "| {} | {} | {} | {} | {} | {} -> {} |",
            a["name"].as_str().unwrap_or("?"),
            pair("auc_add"),
            pair("auc_adds"),
            pair("rot_auc_add"),
            pair("rot_auc_adds"),
            cm(b),
            cm(a)
        );
        improved &= number(a, "auc_adds") >= number(b, "auc_adds") + REQUIRED_GAIN;
    }
    println!(
        "\ntraining took {train_minutes:.1} min; the whole demo {:.1} min",
        started.elapsed().as_secs_f64() / 60.0
    );
    println!(
        "reports: {} and {}",
        p(&untrained_eval.join("report.md")),
        p(&trained_eval.join("report.md"))
    );
    println!(
        "curves:  {}/curve_{{add,adds,rotation,translation}}.png",
        p(&trained_eval)
    );
    println!(
        "pictures of {}: {}/{{boxes,angular_error,quat_norm}}.png",
        first.trim(),
        p(&infer_out)
    );
    if !plan.require_gain {
        println!("smoke test (--quick): the chain ran; 20 steps are not expected to learn");
        return Ok(());
    }
    if !improved {
        bail!(
            "the trained network's ADD-S AUC is not {REQUIRED_GAIN} points above the untrained one's for every method; see {}",
            p(&trained.join("train.jsonl"))
        );
    }
    Ok(())
}
