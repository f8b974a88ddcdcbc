//! `cargo xtask reproduce`: the paper's experiments on the demo's synthetic data, on the CPU.
//!
//! Trains the small preset once per orientation loss (L2, Qloss, ShapeMatch) on the demo's dataset,
//! and the small PoseCNN as the baseline, evaluates each with every aggregation of the paper's
//! tables (PoseCNN with its RoI head), with the predicted and with the ground-truth segmentation,
//! and writes `docs/reproduction.md`: the paper's tables with this project's numbers beside the
//! paper's, and whether each of the paper's findings holds here.
//! Every number written is read from the `report.json` files the CLI wrote.

use crate::demo::{self, number, read_report, step};
use crate::project_root;
use anyhow::{Context, Result};
use serde_json::Value;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

/// Minutes of training per model in the full run; four models take about four times this, plus
/// about two minutes of evaluation each.
const MINUTES_PER_LOSS: &str = "8";
/// Training steps at most per loss (the time limit usually ends a run first).
const ITERS: &str = "4000";

/// Every aggregation the paper's tables list, in the quat-agg spelling.
const AGGS: &str = "naive,markley,markley-norm,markley-segm,pruned(0.5),pruned(0.75),pruned(0.85),\
pruned(0.9),pruned(0.95),single,ransac(0.1),ransac(0.2),ransac(0.3),ransac(0.4),wransac(0.1),\
wransac(0.2),wransac(0.3),wransac(0.4)";

/// One row of a paper table: our method name, the label the paper prints, and the paper's
/// AUC P, AUC S, rotation-only AUC P and rotation-only AUC S.
type PaperRow = (&'static str, &'static str, [f64; 4]);

/// "Weighting strategies for ConvPoseCNN L2" (Table `tab:resultspixell2`).
const WEIGHTING: [PaperRow; 3] = [
    ("markley", "unit weights", [56.59, 78.86, 72.87, 90.68]),
    ("markley-norm", "norm weights", [57.13, 79.01, 73.84, 91.02]),
    (
        "markley-segm",
        "segm. weights",
        [56.63, 78.87, 72.95, 90.71],
    ),
];
/// "Quaternion pruning for ConvPoseCNN L2" (Table `tab:resultsl2pruned`); pruned(0) is the norm-weighted average.
const PRUNING: [PaperRow; 6] = [
    ("markley-norm", "pruned(0)", [57.13, 79.01, 73.84, 91.02]),
    ("pruned(0.5)", "pruned(0.5)", [57.43, 79.14, 74.43, 91.33]),
    ("pruned(0.75)", "pruned(0.75)", [57.43, 79.19, 74.48, 91.45]),
    ("pruned(0.9)", "pruned(0.9)", [57.37, 79.23, 74.41, 91.50]),
    ("pruned(0.95)", "pruned(0.95)", [57.39, 79.21, 74.45, 91.50]),
    ("single", "single", [57.11, 79.22, 74.00, 91.46]),
];
/// "Clustering strategies for ConvPoseCNN L2" (Table `tab:resultsransacl2`).
const CLUSTERING: [PaperRow; 7] = [
    ("ransac(0.1)", "RANSAC(0.1)", [57.18, 79.16, 74.12, 91.37]),
    ("ransac(0.2)", "RANSAC(0.2)", [57.36, 79.20, 74.40, 91.45]),
    ("ransac(0.3)", "RANSAC(0.3)", [57.27, 79.20, 74.13, 91.35]),
    ("ransac(0.4)", "RANSAC(0.4)", [57.00, 79.13, 73.55, 91.14]),
    (
        "wransac(0.1)",
        "W-RANSAC(0.1)",
        [57.27, 79.20, 74.29, 91.45],
    ),
    (
        "wransac(0.2)",
        "W-RANSAC(0.2)",
        [57.42, 79.26, 74.53, 91.56],
    ),
    (
        "wransac(0.3)",
        "W-RANSAC(0.3)",
        [57.38, 79.24, 74.36, 91.46],
    ),
];
/// "Results for ConvPoseCNN Shape" (Table `tab:convposecnnshaperesults`).
const SHAPE: [PaperRow; 12] = [
    ("naive", "average", [54.27, 78.94, 70.02, 90.91]),
    (
        "markley-norm",
        "norm weighted",
        [55.54, 79.27, 72.15, 91.55],
    ),
    ("pruned(0.5)", "pruned(0.5)", [55.33, 79.29, 71.82, 91.45]),
    ("pruned(0.75)", "pruned(0.75)", [54.62, 79.09, 70.56, 91.00]),
    ("pruned(0.85)", "pruned(0.85)", [53.86, 78.85, 69.34, 90.57]),
    ("pruned(0.9)", "pruned(0.9)", [53.23, 78.66, 68.37, 90.25]),
    ("ransac(0.2)", "RANSAC(0.2)", [49.44, 77.65, 63.09, 88.73]),
    ("ransac(0.3)", "RANSAC(0.3)", [50.47, 77.92, 64.53, 89.18]),
    ("ransac(0.4)", "RANSAC(0.4)", [51.19, 78.09, 65.61, 89.50]),
    (
        "wransac(0.2)",
        "W-RANSAC(0.2)",
        [49.56, 77.73, 63.33, 88.85],
    ),
    (
        "wransac(0.3)",
        "W-RANSAC(0.3)",
        [50.54, 77.91, 64.78, 89.21],
    ),
    (
        "wransac(0.4)",
        "W-RANSAC(0.4)",
        [51.33, 78.13, 65.94, 89.56],
    ),
];

