//! `cargo xtask lmo`: the real-image model `models/lmo-small`, rebuilt from the LM-O photographs.
//!
//! 1. The split: the 150 photographs of `LMO_REAL_DIR` (default `../shared/data/lmo-real`),
//!    sorted by image id, in blocks of [`BLOCK`] consecutive images; blocks [`TEST_BLOCKS`] are
//!    the test block, [`VAL_BLOCKS`] the validation block and the rest the training images.
//!    Neighbouring frames of the video are nearly the same view, so whole blocks are held out.
//!    The BOP dataset `runs/lmo/data` gets one split folder each (`train_real`, `val_real`,
//!    `test`), the test block's BOP19 targets, and the camera and models.
//! 2. `convposecnn bop-masks` on each split: the photographs ship no masks.
//! 3. `convposecnn synth --models-of` with [`RENDERING`]: renders of the dataset's own 8 models
//!    as `train_pbr`.
//! 4. `convposecnn train` with [`TRAINING`] into `runs/lmo/model`, on the training photographs
//!    and the renders, validating on `val_real` only, so that `best.safetensors` never sees a
//!    test image.
//! 5. `convposecnn eval` on the test block, then `convposecnn bop-eval` (MSSD and MSPD: the
//!    photographs have no depth, which VSD needs).
//!
//! 6. The error budget of the test block ([`error_budget`]): per object, the median centre
//!    error in pixels, depth error in centimetres and rotation error in degrees of the estimates
//!    against the ground truth, and the targets with no estimate, so that a reader sees which
//!    head fails.
//!
//! `--data-only` stops after step 3; `--eval-only [--checkpoint DIR]` runs steps 5 and 6 on the
//! data of an earlier run with the model in `runs/lmo/model` or `DIR` (`models/lmo-small`).

use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use serde_json::{Map, Value};

use crate::demo::step;
use crate::project_root;

/// Where the LM-O photographs are looked for.
const SOURCE_ENV: &str = "LMO_REAL_DIR";
/// The one scene of the photographs.
const SCENE: &str = "000002";
/// Images per block of consecutive ids.
const BLOCK: usize = 10;
/// The test blocks (30 images).
const TEST_BLOCKS: [usize; 3] = [2, 7, 12];
/// The validation blocks (20 images).
const VAL_BLOCKS: [usize; 2] = [4, 10];

/// The renders of the models (LM-O's README distances and elevations, the command's defaults).
pub(crate) const RENDERING: [&str; 6] = ["--split", "train_pbr", "--frames", "2000", "--seed", "0"];

/// The training of the shipped model (docs/real-images.md gives the reason for each setting).
pub(crate) const TRAINING: [&str; 38] = [
    "--train-split",
    "train_real",
    "--syn-split",
    "train_pbr",
    "--syn-ratio",
    "0.5",
    "--select-on",
    "val-iou",
    "--val-split",
    "val_real",
    "--preset",
    "small",
    "--downsample",
    "4",
    "--lr",
    "0.01",
    "--warmup-steps",
    "100",
    "--max-grad-norm",
    "100",
    "--seg-hard-threshold",
    "0.9",
    "--seg-score",
    "linear",
    "--val-every",
    "500",
    "--val-frames",
    "20",
    "--checkpoint-every",
    "500",
    "--iters",
    "20000",
    "--time-limit-min",
    "90",
    "--seed",
    "0",
    "--rot-loss",
    "qloss",
];

