//! Render and VSD of estimate–ground-truth pairs at 640×480 on the real LM-O sample (image 3 of
//! test scene 2, the perturbed estimates of `golden/pertim3_lmo-test.csv`, `models_eval/` meshes):
//! two depth renders plus `adds_metrics::bop19::vsd::vsd` per pair, as an evaluator runs them.
//!
//! The sample is read from `BOP_LMO_SAMPLE` (default `../shared/data/bop-lmo-sample` next to the
//! workspace); without it the bench says so and measures nothing.
#![allow(
    clippy::print_stderr,
    reason = "a bench that measures nothing must say why"
)]

use std::path::PathBuf;

use adds_metrics::bop19::vsd::{Misalignment, Visibility, VsdConfig, VsdDepths, vsd, vsd_delta_mm};
use adds_metrics::bop19::vsd_taus;
use bop_data::{
    BopDataset, read_depth_mm, read_models_info, read_ply, read_results_csv, read_scene_camera,
    read_scene_gt,
};
use criterion::{Criterion, criterion_group, criterion_main};
use mesh_raster::{DepthMap, Mesh, Pinhole, render_depth};
use nalgebra::{Matrix3, Point3, Vector3};

const SCENE: u32 = 2;
const IMAGE: u32 = 3;
/// The pair of the single-pair bench: object 8, the driller, the largest of the image
/// (20,426 faces in `models_eval/`, about 5,300 pixels).
const SINGLE_OBJECT: u32 = 8;

/// One estimate–ground-truth pair of image 3.
struct Pair {
    obj_id: u32,
    mesh: Mesh,
    diameter_mm: f64,
    est: (Matrix3<f64>, Vector3<f64>),
    gt: (Matrix3<f64>, Vector3<f64>),
}

struct Sample {
    k: Matrix3<f64>,
    depth_mm: Vec<f32>,
    width: usize,
    height: usize,
    pairs: Vec<Pair>,
}

fn sample_dir() -> PathBuf {
    std::env::var_os("BOP_LMO_SAMPLE")
        .map(PathBuf::from)
        .unwrap_or_else(|| {
            PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../../shared/data/bop-lmo-sample")
        })
}

fn load(dir: &std::path::Path) -> Result<Sample, bop_data::Error> {
    let data = BopDataset::open(dir)?;
    let scene = data.scene("test", SCENE);
    let camera = read_scene_camera(&scene.scene_camera_path())?[&IMAGE].clone();
    let gts = read_scene_gt(&scene.scene_gt_path())?[&IMAGE].clone();
    let depth = read_depth_mm(
        &scene.dir.join(format!("depth/{IMAGE:06}.png")),
        camera.depth_scale,
    )?;
    let info = read_models_info(&data.models_eval_info_path())?;
    let rows = read_results_csv(&dir.join("golden/pertim3_lmo-test.csv"))?;
    let mut pairs = Vec::new();
    for row in rows
        .iter()
        .filter(|r| r.scene_id == SCENE && r.im_id == IMAGE)
    {
        let Some(gt) = gts.iter().find(|g| g.obj_id == row.obj_id) else {
            continue;
        };
        let ply = read_ply(&data.model_eval_path(row.obj_id))?;
        let vertices = ply
            .vertices_mm
            .iter()
            .map(|p| Point3::new(p[0] as f32, p[1] as f32, p[2] as f32))
            .collect();
        let mesh = Mesh::new(vertices, ply.faces).unwrap_or_else(|e| panic!("{e}"));
        pairs.push(Pair {
            obj_id: row.obj_id,
            mesh,
            diameter_mm: info[&row.obj_id].diameter_mm,
            est: (row.r, row.t_mm),
            gt: (gt.r, gt.t_mm),
        });
    }
    Ok(Sample {
        k: camera.k,
        width: depth.width as usize,
        height: depth.height as usize,
        depth_mm: depth.mm,
        pairs,
    })
}

/// Two renders and the VSD of one pair, into reused depth maps.
fn render_and_score(
    sample: &Sample,
    pair: &Pair,
    taus: &[f64],
    est: &mut DepthMap,
    gt: &mut DepthMap,
) -> Vec<f64> {
    let camera = Pinhole::from_matrix(&sample.k);
    render_depth(&pair.mesh, &pair.est.0, &pair.est.1, &camera, est);
    render_depth(&pair.mesh, &pair.gt.0, &pair.gt.1, &camera, gt);
    let config = VsdConfig {
        delta_mm: vsd_delta_mm("lmo"),
        taus,
        misalignment: Misalignment::RelativeToDiameter(pair.diameter_mm),
        visibility: Visibility::Bop19,
    };
    let depths = VsdDepths {
        estimate: est.depth(),
        ground_truth: gt.depth(),
        test: &sample.depth_mm,
        width: sample.width,
        height: sample.height,
    };
    vsd(&depths, &sample.k, &config).unwrap_or_else(|| panic!("images of one size"))
}

fn bench(c: &mut Criterion) {
    let dir = sample_dir();
    let sample = match load(&dir) {
        Ok(s) => s,
        Err(e) => {
            eprintln!(
                "vsd_pair: skipped, the LM-O sample is not usable at {}: {e} (set BOP_LMO_SAMPLE)",
                dir.display()
            );
            return;
        }
    };
    let taus = vsd_taus();
    let (w, h) = (sample.width, sample.height);
    let (mut est, mut gt) = (DepthMap::new(w, h), DepthMap::new(w, h));
    let camera = Pinhole::from_matrix(&sample.k);
    let Some(single) = sample.pairs.iter().find(|p| p.obj_id == SINGLE_OBJECT) else {
        eprintln!("vsd_pair: skipped, no estimate of object {SINGLE_OBJECT}");
        return;
    };

    let mut group = c.benchmark_group("vsd_640x480");
    group.bench_function("render_depth_obj8", |b| {
        b.iter(|| {
            render_depth(
                &single.mesh,
                &single.est.0,
                &single.est.1,
                &camera,
                &mut est,
            )
        })
    });
    group.bench_function("render2_vsd_obj8", |b| {
        b.iter(|| render_and_score(&sample, single, &taus, &mut est, &mut gt))
    });
    // The VSD arithmetic alone, on the renders of the last iteration.
    render_and_score(&sample, single, &taus, &mut est, &mut gt);
    let config = VsdConfig {
        delta_mm: vsd_delta_mm("lmo"),
        taus: &taus,
        misalignment: Misalignment::RelativeToDiameter(single.diameter_mm),
        visibility: Visibility::Bop19,
    };
    group.bench_function("vsd_only_obj8", |b| {
        b.iter(|| {
            let depths = VsdDepths {
                estimate: est.depth(),
                ground_truth: gt.depth(),
                test: &sample.depth_mm,
                width: w,
                height: h,
            };
            vsd(&depths, &sample.k, &config)
        })
    });
    group.bench_function("render2_vsd_all_8_pairs_of_image_3", |b| {
        b.iter(|| {
            for pair in &sample.pairs {
                render_and_score(&sample, pair, &taus, &mut est, &mut gt);
            }
        })
    });
    group.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