/// A trained model of the final-results table: loss flag, label, the method the paper reports it
/// with, and the paper's AUC P, AUC S, rotation-only AUC P and S, NonSymC AUC P, SymC AUC S,
/// translation error in metres and IoU, full network then GT segmentation (Table `tab:transresults`).
struct FinalRow {
    loss: &'static str,
    label: &'static str,
    method: &'static str,
    full: [f64; 8],
    gt_seg: [f64; 8],
}

const FINAL: [FinalRow; 4] = [
    FinalRow {
        loss: "posecnn",
        label: "PoseCNN (own impl.)",
        method: "roi",
        full: [53.29, 78.31, 69.00, 90.49, 60.91, 57.91, 0.0465, 0.8071],
        gt_seg: [52.90, 80.11, 69.60, 91.63, 76.63, 84.15, 0.0345, 1.0],
    },
    FinalRow {
        loss: "qloss",
        label: "ConvPoseCNN Qloss",
        method: "wransac(0.1)",
        full: [57.16, 77.08, 80.51, 93.35, 64.75, 53.95, 0.0565, 0.7725],
        gt_seg: [57.73, 79.04, 81.20, 94.52, 88.27, 90.14, 0.0386, 1.0],
    },
    FinalRow {
        loss: "shape",
        label: "ConvPoseCNN Shape",
        method: "markley-norm",
        full: [55.54, 79.27, 72.15, 91.55, 62.77, 56.42, 0.0455, 0.8038],
        gt_seg: [56.27, 81.27, 72.53, 92.27, 77.32, 89.06, 0.0316, 1.0],
    },
    FinalRow {
        loss: "l2",
        label: "ConvPoseCNN L2",
        method: "wransac(0.2)",
        full: [57.42, 79.26, 74.53, 91.56, 63.48, 58.85, 0.0411, 0.8044],
        gt_seg: [59.50, 81.54, 76.37, 92.32, 80.67, 85.52, 0.0314, 1.0],
    },
];

/// The models trained: ConvPoseCNN once per orientation loss, in the order of the paper's "Loss
/// Variants", then the PoseCNN baseline (its RoI head, with PoseCNN's ShapeMatch), each with the
/// `train` flags that make it.
const MODELS: [(&str, [&str; 2]); 4] = [
    ("l2", ["--rot-loss", "l2"]),
    ("qloss", ["--rot-loss", "qloss"]),
    ("shape", ["--rot-loss", "shape"]),
    ("posecnn", ["--arch", "posecnn"]),
];

