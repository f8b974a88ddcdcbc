//! The BOP layout: a tiny dataset read back with `bop_data`'s readers agrees with its pixels,
//! shows the YCB layout's views, and is the same file for file for the same seed.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use bop_data::{
    BopDataset, BopScene, gt_info, read_camera, read_mask, read_models_info, read_ply,
    read_scene_camera, read_scene_gt, read_scene_gt_info, read_targets,
};
use ycb_synth::{BopSummary, ObjectsPerFrame, SynthConfig, generate, generate_bop};

const WIDTH: usize = 64;
const HEIGHT: usize = 48;
const MIN_PIXELS: usize = 6;

/// 8 frames in 4 videos of 2: 2 training scenes and 2 test scenes.
fn tiny_config(dir: &Path, seed: u64) -> SynthConfig {
    let mut cfg = SynthConfig::small(dir).with_resolution(WIDTH, HEIGHT);
    cfg.frames = 8;
    cfg.frames_per_video = 2;
    cfg.val_fraction = 0.5;
    cfg.syn_frames = 0;
    cfg.seed = seed;
    cfg.objects_per_frame = ObjectsPerFrame::new(2, 4).unwrap_or_else(|e| panic!("{e}"));
    cfg.min_pixels = MIN_PIXELS;
    cfg
}

/// One dataset shared by the tests that only read it.
fn dataset() -> &'static (tempfile::TempDir, BopSummary) {
    static DATASET: OnceLock<(tempfile::TempDir, BopSummary)> = OnceLock::new();
    DATASET.get_or_init(|| {
        let dir = tempfile::tempdir().unwrap_or_else(|e| panic!("tempdir: {e}"));
        let mut calls = Vec::new();
        let summary = generate_bop(&tiny_config(dir.path(), 11), &mut |done, total| {
            calls.push((done, total))
        })
        .unwrap_or_else(|e| panic!("generate_bop: {e}"));
        assert_eq!(calls.last(), Some(&(8, 8)), "progress ends at the total");
        (dir, summary)
    })
}

fn open() -> BopDataset {
    BopDataset::open(dataset().0.path()).unwrap_or_else(|e| panic!("open: {e}"))
}

/// Every scene of both splits, with its split.
fn scenes() -> Vec<(&'static str, u32, BopScene)> {
    let data = open();
    let mut out = Vec::new();
    for split in ["train_pbr", "test"] {
        for id in data
            .scene_ids(split)
            .unwrap_or_else(|e| panic!("{split}: {e}"))
        {
            out.push((split, id, data.scene(split, id)));
        }
    }
    out
}

fn mask(path: &Path) -> Vec<bool> {
    let (w, h, m) = read_mask(path).unwrap_or_else(|e| panic!("{e}"));
    assert_eq!((w, h), (WIDTH as u32, HEIGHT as u32), "{}", path.display());
    m
}

fn depth(scene: &BopScene, im_id: u32) -> Vec<u16> {
    let (w, h, d) =
        frames::files::read_depth_png(&scene.depth_path(im_id)).unwrap_or_else(|e| panic!("{e}"));
    assert_eq!((w, h), (WIDTH as u32, HEIGHT as u32));
    d
}

#[test]
fn the_layout_holds_the_scenes_models_and_camera_the_summary_names() {
    let summary = &dataset().1;
    assert_eq!(
        (
            summary.train_scenes,
            summary.train_images,
            summary.test_scenes,
            summary.test_images,
            summary.objects
        ),
        (2, 4, 2, 4, 21)
    );
    let split_ids: Vec<(&str, u32)> = scenes().iter().map(|(s, id, _)| (*s, *id)).collect();
    assert_eq!(
        split_ids,
        [("train_pbr", 0), ("train_pbr", 1), ("test", 2), ("test", 3)]
    );
    let data = open();
    let camera = read_camera(&data.camera_path()).unwrap_or_else(|e| panic!("{e}"));
    let k = ycb_data::ycb_first_camera(WIDTH, HEIGHT);
    assert_eq!((camera.width, camera.height), (64, 48));
    assert_eq!(camera.fx_fy_cx_cy, [k.fx, k.fy, k.cx, k.cy]);
    assert_eq!(camera.depth_scale, 0.1);

    for folder in [data.models_dir(), data.models_eval_dir()] {
        let info =
            read_models_info(&folder.join("models_info.json")).unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(
            info.keys().copied().collect::<Vec<_>>(),
            (1..=21).collect::<Vec<_>>()
        );
        for (&obj_id, model) in &info {
            let mesh = read_ply(&folder.join(bop_data::model_file_name(obj_id)))
                .unwrap_or_else(|e| panic!("{e}"));
            let class = frames::ClassId(obj_id as u8);
            let synth = ycb_synth::object_mesh(class)
                .unwrap_or_else(|| panic!("{} ({})", class.0, ycb_data::class_name(class)));
            assert_eq!(mesh.faces, synth.triangles);
            assert_eq!(mesh.vertices_mm.len(), synth.positions.len());
            // Millimetres, and the info describes the vertices as read.
            let max_abs = mesh
                .vertices_mm
                .iter()
                .flatten()
                .fold(0.0f64, |m, x| m.max(x.abs()));
            let half_extent = ycb_data::class_extents_m(class)
                .unwrap_or_default()
                .map(|e| e * 500.0);
            assert!((max_abs - half_extent.iter().fold(0.0, |m: f64, x| m.max(*x))).abs() < 1.0);
            for axis in 0..3 {
                let lo = mesh
                    .vertices_mm
                    .iter()
                    .map(|v| v[axis])
                    .fold(f64::INFINITY, f64::min);
                assert_eq!(model.min_mm[axis], lo, "object {obj_id}");
            }
            let symmetric =
                !model.symmetries_discrete.is_empty() || !model.symmetries_continuous.is_empty();
            assert_eq!(symmetric, ycb_data::is_symmetric(class), "object {obj_id}");
        }
    }
}

