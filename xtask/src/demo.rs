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
    let folders = Folders::new(&project_root().join("runs/demo"));
    folders.remove_previous()?;
    let started = std::time::Instant::now();
    synthesize_dataset(&folders, &plan)?;
    make_untrained_network(&folders)?;
    evaluate_on_keyframes(
        "evaluate the untrained network on the held-out keyframes",
        &folders.data,
        &folders.untrained,
    )?;
    let train_minutes = train_on_cpu(&folders, &plan)?;
    evaluate_on_keyframes(
        "evaluate the trained network on the held-out keyframes",
        &folders.data,
        &folders.trained,
    )?;
    let keyframe = first_keyframe(&folders.data)?;
    picture_keyframe(&folders, &keyframe)?;
    let improved = print_comparison(&folders)?;
    print_outputs(&folders, &keyframe, train_minutes, started);
    check_learning(&plan, improved, &folders)
}

/// The demo's folders below `runs/demo`: the dataset and the two networks' run folders.
struct Folders {
    data: PathBuf,
    untrained: PathBuf,
    trained: PathBuf,
}

impl Folders {
    fn new(root: &Path) -> Self {
        Self {
            data: root.join("data"),
            untrained: root.join("untrained"),
            trained: root.join("trained"),
        }
    }

    /// Removes what a previous demo left in the three folders.
    fn remove_previous(&self) -> Result<()> {
        for dir in [&self.data, &self.untrained, &self.trained] {
            if dir.exists() {
                std::fs::remove_dir_all(dir)
                    .with_context(|| format!("removing the previous {}", dir.display()))?;
            }
        }
        Ok(())
    }

    /// The folder of the trained network's pictures.
    fn infer(&self) -> PathBuf {
        self.trained.join("infer")
    }
}

/// A path as a command-line argument.
fn arg(path: &Path) -> String {
    path.display().to_string()
}

fn synthesize_dataset(folders: &Folders, plan: &Plan) -> Result<()> {
    step(
        "synthesize the dataset",
        &[
            "--out",
            &arg(&folders.data),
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
    )
}

/// The small network as initialised, written as a run folder by a 0-step `train`.
fn make_untrained_network(folders: &Folders) -> Result<()> {
    step(
        "the untrained small network",
        &[
            "--data",
            &arg(&folders.data),
            "--out",
            &arg(&folders.untrained),
            "--preset",
            "small",
            "--iters",
            "0",
        ],
        "train",
    )
}

/// Evaluates the network of the run folder `run` on the keyframes of `data` into `run/eval`.
fn evaluate_on_keyframes(what: &str, data: &Path, run: &Path) -> Result<()> {
    step(
        what,
        &[
            "--data",
            &arg(data),
            "--split",
            "keyframe",
            "--checkpoint",
            &arg(run),
            "--agg",
            AGGS,
            "--out",
            &arg(&run.join("eval")),
        ],
        "eval",
    )
}

/// Trains the small preset into the trained run folder; returns the minutes it took.
fn train_on_cpu(folders: &Folders, plan: &Plan) -> Result<f64> {
    let train_started = std::time::Instant::now();
    step(
        "train the small preset on the CPU",
        &[
            "--data",
            &arg(&folders.data),
            "--out",
            &arg(&folders.trained),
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
    Ok(train_started.elapsed().as_secs_f64() / 60.0)
}

/// The first frame of the dataset's keyframe list, trimmed.
fn first_keyframe(data: &Path) -> Result<String> {
    let keyframes = std::fs::read_to_string(data.join("image_sets/keyframe.txt"))
        .context("reading the keyframe list")?;
    let Some(first) = keyframes.lines().find(|l| !l.trim().is_empty()) else {
        bail!("the synthesized dataset has no keyframes");
    };
    Ok(first.trim().to_string())
}

/// The trained network's pictures of one held-out keyframe.
fn picture_keyframe(folders: &Folders, keyframe: &str) -> Result<()> {
    let image = folders
        .data
        .join("data")
        .join(format!("{keyframe}-color.png"));
    step(
        "pictures of one held-out keyframe",
        &[
            "--checkpoint",
            &arg(&folders.trained),
            "--image",
            &arg(&image),
            "--agg",
            "markley-norm",
            "--out",
            &arg(&folders.infer()),
        ],
        "infer",
    )
}

/// Prints the untrained and the trained network's AUCs side by side; returns whether every
/// method's ADD-S AUC gained at least [`REQUIRED_GAIN`] points.
fn print_comparison(folders: &Folders) -> Result<bool> {
    let before = read_report(&folders.untrained.join("eval/report.json"))?;
    let after = read_report(&folders.trained.join("eval/report.json"))?;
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
        print_method_row(b, a);
        improved &= number(a, "auc_adds") >= number(b, "auc_adds") + REQUIRED_GAIN;
    }
    Ok(improved)
}

/// One row of the comparison: method `b` of the untrained report, `a` of the trained one.
fn print_method_row(b: &Value, a: &Value) {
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
}

/// How long it took and where the reports, curves and pictures are.
fn print_outputs(
    folders: &Folders,
    keyframe: &str,
    train_minutes: f64,
    started: std::time::Instant,
) {
    let untrained_eval = folders.untrained.join("eval");
    let trained_eval = folders.trained.join("eval");
    println!(
        "\ntraining took {train_minutes:.1} min; the whole demo {:.1} min",
        started.elapsed().as_secs_f64() / 60.0
    );
    println!(
        "reports: {} and {}",
        arg(&untrained_eval.join("report.md")),
        arg(&trained_eval.join("report.md"))
    );
    println!(
        "curves:  {}/curve_{{add,adds,rotation,translation}}.png",
        arg(&trained_eval)
    );
    println!(
        "pictures of {keyframe}: {}/{{boxes,angular_error,quat_norm}}.png",
        arg(&folders.infer())
    );
}

/// Fails the full demo when training did not raise every method's ADD-S AUC enough; the smoke
/// test only says that the chain ran.
fn check_learning(plan: &Plan, improved: bool, folders: &Folders) -> Result<()> {
    if !plan.require_gain {
        println!("smoke test (--quick): the chain ran; 20 steps are not expected to learn");
        return Ok(());
    }
    if !improved {
        bail!(
            "the trained network's ADD-S AUC is not {REQUIRED_GAIN} points above the untrained one's for every method; see {}",
            arg(&folders.trained.join("train.jsonl"))
        );
    }
    Ok(())
}