/// The reports of one trained model.
struct Model {
    loss: &'static str,
    steps: u64,
    /// Mean rotation loss of the first and of the last 200 logged training steps.
    rot_loss_first_last: (f64, f64),
    predicted: Value,
    gt_seg: Value,
}

fn method<'a>(report: &'a Value, name: &str) -> Option<&'a Value> {
    report["methods"]
        .as_array()?
        .iter()
        .find(|m| m["name"].as_str() == Some(name))
}

/// AUC P, AUC S, rotation-only AUC P and S of a method, NaN where absent.
fn aucs(report: &Value, name: &str) -> [f64; 4] {
    let Some(m) = method(report, name) else {
        return [f64::NAN; 4];
    };
    ["auc_add", "auc_adds", "rot_auc_add", "rot_auc_adds"].map(|k| number(m, k))
}

fn fmt(v: f64, digits: usize) -> String {
    if v.is_finite() {
        format!("{v:.digits$}")
    } else {
        "–".to_string()
    }
}

fn four_column_table(out: &mut String, rows: &[PaperRow], report: &Value) {
    out.push_str(
        "| method | AUC P (paper) | AUC P (here) | AUC S (paper) | AUC S (here) | rot. AUC P (paper) | rot. AUC P (here) | rot. AUC S (paper) | rot. AUC S (here) |\n",
    );
    out.push_str("| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |\n");
    for (name, label, paper) in rows {
        let here = aucs(report, name);
        let _ = write!(out, "| {label} (`{name}`) |");
        for k in 0..4 {
            let _ = write!(out, " {:.2} | {} |", paper[k], fmt(here[k], 1));
        }
        out.push('\n');
    }
}

fn holds(yes: bool) -> &'static str {
    if yes {
        "holds here"
    } else {
        "does not hold here"
    }
}

/// The dense diagnostics of a report as one line.
fn dense_line(report: &Value) -> String {
    let d = &report["dense"];
    let opt = |k: &str, digits: usize| d[k].as_f64().map_or("–".to_string(), |v| fmt(v, digits));
    format!(
        "Spearman(norm, error) {} over {} pixels; mean raw norm {} at boundaries ({} pixels) and {} inside ({} pixels)",
        opt("norm_error_spearman", 3),
        d["spearman_pixels"]
            .as_u64()
            .map_or("?".into(), |v| v.to_string()),
        opt("norm_boundary", 3),
        d["boundary_pixels"]
            .as_u64()
            .map_or("?".into(), |v| v.to_string()),
        opt("norm_interior", 3),
        d["interior_pixels"]
            .as_u64()
            .map_or("?".into(), |v| v.to_string()),
    )
}

/// The mean rotation loss of the first and of the last 200 training steps in `run`'s log.
fn rotation_loss_trend(run: &Path) -> Result<(f64, f64)> {
    let path = run.join("train.jsonl");
    let text =
        std::fs::read_to_string(&path).with_context(|| format!("reading {}", path.display()))?;
    let rot: Vec<f64> = text
        .lines()
        .filter_map(|l| serde_json::from_str::<Value>(l).ok())
        .filter(|l| l["kind"] == "train")
        .filter_map(|l| l["rot"].as_f64())
        .collect();
    let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len().max(1) as f64;
    let window = rot.len().min(200);
    Ok((mean(&rot[..window]), mean(&rot[rot.len() - window..])))
}

fn steps_trained(run: &Path) -> Result<u64> {
    let path = run.join("train_state.json");
    let text =
        std::fs::read_to_string(&path).with_context(|| format!("reading {}", path.display()))?;
    let state: Value =
        serde_json::from_str(&text).with_context(|| format!("parsing {}", path.display()))?;
    Ok(state["step"].as_u64().unwrap_or(0))
}

fn cpu_name() -> String {
    std::fs::read_to_string("/proc/cpuinfo")
        .ok()
        .and_then(|t| {
            t.lines()
                .find(|l| l.starts_with("model name"))
                .and_then(|l| l.split(':').nth(1))
                .map(|s| s.trim().to_string())
        })
        .unwrap_or_else(|| "unknown CPU".to_string())
}