pub(crate) fn run(args: &[String]) -> Result<()> {
    let source = std::env::var_os(SOURCE_ENV)
        .map(PathBuf::from)
        .unwrap_or_else(|| project_root().join("../shared/data/lmo-real"));
    let scene_gt = source.join("test").join(SCENE).join("scene_gt.json");
    if !scene_gt.is_file() {
        bail!(
            "no LM-O photographs at {} (no {}); set {SOURCE_ENV}",
            source.display(),
            scene_gt.display()
        );
    }
    let root = project_root().join("runs/lmo");
    let data = root.join("data");
    if args.iter().any(|a| a == "--eval-only") {
        let model = args
            .iter()
            .position(|a| a == "--checkpoint")
            .and_then(|i| args.get(i + 1))
            .map_or_else(|| root.join("model"), PathBuf::from);
        let out = root.join(format!(
            "eval-{}",
            model
                .file_name()
                .map_or("model".into(), |n| n.to_string_lossy())
        ));
        return evaluate(&data, &model, &out);
    }
    let model = root.join("model");
    for dir in [&data, &model] {
        if dir.exists() {
            std::fs::remove_dir_all(dir)
                .with_context(|| format!("removing the previous {}", dir.display()))?;
        }
    }
    let started = std::time::Instant::now();
    eprintln!("\n== the split, in {}", data.display());
    write_split(&source, &data)?;
    let d = data.display().to_string();
    for split in ["train_real", "val_real", "test"] {
        step(
            &format!("masks of {split}"),
            &["--dataset", &d, "--split", split],
            "bop-masks",
        )?;
    }
    let mut render = vec!["--models-of", &d];
    render.extend(RENDERING);
    step("renders of the models", &render, "synth")?;
    if args.iter().any(|a| a == "--data-only") {
        return Ok(());
    }
    let m = model.display().to_string();
    let mut train = vec!["--data", &d, "--out", &m];
    train.extend(TRAINING);
    step("train", &train, "train")?;
    evaluate(&data, &model, &model.join("eval-test"))?;
    eprintln!(
        "\nxtask lmo: done in {:.1} min; the model is {}",
        started.elapsed().as_secs_f64() / 60.0,
        model.display()
    );
    Ok(())
}

/// `eval` and `bop-eval` of `model` on the test block into `eval_dir`, then the error budget.
fn evaluate(data: &Path, model: &Path, eval_dir: &Path) -> Result<()> {
    let (d, m) = (data.display().to_string(), model.display().to_string());
    let e = eval_dir.display().to_string();
    step(
        "evaluate on the test block",
        &[
            "--data",
            &d,
            "--split",
            "test",
            "--checkpoint",
            &m,
            "--out",
            &e,
        ],
        "eval",
    )?;
    let csv = std::fs::read_dir(eval_dir)
        .with_context(|| format!("reading {}", eval_dir.display()))?
        .filter_map(|entry| entry.ok().map(|e| e.path()))
        .find(|p| p.extension().is_some_and(|x| x == "csv") && !p.ends_with("curves.csv"))
        .with_context(|| format!("no BOP19 CSV in {}", eval_dir.display()))?;
    step(
        "BOP19 scores of the test block",
        &[
            "--dataset",
            &d,
            "--results",
            &csv.display().to_string(),
            "--errors",
            "mssd,mspd",
            "--out",
            &eval_dir.join("bop19").display().to_string(),
        ],
        "bop-eval",
    )?;
    let budget = error_budget(data, &csv)?;
    let path = eval_dir.join("error_budget.md");
    std::fs::write(&path, &budget).with_context(|| format!("writing {}", path.display()))?;
    eprintln!(
        "\n== the error budget of the test block ({})\n{budget}",
        path.display()
    );
    Ok(())
}

/// An estimate of the results file: its score, R (row-major) and t in millimetres.
type Estimate = (f64, Vec<f64>, Vec<f64>);

/// One estimate's errors against its ground truth.
struct Errors {
    centre_px: f64,
    depth_cm: f64,
    rotation_deg: f64,
}

