//! BOP19 MSSD and MSPD on the real LM-O sample (bop-data readers, adds-metrics' `bop19`)
//! against bop_toolkit's own numbers: every per-estimate error within 1e-9 relative (they agree
//! bit for bit), and `AR_mssd`, `AR_mspd` digit for digit (`golden/expected.json`).
//!
//! The sample is read where it lies: `BOP_LMO_SAMPLE`, default `../shared/data/bop-lmo-sample`
//! relative to the workspace root; the tests skip, saying so, when it is absent.

use adds_metrics::bop19::{
    self, ErrorJob, EvalModel, GtInstance, MAX_SYM_DISC_STEP, MatchEstimate, MatchGroup, PoseErrors,
};
use bop_data::{
    BopDataset, read_models_info, read_ply, read_results_csv, read_scene_camera, read_scene_gt,
    read_scene_gt_info, read_targets,
};
use convposecnn_e2e::workspace_root;
use nalgebra::Vector3;
use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};

/// Environment variable that points at the LM-O sample folder.
const BOP_LMO_SAMPLE_ENV: &str = "BOP_LMO_SAMPLE";
const MEGAPOSE_CSV: &str = "cnos-fastsammegapose_lmo-test_16ab01bd-f020-4194-9750-d42fc7f875d2.csv";
/// Relative agreement asked of every per-estimate error.
const REL_TOL: f64 = 1e-9;

fn lmo_sample(test: &str) -> Option<PathBuf> {
    let dir = std::env::var_os(BOP_LMO_SAMPLE_ENV)
        .map(PathBuf::from)
        .unwrap_or_else(|| workspace_root().join("../shared/data/bop-lmo-sample"));
    if dir.join("golden/expected.json").is_file() {
        return Some(dir);
    }
    #[allow(clippy::print_stderr, reason = "a skipped test must say why")]
    {
        eprintln!(
            "{test}: skipped, the LM-O sample is not at {} (set {BOP_LMO_SAMPLE_ENV})",
            dir.display()
        );
    }
    None
}

/// One evaluated (estimate, ground truth) pair: which estimate (its index among the results
/// file's rows of that image and object, bop_toolkit's `est_id`) against which gt.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
struct PairKey {
    im_id: u32,
    obj_id: u32,
    est_id: usize,
    gt_id: usize,
}

/// One (image, object)'s evaluated estimates with their `est_id`, in evaluation order.
type EstimatesById = Vec<(usize, MatchEstimate)>;

/// The whole BOP19 MSSD/MSPD evaluation of one results file on scene 2.
struct Evaluation {
    pairs: Vec<PairKey>,
    errors: Vec<PoseErrors>,
    ar_mssd: f64,
    ar_mspd: f64,
    mssd_tp: Vec<usize>,
    mspd_tp: Vec<usize>,
}