fn git_head() -> String {
    std::process::Command::new("git")
        .args(["rev-parse", "--short", "HEAD"])
        .current_dir(project_root())
        .output()
        .ok()
        .and_then(|o| String::from_utf8(o.stdout).ok())
        .map_or_else(|| "unknown".to_string(), |s| s.trim().to_string())
}

pub(crate) fn run(args: &[String]) -> Result<()> {
    let quick = args.iter().any(|a| a == "--quick");
    let (plan, iters, minutes) = if quick {
        (&demo::QUICK, "20", "1")
    } else {
        (&demo::FULL, ITERS, MINUTES_PER_LOSS)
    };
    let root = project_root().join("runs/reproduce");
    if args.iter().any(|a| a == "--report-only") {
        return write_document(&root, quick, minutes, None);
    }
    // `--eval-only` evaluates the last run's trained models again (after a change to `eval`).
    let train = !args.iter().any(|a| a == "--eval-only");
    if train && root.exists() {
        std::fs::remove_dir_all(&root)
            .with_context(|| format!("removing the previous {}", root.display()))?;
    }
    let p = |p: &PathBuf| p.display().to_string();
    let data = root.join("data");
    let started = std::time::Instant::now();
    let total_steps = if train {
        1 + 3 * MODELS.len()
    } else {
        2 * MODELS.len()
    };
    let mut done = 0;
    let mut header = |what: &str| {
        done += 1;
        format!(
            "[{done}/{total_steps}, {:.1} min] {what}",
            started.elapsed().as_secs_f64() / 60.0
        )
    };
    if train {
        step(
            &header("synthesize the demo's dataset"),
            &[
                "--out",
                &p(&data),
                "--frames",
                plan.frames,
                "--width",
                demo::WIDTH,
                "--height",
                demo::HEIGHT,
                "--classes",
                demo::CLASSES,
                "--objects-per-frame",
                demo::OBJECTS_PER_FRAME,
                "--seed",
                "0",
            ],
            "synth",
        )?;
    }
    for (loss, flags) in MODELS {
        let run = root.join(loss);
        if train {
            step(
                &header(&format!(
                    "train the small preset with {} ({minutes} min)",
                    flags.join(" ")
                )),
                &[
                    "--data",
                    &p(&data),
                    "--out",
                    &p(&run),
                    "--preset",
                    "small",
                    flags[0],
                    flags[1],
                    "--iters",
                    iters,
                    "--time-limit-min",
                    minutes,
                ]
                .iter()
                .chain(&demo::CPU_TRAINING)
                .copied()
                .collect::<Vec<_>>(),
                "train",
            )?;
        }
        for gt_seg in [false, true] {
            let out = run.join(if gt_seg { "eval-gt-seg" } else { "eval" });
            let mut eval_args = vec![
                "--data".to_string(),
                p(&data),
                "--split".into(),
                "keyframe".into(),
                "--checkpoint".into(),
                p(&run),
                "--agg".into(),
                AGGS.into(),
                "--no-timings".into(),
                "--out".into(),
                p(&out),
            ];
            if gt_seg {
                eval_args.push("--gt-seg".into());
            }
            let eval_args: Vec<&str> = eval_args.iter().map(String::as_str).collect();
            let what = if gt_seg {
                format!("evaluate the {loss} model with the ground-truth segmentation")
            } else {
                format!("evaluate the {loss} model")
            };
            step(&header(&what), &eval_args, "eval")?;
        }
    }
    write_document(
        &root,
        quick,
        minutes,
        train.then(|| started.elapsed().as_secs_f64() / 60.0),
    )
}