/// Per object of the test block's targets: how many, how many got an estimate, and the median
/// centre, depth and rotation errors of those estimates (each object appears once per LM-O
/// image, so an estimate is matched to the ground truth of its object). The rotation error is
/// the angle of R_est⁻¹·R_gt, without symmetries: for the symmetric egg box and glue it counts
/// a symmetric flip as an error.
pub(crate) fn error_budget(data: &Path, csv: &Path) -> Result<String> {
    let scene = data.join("test").join(SCENE);
    let gt = read_object(&scene.join("scene_gt.json"))?;
    let cameras = read_object(&scene.join("scene_camera.json"))?;
    let targets_path = data.join("test_targets_bop19.json");
    let targets: Vec<Value> = serde_json::from_str(
        &std::fs::read_to_string(&targets_path)
            .with_context(|| format!("reading {}", targets_path.display()))?,
    )?;
    let text =
        std::fs::read_to_string(csv).with_context(|| format!("reading {}", csv.display()))?;
    // The best-scored estimate of each (image, object).
    let mut best: std::collections::BTreeMap<(u64, u64), Estimate> =
        std::collections::BTreeMap::new();
    for line in text.lines().skip(1) {
        let fields: Vec<&str> = line.split(',').collect();
        if fields.len() < 7 {
            continue;
        }
        let numbers =
            |s: &str| -> Vec<f64> { s.split(' ').filter_map(|x| x.parse().ok()).collect() };
        let (im, obj) = (fields[1].parse::<u64>()?, fields[2].parse::<u64>()?);
        let score: f64 = fields[3].parse()?;
        if best.get(&(im, obj)).is_none_or(|b| b.0 < score) {
            best.insert((im, obj), (score, numbers(fields[4]), numbers(fields[5])));
        }
    }
    let mut rows: std::collections::BTreeMap<u64, (usize, Vec<Errors>)> = Default::default();
    for t in &targets {
        let (Some(im), Some(obj)) = (t["im_id"].as_u64(), t["obj_id"].as_u64()) else {
            continue;
        };
        let row = rows.entry(obj).or_insert((0, Vec::new()));
        row.0 += 1;
        let Some((_, r, tr)) = best.get(&(im, obj)) else {
            continue;
        };
        let key = im.to_string();
        let Some(truth) = gt[&key]
            .as_array()
            .and_then(|a| a.iter().find(|g| g["obj_id"].as_u64() == Some(obj)))
        else {
            continue;
        };
        let vec = |v: &Value| -> Vec<f64> {
            v.as_array()
                .map(|a| a.iter().filter_map(Value::as_f64).collect())
                .unwrap_or_default()
        };
        let (r_gt, t_gt, k) = (
            vec(&truth["cam_R_m2c"]),
            vec(&truth["cam_t_m2c"]),
            vec(&cameras[&key]["cam_K"]),
        );
        if r.len() != 9 || tr.len() != 3 || r_gt.len() != 9 || t_gt.len() != 3 || k.len() != 9 {
            continue;
        }
        let project = |t: &[f64]| [k[0] * t[0] / t[2] + k[2], k[4] * t[1] / t[2] + k[5]];
        let (p, q) = (project(tr), project(&t_gt));
        // trace(R_estᵀ·R_gt) = Σ R_est[i][j]·R_gt[i][j].
        let trace: f64 = r.iter().zip(&r_gt).map(|(a, b)| a * b).sum();
        row.1.push(Errors {
            centre_px: (p[0] - q[0]).hypot(p[1] - q[1]),
            depth_cm: (tr[2] - t_gt[2]).abs() / 10.0,
            rotation_deg: ((trace - 1.0) / 2.0).clamp(-1.0, 1.0).acos().to_degrees(),
        });
    }
    let median = |mut v: Vec<f64>| -> f64 {
        if v.is_empty() {
            return f64::NAN;
        }
        v.sort_by(f64::total_cmp);
        v[v.len() / 2]
    };
    let mut out = String::from(
        "| object | targets | estimated | median centre error [px] | median depth error [cm] | median rotation error [°] |\n| --- | --- | --- | --- | --- | --- |\n",
    );
    for (obj, (count, errors)) in rows {
        out.push_str(&format!(
            "| obj_{obj:06} | {count} | {} | {:.1} | {:.1} | {:.1} |\n",
            errors.len(),
            median(errors.iter().map(|e| e.centre_px).collect()),
            median(errors.iter().map(|e| e.depth_cm).collect()),
            median(errors.iter().map(|e| e.rotation_deg).collect()),
        ));
    }
    Ok(out)
}