fn evaluate(root: &Path, csv: &Path, targets_path: &Path) -> Evaluation {
    const SCENE: u32 = 2;
    let data = BopDataset::open(root).expect("sample root");
    let info = read_models_info(&data.models_eval_info_path()).expect("models_info");
    let models: BTreeMap<u32, EvalModel> = info
        .iter()
        .map(|(&obj_id, mi)| {
            let continuous: Vec<bop19::ContinuousSymmetry> = mi
                .symmetries_continuous
                .iter()
                .map(|c| bop19::ContinuousSymmetry {
                    axis: Vector3::from(c.axis),
                    offset: Vector3::from(c.offset_mm),
                })
                .collect();
            let mesh = read_ply(&data.model_eval_path(obj_id)).expect("model");
            let model = EvalModel {
                points: mesh.vertices_mm,
                symmetries: bop19::symmetry_transformations(
                    &mi.symmetries_discrete,
                    &continuous,
                    MAX_SYM_DISC_STEP,
                ),
                diameter_mm: mi.diameter_mm,
            };
            (obj_id, model)
        })
        .collect();
    let scene = data.scene("test", SCENE);
    let scene_gt = read_scene_gt(&scene.scene_gt_path()).expect("scene_gt");
    let scene_gt_info = read_scene_gt_info(&scene.scene_gt_info_path()).expect("scene_gt_info");
    let scene_camera = read_scene_camera(&scene.scene_camera_path()).expect("scene_camera");

    // Targets per image, images in first-appearance order (bop_toolkit's dicts).
    let mut images: Vec<(u32, Vec<bop19::Target>)> = Vec::new();
    for t in read_targets(targets_path).expect("targets") {
        assert_eq!(t.scene_id, SCENE);
        let target = bop19::Target {
            obj_id: t.obj_id,
            inst_count: t.inst_count as usize,
        };
        match images.iter_mut().find(|(im, _)| *im == t.im_id) {
            Some((_, list)) => list.push(target),
            None => images.push((t.im_id, vec![target])),
        }
    }
    // Estimates per (image, object), in file order.
    let mut estimates: HashMap<(u32, u32), Vec<bop_data::results::ResultRow>> = HashMap::new();
    for row in read_results_csv(csv).expect("results") {
        if row.scene_id == SCENE {
            estimates
                .entry((row.im_id, row.obj_id))
                .or_default()
                .push(row);
        }
    }

    // eval_calc_errors: the top inst_count estimates of each target against every gt of its
    // object in the image.
    let mut pairs = Vec::new();
    let mut jobs = Vec::new();
    for (im_id, targets) in &images {
        let gts = &scene_gt[im_id];
        let k = scene_camera[im_id].k;
        for target in targets {
            let Some(rows) = estimates.get(&(*im_id, target.obj_id)) else {
                continue;
            };
            let scores: Vec<f64> = rows.iter().map(|r| r.score).collect();
            for est_id in bop19::top_estimates(&scores, Some(target.inst_count)) {
                for (gt_id, gt) in gts.iter().enumerate() {
                    if gt.obj_id != target.obj_id {
                        continue;
                    }
                    pairs.push(PairKey {
                        im_id: *im_id,
                        obj_id: target.obj_id,
                        est_id,
                        gt_id,
                    });
                    jobs.push(ErrorJob {
                        model: &models[&target.obj_id],
                        r_est: rows[est_id].r,
                        t_est: rows[est_id].t_mm,
                        r_gt: gt.r,
                        t_gt: gt.t_mm,
                        k,
                    });
                }
            }
        }
    }
    let errors = bop19::pose_errors_batch(&jobs);

    // eval_calc_scores: valid gts, then matching per threshold, pooled recall.
    let mut gt_valid: HashMap<u32, Vec<bool>> = HashMap::new();
    for (im_id, targets) in &images {
        let gts: Vec<GtInstance> = scene_gt[im_id]
            .iter()
            .zip(&scene_gt_info[im_id])
            .map(|(g, i)| GtInstance {
                obj_id: g.obj_id,
                visib_fract: i.visib_fract,
            })
            .collect();
        gt_valid.insert(*im_id, bop19::valid_gts(&gts, targets, -1.0));
    }
    let n_targets: usize = gt_valid
        .values()
        .map(|v| v.iter().filter(|&&b| b).count())
        .sum();

    let width_px = 640.0; // LM-O's im_size (dataset_params.py).
    let tps = |normalise: &dyn Fn(&PairKey, &PoseErrors) -> f64, thresholds: &[f64]| {
        // (image, object) → its evaluated estimates, in evaluation order.
        let mut groups: Vec<(u32, EstimatesById)> = Vec::new();
        let mut group_of: HashMap<(u32, u32), usize> = HashMap::new();
        for (key, err) in pairs.iter().zip(&errors) {
            let g = *group_of.entry((key.im_id, key.obj_id)).or_insert_with(|| {
                groups.push((key.im_id, Vec::new()));
                groups.len() - 1
            });
            let ests = &mut groups[g].1;
            let pos = match ests.iter().position(|(id, _)| *id == key.est_id) {
                Some(p) => p,
                None => {
                    let score = estimates[&(key.im_id, key.obj_id)][key.est_id].score;
                    ests.push((
                        key.est_id,
                        MatchEstimate {
                            score,
                            errors: Vec::new(),
                        },
                    ));
                    ests.len() - 1
                }
            };
            ests[pos].1.errors.push((key.gt_id, normalise(key, err)));
        }
        let lists: Vec<(u32, Vec<MatchEstimate>)> = groups
            .into_iter()
            .map(|(im, ests)| (im, ests.into_iter().map(|(_, e)| e).collect()))
            .collect();
        let match_groups: Vec<MatchGroup<'_>> = lists
            .iter()
            .map(|(im, ests)| MatchGroup {
                estimates: ests,
                gt_valid: &gt_valid[im],
            })
            .collect();
        thresholds
            .iter()
            .map(|&th| bop19::true_positives(&match_groups, th))
            .collect::<Vec<usize>>()
    };
    let mssd_tp = tps(
        &|key, e| bop19::normalise_mssd(e.mssd_mm, models[&key.obj_id].diameter_mm),
        &bop19::mssd_thresholds(),
    );
    let mspd_tp = tps(
        &|_, e| bop19::normalise_mspd(e.mspd_px, width_px),
        &bop19::mspd_thresholds(),
    );
    Evaluation {
        ar_mssd: bop19::average_recall(&bop19::recalls(&mssd_tp, n_targets)),
        ar_mspd: bop19::average_recall(&bop19::recalls(&mspd_tp, n_targets)),
        pairs,
        errors,
        mssd_tp,
        mspd_tp,
    }
}