/// Reads the reports of a finished run below `root` and writes the document; `minutes_total` is
/// the run's duration when it has just finished (`--report-only` rewrites it from the reports).
fn write_document(
    root: &Path,
    quick: bool,
    minutes: &str,
    minutes_total: Option<f64>,
) -> Result<()> {
    let mut models = Vec::new();
    for (loss, _) in MODELS {
        let run = root.join(loss);
        models.push(Model {
            loss,
            steps: steps_trained(&run)?,
            rot_loss_first_last: rotation_loss_trend(&run)?,
            predicted: read_report(&run.join("eval/report.json"))?,
            gt_seg: read_report(&run.join("eval-gt-seg/report.json"))?,
        });
    }
    let text = document(&models, quick, minutes, minutes_total);
    let target = if quick {
        root.join("reproduction.md")
    } else {
        project_root().join("docs/reproduction.md")
    };
    std::fs::write(&target, text).with_context(|| format!("writing {}", target.display()))?;
    println!("\nwrote {}", target.display());
    Ok(())
}

fn model<'a>(models: &'a [Model], loss: &str) -> &'a Model {
    models
        .iter()
        .find(|m| m.loss == loss)
        .expect("every loss was trained")
}

fn document(models: &[Model], quick: bool, minutes: &str, minutes_total: Option<f64>) -> String {
    let mut out = String::new();
    let l2 = model(models, "l2");
    let shape = model(models, "shape");
    write_introduction(&mut out, models, quick, minutes, minutes_total);
    write_dense_norms(&mut out, models);
    write_dense_norm_finding(&mut out, l2);
    write_l2_mean_explanation(&mut out, l2);
    write_weighting(&mut out, l2);
    write_pruning(&mut out, l2);
    write_clustering(&mut out, l2);
    write_shape_results(&mut out, shape);
    write_final_results(&mut out, models);
    out
}

/// The title, where and how the document was written, what the run did and how to read it.
fn write_introduction(
    out: &mut String,
    models: &[Model],
    quick: bool,
    minutes: &str,
    minutes_total: Option<f64>,
) {
    let _ = writeln!(
        out,
        "# The paper's experiments, reproduced on synthetic data\n"
    );
    let _ = writeln!(
        out,
        "Written by `cargo xtask reproduce{}` at commit `{}` on {} ({} logical CPUs){}.",
        if quick { " --quick" } else { "" },
        git_head(),
        cpu_name(),
        std::thread::available_parallelism().map_or(0, |n| n.get()),
        minutes_total.map_or(String::new(), |m| format!(", in {m:.0} minutes"))
    );
    let _ = writeln!(
        out,
        "It synthesizes the demo's dataset (five YCB-Video objects at 160×128, `docs/results.md`), trains the \
small preset from random weights for {minutes} minutes per orientation loss, and the small PoseCNN (its RoI head trained with \
PoseCNN's ShapeMatch on jittered ground-truth boxes, evaluated on the Hough layer's boxes as the method `roi`) as the baseline (SGD, momentum 0.9, lr 0.01 after a 100-step warm-up, \
gradient norm clipped at 100, batch 2, PoseCNN's augmentation), and evaluates each model on the {} held-out keyframes ({} instances) \
with every aggregation of the paper's tables, once with the predicted and once with the ground-truth segmentation. Steps reached: {}.\n",
        models[0].predicted["frames"],
        models[0].predicted["instances"],
        models
            .iter()
            .map(|m| format!("{} {}", m.loss, m.steps))
            .collect::<Vec<_>>()
            .join(", ")
    );
    let _ = writeln!(
        out,
        "The paper's numbers are for the full network trained about 300,000 iterations on YCB-Video, ours for a network a quarter as wide \
trained minutes on a toy dataset: compare directions, not values. AUCs in %.\n"
    );
}