/// Which split each block goes to.
fn split_of_block(block: usize) -> &'static str {
    if TEST_BLOCKS.contains(&block) {
        "test"
    } else if VAL_BLOCKS.contains(&block) {
        "val_real"
    } else {
        "train_real"
    }
}

/// Writes the BOP dataset of the three splits into `out`.
fn write_split(source: &Path, out: &Path) -> Result<()> {
    let scene = source.join("test").join(SCENE);
    let gt = read_object(&scene.join("scene_gt.json"))?;
    let mut ids: Vec<u32> = gt
        .keys()
        .map(|k| k.parse::<u32>().with_context(|| format!("image id `{k}`")))
        .collect::<Result<_>>()?;
    ids.sort_unstable();
    let split_of = |id: u32| -> &'static str {
        let index = ids.iter().position(|&i| i == id).unwrap_or(0);
        split_of_block(index / BLOCK)
    };
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    for file in ["camera.json", "models", "models_eval"] {
        copy_all(&source.join(file), &out.join(file))?;
    }
    for split in ["train_real", "val_real", "test"] {
        let dir = out.join(split).join(SCENE);
        std::fs::create_dir_all(dir.join("rgb"))
            .with_context(|| format!("creating {}", dir.display()))?;
        for file in ["scene_gt.json", "scene_camera.json", "scene_gt_info.json"] {
            let all = read_object(&scene.join(file))?;
            let kept: Map<String, Value> = all
                .into_iter()
                .filter(|(k, _)| k.parse::<u32>().is_ok_and(|id| split_of(id) == split))
                .collect();
            write_json(&dir.join(file), &Value::Object(kept))?;
        }
        for &id in ids.iter().filter(|&&id| split_of(id) == split) {
            let name = format!("{id:06}.png");
            copy_all(&scene.join("rgb").join(&name), &dir.join("rgb").join(&name))?;
        }
        let count = ids.iter().filter(|&&id| split_of(id) == split).count();
        eprintln!("{split}: {count} images");
    }
    let targets_path = source.join("test_targets_bop19.json");
    let targets: Vec<Value> = serde_json::from_str(
        &std::fs::read_to_string(&targets_path)
            .with_context(|| format!("reading {}", targets_path.display()))?,
    )
    .with_context(|| format!("parsing {}", targets_path.display()))?;
    let test_targets: Vec<Value> = targets
        .into_iter()
        .filter(|t| {
            t["im_id"]
                .as_u64()
                .and_then(|id| u32::try_from(id).ok())
                .is_some_and(|id| ids.contains(&id) && split_of(id) == "test")
        })
        .collect();
    write_json(
        &out.join("test_targets_bop19.json"),
        &Value::Array(test_targets),
    )
}

fn read_object(path: &Path) -> Result<Map<String, Value>> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    match serde_json::from_str(&text).with_context(|| format!("parsing {}", path.display()))? {
        Value::Object(map) => Ok(map),
        _ => bail!("{}: not a JSON object", path.display()),
    }
}

fn write_json(path: &Path, value: &Value) -> Result<()> {
    std::fs::write(path, serde_json::to_string(value)?)
        .with_context(|| format!("writing {}", path.display()))
}

/// Copies a file, or a folder with its files.
fn copy_all(from: &Path, to: &Path) -> Result<()> {
    if from.is_dir() {
        std::fs::create_dir_all(to).with_context(|| format!("creating {}", to.display()))?;
        for entry in
            std::fs::read_dir(from).with_context(|| format!("reading {}", from.display()))?
        {
            let path = entry?.path();
            if let Some(name) = path.file_name() {
                copy_all(&path, &to.join(name))?;
            }
        }
        return Ok(());
    }
    std::fs::copy(from, to)
        .map(|_| ())
        .with_context(|| format!("copying {} to {}", from.display(), to.display()))
}