/// bop_toolkit's error file (`errors_000002.json` of `eval_calc_errors.py`): pair → error.
fn golden_errors(path: &Path) -> HashMap<PairKey, f64> {
    // Python's json writes infinity as `Infinity`, which is not JSON.
    let text = std::fs::read_to_string(path)
        .expect("golden errors")
        .replace("Infinity", "null");
    let entries: serde_json::Value = serde_json::from_str(&text).expect("golden JSON");
    let mut out = HashMap::new();
    for e in entries.as_array().expect("a list") {
        let id = |k: &str| e[k].as_u64().expect("an id");
        for (gt, v) in e["errors"].as_object().expect("errors") {
            let key = PairKey {
                im_id: u32::try_from(id("im_id")).expect("u32"),
                obj_id: u32::try_from(id("obj_id")).expect("u32"),
                est_id: usize::try_from(id("est_id")).expect("usize"),
                gt_id: gt.parse().expect("a gt id"),
            };
            out.insert(key, v[0].as_f64().unwrap_or(f64::INFINITY));
        }
    }
    out
}

/// The largest relative difference to bop_toolkit's errors; infinities must agree exactly.
fn max_relative_error(
    pairs: &[PairKey],
    ours: impl Iterator<Item = f64>,
    golden: &HashMap<PairKey, f64>,
) -> f64 {
    assert_eq!(pairs.len(), golden.len(), "evaluated pairs");
    let mut worst = 0.0f64;
    for (key, got) in pairs.iter().zip(ours) {
        let want = golden[key];
        if want.is_infinite() || got.is_infinite() {
            assert_eq!(got, want, "{key:?}");
            continue;
        }
        worst = worst.max(((got - want) / want).abs());
    }
    worst
}

fn check_errors(ev: &Evaluation, dir: &Path) {
    let mssd = golden_errors(&dir.join("mssd_000002.json"));
    let mspd = golden_errors(&dir.join("mspd_000002.json"));
    let worst_mssd = max_relative_error(&ev.pairs, ev.errors.iter().map(|e| e.mssd_mm), &mssd);
    let worst_mspd = max_relative_error(&ev.pairs, ev.errors.iter().map(|e| e.mspd_px), &mspd);
    assert!(worst_mssd <= REL_TOL, "MSSD off by {worst_mssd:e} relative");
    assert!(worst_mspd <= REL_TOL, "MSPD off by {worst_mspd:e} relative");
}

#[test]
fn megapose_mssd_and_mspd_match_bop_toolkit() {
    let Some(root) = lmo_sample("megapose_mssd_and_mspd_match_bop_toolkit") else {
        return;
    };
    let golden = root.join("golden");
    let ev = evaluate(
        &root,
        &golden.join(MEGAPOSE_CSV),
        &root.join("test_targets_bop19.json"),
    );
    assert_eq!(ev.pairs.len(), 1205);
    check_errors(&ev, &golden.join("errors/megapose"));
    assert_eq!(
        ev.mssd_tp,
        [140, 396, 589, 708, 791, 848, 886, 912, 932, 938]
    );
    assert_eq!(
        ev.mspd_tp,
        [387, 833, 900, 926, 941, 944, 949, 956, 961, 970]
    );
    assert_eq!(ev.ar_mssd, 0.494_117_647_058_823_44);
    assert_eq!(ev.ar_mspd, 0.606_712_802_768_166_1);
}

#[test]
fn perturbed_ground_truth_matches_bop_toolkit() {
    let Some(root) = lmo_sample("perturbed_ground_truth_matches_bop_toolkit") else {
        return;
    };
    let golden = root.join("golden");
    let targets = golden.join("test_targets_im3.json");
    let ev = evaluate(&root, &golden.join("pertim3_lmo-test.csv"), &targets);
    check_errors(&ev, &golden.join("errors/pertim3"));
    assert_eq!(ev.ar_mssd, 0.7625);
    assert_eq!(ev.ar_mspd, 0.8375);

    // The ground truth itself scores 1.
    let ev = evaluate(&root, &golden.join("gtim3_lmo-test.csv"), &targets);
    assert!(
        ev.errors
            .iter()
            .all(|e| e.mssd_mm == 0.0 && e.mspd_px == 0.0)
    );
    assert_eq!((ev.ar_mssd, ev.ar_mspd), (1.0, 1.0));
}