/// The dense diagnostics, the paper's central observation: one line per model with dense
/// quaternions, then the same within each class.
fn write_dense_norms(out: &mut String, models: &[Model]) {
    let _ = writeln!(
        out,
        "## Dense quaternion norms (\"Final Results\", Figure \"Qualitative results\")\n"
    );
    let _ = writeln!(
        out,
        "The paper: the norm of a dense quaternion before normalisation \"is lower in these regions\" of high error near \
boundaries, \"resulting in outputs close to zero\" where the network is pulled several ways (an effect of a loss on the raw \
output, such as L2).\n"
    );
    // PoseCNN has one quaternion per RoI, no dense ones.
    let dense_models: Vec<&Model> = models.iter().filter(|m| m.loss != "posecnn").collect();
    for m in &dense_models {
        let _ = writeln!(out, "- {}: {}.", m.loss, dense_line(&m.predicted));
    }
    let _ = writeln!(
        out,
        "\nWithin each class (the pooled figure also mixes the classes' typical norms and errors):\n"
    );
    out.push_str("| loss | class | pixels | Spearman(norm, error) | mean norm, boundary | mean norm, interior |\n");
    out.push_str("| --- | --- | ---: | ---: | ---: | ---: |\n");
    for m in &dense_models {
        write_dense_class_rows(out, m);
    }
}

/// One row of the per-class dense table for each class of `m`'s predicted-segmentation report.
fn write_dense_class_rows(out: &mut String, m: &Model) {
    let empty = Vec::new();
    for c in m.predicted["dense"]["per_class"]
        .as_array()
        .unwrap_or(&empty)
    {
        let f = |k: &str| c[k].as_f64().map_or("–".to_string(), |v| fmt(v, 3));
        let _ = writeln!(
            out,
            "| {} | {} | {} | {} | {} | {} |",
            m.loss,
            c["name"].as_str().unwrap_or("?"),
            c["pixels"],
            f("norm_error_spearman"),
            f("norm_boundary"),
            f("norm_interior")
        );
    }
}

/// The mean raw norm of the L2 model's dense quaternions at boundaries and inside objects, NaN
/// where absent.
fn l2_boundary_interior_norms(l2: &Model) -> (f64, f64) {
    let d = &l2.predicted["dense"];
    (
        d["norm_boundary"].as_f64().unwrap_or(f64::NAN),
        d["norm_interior"].as_f64().unwrap_or(f64::NAN),
    )
}

/// Whether the paper's norm finding holds for the L2 model: the norm falls as the error rises,
/// and is lower at boundaries.
fn write_dense_norm_finding(out: &mut String, l2: &Model) {
    let spearman = l2.predicted["dense"]["norm_error_spearman"]
        .as_f64()
        .unwrap_or(f64::NAN);
    let (boundary, interior) = l2_boundary_interior_norms(l2);
    let _ = writeln!(
        out,
        "\nFor the L2 model, a Spearman correlation below −0.2 (norm falls as error rises) {} ({}), and a lower norm at \
boundaries than inside {} ({} against {}).\n",
        holds(spearman < -0.2),
        fmt(spearman, 3),
        holds(boundary < interior),
        fmt(boundary, 3),
        fmt(interior, 3)
    );
}

/// Whether the L2 branch learned more than the mean of its targets: a network that predicts one
/// quaternion m = E\[g\] per class has the raw L2 E|m − g|² = 1 − |m|², so a training loss at
/// 1 − (mean norm)² means the branch cannot yet tell orientations apart, and its norm has no
/// certainty to carry.
fn write_l2_mean_explanation(out: &mut String, l2: &Model) {
    let (first, last) = l2.rot_loss_first_last;
    let (boundary, interior) = l2_boundary_interior_norms(l2);
    let d = &l2.predicted["dense"];
    let (nb, ni) = (
        d["boundary_pixels"].as_f64().unwrap_or(f64::NAN),
        d["interior_pixels"].as_f64().unwrap_or(f64::NAN),
    );
    let mean_norm = (boundary * nb + interior * ni) / (nb + ni);
    let _ = writeln!(
        out,
        "Why: the L2 model's rotation loss went from {} (mean of the first 200 steps) to {} (the last 200). \
A network that predicts one quaternion per class, the mean m of its targets, has the raw L2 loss 1 − |m|²; with the mean \
raw norm of {} on the keyframes that is {}. {} \
The mechanism itself is checked where training can converge, in `convposecnn-model`'s test \
`overfit::raw_l2_gives_ambiguous_pixels_a_short_quaternion`: two identical images whose targets for one object are 180° apart \
drive that object's raw norm to √½ and the unambiguous object's to 1.\n",
        fmt(first, 3),
        fmt(last, 3),
        fmt(mean_norm, 3),
        fmt(1.0 - mean_norm * mean_norm, 3),
        if (last - (1.0 - mean_norm * mean_norm)).abs() < 0.1 {
            "The two agree: in these minutes the orientation branch learned the class-wise mean orientation and little \
more, so there is no certainty for the norm to carry yet, and the paper's direction cannot be expected; the paper's \
network trained about 300,000 iterations from ImageNet weights."
        } else {
            "They differ, so the branch predicts more than the class-wise mean."
        }
    );
}