#[test]
fn every_gt_info_entry_is_gt_info_of_the_masks_and_depth_read_back() {
    let mut instances = 0;
    for (split, id, scene) in scenes() {
        let gt = read_scene_gt(&scene.scene_gt_path()).unwrap_or_else(|e| panic!("{e}"));
        let info =
            read_scene_gt_info(&scene.scene_gt_info_path()).unwrap_or_else(|e| panic!("{e}"));
        let cameras =
            read_scene_camera(&scene.scene_camera_path()).unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(
            gt.keys().copied().collect::<Vec<_>>(),
            [0, 1],
            "{split}/{id}"
        );
        assert_eq!(
            info.keys().collect::<Vec<_>>(),
            gt.keys().collect::<Vec<_>>()
        );
        assert_eq!(
            cameras.keys().collect::<Vec<_>>(),
            gt.keys().collect::<Vec<_>>()
        );
        for (&im_id, poses) in &gt {
            assert!(scene.rgb_path(im_id).is_file());
            assert_eq!(cameras[&im_id].depth_scale, 0.1);
            let depth = depth(&scene, im_id);
            assert_eq!(info[&im_id].len(), poses.len());
            assert!((2..=4).contains(&poses.len()));
            for (k, expected) in info[&im_id].iter().enumerate() {
                let full = mask(&scene.mask_path(im_id, k));
                let visible = mask(&scene.mask_visib_path(im_id, k));
                assert!(
                    visible.iter().zip(&full).all(|(&v, &f)| !v || f),
                    "{split}/{id} image {im_id} instance {k}: mask_visib is not inside mask"
                );
                let got = gt_info(&full, &visible, &depth, WIDTH as u32, HEIGHT as u32);
                assert_eq!(got, *expected, "{split}/{id} image {im_id} instance {k}");
                assert!(expected.px_count_visib >= MIN_PIXELS as u64);
                // Every silhouette pixel shows the object or what hides it: all have depth.
                assert_eq!(expected.px_count_valid, expected.px_count_all);
                instances += 1;
            }
        }
    }
    assert_eq!(instances, dataset().1.instances);
}

#[test]
fn poses_project_the_model_centre_near_the_visible_centroid() {
    let mut checked = 0;
    for (_, _, scene) in scenes() {
        let gt = read_scene_gt(&scene.scene_gt_path()).unwrap_or_else(|e| panic!("{e}"));
        let info =
            read_scene_gt_info(&scene.scene_gt_info_path()).unwrap_or_else(|e| panic!("{e}"));
        let cameras =
            read_scene_camera(&scene.scene_camera_path()).unwrap_or_else(|e| panic!("{e}"));
        for (&im_id, poses) in &gt {
            for (k, pose) in poses.iter().enumerate() {
                let r = pose.r;
                assert!((r.transpose() * r - nalgebra::Matrix3::identity()).norm() < 1e-9);
                assert!((r.determinant() - 1.0).abs() < 1e-9);
                // Objects stand 0.3 to 3 m from the camera.
                assert!((300.0..3000.0).contains(&pose.t_mm.z), "{}", pose.t_mm.z);
                let gi = &info[&im_id][k];
                if gi.visib_fract < 0.9 {
                    continue;
                }
                let uvw = cameras[&im_id].k * pose.t_mm;
                let (u, v) = (uvw.x / uvw.z, uvw.y / uvw.z);
                let visible = mask(&scene.mask_visib_path(im_id, k));
                let (mut su, mut sv, mut n) = (0.0, 0.0, 0.0);
                for (i, _) in visible.iter().enumerate().filter(|&(_, &m)| m) {
                    su += (i % WIDTH) as f64;
                    sv += (i / WIDTH) as f64;
                    n += 1.0;
                }
                let size = gi.bbox_visib[2].max(gi.bbox_visib[3]) as f64;
                let off = (su / n - u).hypot(sv / n - v);
                assert!(
                    off <= 0.25 * size + 1.5,
                    "image {im_id} instance {k}: the centre projects {off:.1} px from the \
                     centroid of a {size} px object"
                );
                checked += 1;
            }
        }
    }
    assert!(checked >= 8, "only {checked} well-visible instances");
}

#[test]
fn the_targets_list_the_test_objects_at_least_a_tenth_visible() {
    let data = open();
    let targets = read_targets(&data.targets_bop19_path()).unwrap_or_else(|e| panic!("{e}"));
    let mut expected = Vec::new();
    for (split, id, scene) in scenes() {
        if split != "test" {
            continue;
        }
        let gt = read_scene_gt(&scene.scene_gt_path()).unwrap_or_else(|e| panic!("{e}"));
        let info =
            read_scene_gt_info(&scene.scene_gt_info_path()).unwrap_or_else(|e| panic!("{e}"));
        for (&im_id, poses) in &gt {
            for (pose, gi) in poses.iter().zip(&info[&im_id]) {
                if gi.visib_fract >= 0.1 {
                    expected.push((id, im_id, pose.obj_id, 1));
                }
            }
        }
    }
    let got: Vec<(u32, u32, u32, u32)> = targets
        .iter()
        .map(|t| (t.scene_id, t.im_id, t.obj_id, t.inst_count))
        .collect();
    assert_eq!(got, expected);
    assert_eq!(targets.len(), dataset().1.targets);
    assert!(!targets.is_empty());
}

/// Every file under `root`, by its path relative to `root`.
fn files(root: &Path) -> BTreeMap<PathBuf, Vec<u8>> {
    fn walk(root: &Path, dir: &Path, out: &mut BTreeMap<PathBuf, Vec<u8>>) {
        for entry in std::fs::read_dir(dir).unwrap_or_else(|e| panic!("{e}")) {
            let path = entry.unwrap_or_else(|e| panic!("{e}")).path();
            if path.is_dir() {
                walk(root, &path, out);
            } else {
                let bytes = std::fs::read(&path).unwrap_or_else(|e| panic!("{e}"));
                let relative = path.strip_prefix(root).unwrap_or(&path).to_path_buf();
                out.insert(relative, bytes);
            }
        }
    }
    let mut out = BTreeMap::new();
    walk(root, root, &mut out);
    out
}

#[test]
fn the_same_seed_writes_the_same_files_and_the_ycb_layout_shows_the_same_views() {
    let first = files(dataset().0.path());
    let dir = tempfile::tempdir().unwrap_or_else(|e| panic!("{e}"));
    let cfg = tiny_config(dir.path(), 11);
    generate_bop(&cfg, &mut |_, _| {}).unwrap_or_else(|e| panic!("{e}"));
    let second = files(dir.path());
    assert_eq!(
        first.keys().collect::<Vec<_>>(),
        second.keys().collect::<Vec<_>>()
    );
    for (path, bytes) in &first {
        assert!(second[path] == *bytes, "{} differs", path.display());
    }
    // 4 scenes × 2 images × (rgb, depth, 2–4 × 2 masks) + 3 JSONs per scene, 21 × 2 models, …
    assert!(first.len() > 4 * (3 + 2 * 6) + 42, "{} files", first.len());

    // The YCB layout of the same configuration, written over the BOP one (the marker lets synth
    // replace its own dataset, and nothing of the BOP layout is left), shows the same frames.
    generate(&cfg, &mut |_, _| {}).unwrap_or_else(|e| panic!("{e}"));
    let ycb = files(dir.path());
    assert!(
        !ycb.keys()
            .any(|p| p.starts_with("train_pbr") || p.starts_with("test"))
    );
    for (video, split) in [(0, "train_pbr"), (3, "test")] {
        for frame in 1..=2 {
            let color = format!("data/{video:04}/{frame:06}-color.png");
            let depth = format!("data/{video:04}/{frame:06}-depth.png");
            let rgb = format!("{split}/{video:06}/rgb/{:06}.png", frame - 1);
            let bop_depth = format!("{split}/{video:06}/depth/{:06}.png", frame - 1);
            assert!(
                ycb[Path::new(&color)] == first[Path::new(&rgb)],
                "{rgb} vs {color}"
            );
            assert!(
                ycb[Path::new(&depth)] == first[Path::new(&bop_depth)],
                "{bop_depth}"
            );
        }
    }
}

#[test]
fn a_folder_synth_did_not_write_is_refused() {
    let dir = tempfile::tempdir().unwrap_or_else(|e| panic!("{e}"));
    std::fs::write(dir.path().join("notes.txt"), "mine").unwrap_or_else(|e| panic!("{e}"));
    let err = generate_bop(&tiny_config(dir.path(), 1), &mut |_, _| {})
        .expect_err("a foreign folder is refused")
        .to_string();
    assert!(err.contains("notes.txt"), "{err}");
    assert_eq!(files(dir.path()).len(), 1, "nothing is written");
}