/// Table "Weighting strategies" and whether norm weights beat unit weights.
fn write_weighting(out: &mut String, l2: &Model) {
    let _ = writeln!(
        out,
        "## Weighting strategies for ConvPoseCNN L2 (Table \"Weighting strategies\")\n"
    );
    four_column_table(out, &WEIGHTING, &l2.predicted);
    let unit = aucs(&l2.predicted, "markley")[1];
    let norm = aucs(&l2.predicted, "markley-norm")[1];
    let _ = writeln!(
        out,
        "\nThe paper finds norm weights best. Norm weights at least as good as unit weights in AUC S {} ({} against {}).\n",
        holds(norm >= unit),
        fmt(norm, 1),
        fmt(unit, 1)
    );
}

/// Table "Quaternion pruning" and whether some pruning beats none.
fn write_pruning(out: &mut String, l2: &Model) {
    let _ = writeln!(
        out,
        "## Quaternion pruning for ConvPoseCNN L2 (Table \"Quaternion pruning\")\n"
    );
    four_column_table(out, &PRUNING, &l2.predicted);
    let norm = aucs(&l2.predicted, "markley-norm")[1];
    let best_pruned = PRUNING[1..5]
        .iter()
        .map(|(n, _, _)| aucs(&l2.predicted, n)[1])
        .fold(f64::NAN, f64::max);
    let _ = writeln!(
        out,
        "\nThe paper finds a small gain from pruning. Some pruned(λ > 0) at least as good as pruned(0) in AUC S {} (best {} against {}).\n",
        holds(best_pruned >= norm),
        fmt(best_pruned, 1),
        fmt(norm, 1)
    );
}

/// Table "Clustering strategies" and whether W-RANSAC beats RANSAC at most thresholds.
fn write_clustering(out: &mut String, l2: &Model) {
    let _ = writeln!(
        out,
        "## Clustering strategies for ConvPoseCNN L2 (Table \"Clustering strategies\")\n"
    );
    four_column_table(out, &CLUSTERING, &l2.predicted);
    let thresholds = ["0.1", "0.2", "0.3"];
    let weighted_wins = thresholds
        .iter()
        .filter(|t| {
            aucs(&l2.predicted, &format!("wransac({t})"))[1]
                >= aucs(&l2.predicted, &format!("ransac({t})"))[1]
        })
        .count();
    let _ = writeln!(
        out,
        "\nThe paper finds W-RANSAC generally a bit better than RANSAC at the same threshold. Here W-RANSAC is at least as good in AUC S at {weighted_wins} of {} thresholds; the direction {}.\n",
        thresholds.len(),
        holds(weighted_wins * 2 > thresholds.len())
    );
}

/// Table "Results for ConvPoseCNN Shape" and whether norm weighting helps and pruning does not.
fn write_shape_results(out: &mut String, shape: &Model) {
    let _ = writeln!(
        out,
        "## Results for ConvPoseCNN Shape (Table \"Results for ConvPoseCNN Shape\")\n"
    );
    four_column_table(out, &SHAPE, &shape.predicted);
    let average = aucs(&shape.predicted, "naive")[1];
    let shape_norm = aucs(&shape.predicted, "markley-norm")[1];
    let shape_pruned = aucs(&shape.predicted, "pruned(0.9)")[1];
    let _ = writeln!(
        out,
        "\nThe paper: norm weighting improves on the average ({}: {} against {}), pruning does not (pruned(0.9) below the norm-weighted average {}: {} against {}).\n",
        holds(shape_norm >= average),
        fmt(shape_norm, 1),
        fmt(average, 1),
        holds(shape_pruned < shape_norm),
        fmt(shape_pruned, 1),
        fmt(shape_norm, 1)
    );
}

/// Table "6D pose, translation, rotation, and segmentation results" and whether the ground-truth
/// segmentation raises every AUC of every model.
fn write_final_results(out: &mut String, models: &[Model]) {
    let _ = writeln!(
        out,
        "## Final results, full network and GT segmentation (Table \"6D pose, translation, rotation, and segmentation results\")\n"
    );
    out.push_str("| model | segm. | method | AUC P | AUC S | rot. AUC P | rot. AUC S | NonSymC AUC P | SymC AUC S | transl. error [m] | IoU |\n");
    out.push_str("| --- | --- | --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |\n");
    let mut all_raised = true;
    let mut raised_notes = Vec::new();
    for row in &FINAL {
        let m = model(models, row.loss);
        write_final_rows(out, row, m);
        let (raised, note) = gt_seg_gain(row, m);
        all_raised &= raised;
        raised_notes.push(note);
    }
    let _ = writeln!(
        out,
        "\nThe IoU column is that of the predicted segmentation in both rows (the paper writes 1 for GT segmentation). \
The paper: with the ground-truth segmentation every model improves. GT segmentation raising every AUC (P, S, rotation-only P and S) of every model {} ({}).\n",
        holds(all_raised),
        raised_notes.join("; ")
    );
}

/// The paper's and this project's rows of one model, with the predicted and then with the
/// ground-truth segmentation.
fn write_final_rows(out: &mut String, row: &FinalRow, m: &Model) {
    for (gt, paper, report) in [
        (false, row.full, &m.predicted),
        (true, row.gt_seg, &m.gt_seg),
    ] {
        let here = final_values(report, row.method);
        let segm = if gt { "GT" } else { "predicted" };
        let _ = write!(out, "| {} (paper) | {segm} | `{}` |", row.label, row.method);
        for (k, v) in paper.iter().enumerate() {
            let _ = write!(out, " {} |", fmt(*v, if k >= 6 { 4 } else { 2 }));
        }
        let _ = write!(
            out,
            "\n| {} (here) | {segm} | `{}` |",
            row.label, row.method
        );
        for (k, v) in here.iter().enumerate() {
            let _ = write!(out, " {} |", fmt(*v, if k >= 6 { 4 } else { 1 }));
        }
        out.push('\n');
    }
}

/// Whether the ground-truth segmentation raises all four AUCs of `row`'s method, and the note
/// `loss: predicted → GT, …` that shows it.
fn gt_seg_gain(row: &FinalRow, m: &Model) -> (bool, String) {
    let (p, g) = (aucs(&m.predicted, row.method), aucs(&m.gt_seg, row.method));
    let raised = (0..4).all(|k| g[k] > p[k]);
    let note = format!(
        "{}: {}",
        row.loss,
        (0..4)
            .map(|k| format!("{} → {}", fmt(p[k], 1), fmt(g[k], 1)))
            .collect::<Vec<_>>()
            .join(", ")
    );
    (raised, note)
}

/// AUC P, AUC S, rotation-only AUC P and S, NonSymC AUC P, SymC AUC S, translation error in metres and IoU.
fn final_values(report: &Value, name: &str) -> [f64; 8] {
    let [p, s, rp, rs] = aucs(report, name);
    let m = method(report, name);
    let get = |k: &str| m.map_or(f64::NAN, |m| number(m, k));
    [
        p,
        s,
        rp,
        rs,
        get("nonsym_auc_add"),
        get("sym_auc_adds"),
        get("mean_translation_error_m"),
        number(report, "segmentation_iou"),
    ]
}
