//! The real LM-O sample (BOP19 test scene 2): every reader on the files bop_toolkit reads.
//!
//! The expected numbers are copied from the files, or come from Python on them where noted:
//! ```python
//! import struct, numpy as np, png
//! f = open("models_eval/obj_000001.ply", "rb").read(); i = f.index(b"end_header\n") + 11
//! struct.unpack("<fff", f[i:i + 12])            # the first vertex, as load_ply reads it
//! a = np.array([list(r) for r in png.Reader(filename="test/000002/depth/000003.png").read()[2]], np.uint16)
//! d = a.astype(np.float32); d *= 0.1            # load_depth, then eval_calc_errors' scaling
//! e = (a.astype(np.float64) * 0.1).astype(np.float32)
//! (d != e).sum(), d[1, 10]                      # 62381, 102.20000457763672
//! ```

use std::collections::BTreeSet;

use bop_data::{
    BopDataset, check_results_against, read_camera, read_depth_mm, read_mask, read_models_info,
    read_ply, read_results_csv, read_scene_camera, read_scene_gt, read_scene_gt_info, read_targets,
};

use crate::common::sample_dir;

const LMO_OBJECTS: [u32; 8] = [1, 5, 6, 8, 9, 10, 11, 12];

#[test]
fn scene_gt_of_image_3_holds_the_eight_objects_with_the_files_poses() {
    let Some(dir) = sample_dir("scene_gt") else {
        return;
    };
    let scene = BopDataset::open(&dir).unwrap().scene("test", 2);
    let gt = read_scene_gt(&scene.scene_gt_path()).unwrap();
    assert_eq!(gt.len(), 200);
    let im3 = &gt[&3];
    let ids: Vec<u32> = im3.iter().map(|p| p.obj_id).collect();
    assert_eq!(ids, LMO_OBJECTS);
    // "cam_R_m2c": [0.87547542, 0.47867615, -0.06858282, 0.3746311, …], row-major.
    let first = &im3[0];
    assert_eq!(first.r[(0, 0)], 0.87547542);
    assert_eq!(first.r[(0, 1)], 0.47867615);
    assert_eq!(first.r[(0, 2)], -0.06858282);
    assert_eq!(first.r[(1, 0)], 0.3746311);
    assert_eq!(first.r[(2, 2)], -0.84552592);
    assert_eq!(
        first.t_mm.as_slice(),
        [161.68945982, -113.74032768, 1112.83112737]
    );
    // Object 6: "cam_t_m2c": [115.27539864, -313.64749189, 1219.611809].
    assert_eq!(
        im3[2].t_mm.as_slice(),
        [115.27539864, -313.64749189, 1219.611809]
    );
}

#[test]
fn scene_camera_and_gt_info_give_the_files_values() {
    let Some(dir) = sample_dir("scene_camera") else {
        return;
    };
    let data = BopDataset::open(&dir).unwrap();
    let sensor = read_camera(&data.camera_path()).unwrap();
    assert_eq!((sensor.width, sensor.height), (640, 480));
    assert_eq!(
        sensor.fx_fy_cx_cy,
        [572.4114, 573.57043, 325.2611, 242.04899]
    );
    assert_eq!(sensor.depth_scale, 1.0);
    let scene = data.scene("test", 2);
    let cameras = read_scene_camera(&scene.scene_camera_path()).unwrap();
    assert_eq!(cameras.len(), 200);
    let cam = &cameras[&3];
    assert_eq!(cam.k[(0, 0)], 572.4114);
    assert_eq!(cam.k[(0, 2)], 325.2611);
    assert_eq!(cam.k[(1, 1)], 573.57043);
    assert_eq!(cam.k[(1, 2)], 242.04899);
    assert_eq!(cam.k[(2, 2)], 1.0);
    assert_eq!(cam.k[(1, 0)], 0.0);
    assert_eq!(cam.depth_scale, 1.0);

    let info = read_scene_gt_info(&scene.scene_gt_info_path()).unwrap();
    assert_eq!(info.len(), 200);
    let first = &info[&3][0];
    assert_eq!(first.bbox_obj, [388, 164, 34, 45]);
    assert_eq!(first.bbox_visib, [401, 164, 20, 33]);
    assert_eq!(
        (
            first.px_count_all,
            first.px_count_valid,
            first.px_count_visib
        ),
        (1127, 1105, 225)
    );
    assert_eq!(first.visib_fract, 0.19964507542147295);
    assert_eq!(info[&3][1].visib_fract, 0.9618937644341802);
    let gt = read_scene_gt(&scene.scene_gt_path()).unwrap();
    for (im_id, poses) in &gt {
        assert_eq!(info[im_id].len(), poses.len(), "image {im_id}");
    }
}

#[test]
fn models_info_gives_diameters_and_the_discrete_symmetries_of_objects_10_and_11() {
    let Some(dir) = sample_dir("models_info") else {
        return;
    };
    let data = BopDataset::open(&dir).unwrap();
    let info = read_models_info(&data.models_eval_info_path()).unwrap();
    assert_eq!(info.keys().copied().collect::<Vec<_>>(), LMO_OBJECTS);
    assert_eq!(info[&1].diameter_mm, 102.099);
    assert_eq!(info[&1].min_mm, [-37.9343, -38.7996, -45.8845]);
    assert_eq!(info[&1].size_mm, [75.8686, 77.5992, 91.769]);
    assert_eq!(info[&12].diameter_mm, 145.543);
    for (id, model) in &info {
        let expected = usize::from(*id == 10 || *id == 11);
        assert_eq!(model.symmetries_discrete.len(), expected, "object {id}");
        assert!(model.symmetries_continuous.is_empty(), "object {id}");
    }
    // Object 10: [-0.999964, -0.00333777, -0.0077452, 0.232611, 0.00321462, …, 0, 0, 0, 1].
    let sym = &info[&10].symmetries_discrete[0];
    assert_eq!(sym[(0, 0)], -0.999964);
    assert_eq!(sym[(0, 1)], -0.00333777);
    assert_eq!(sym[(0, 3)], 0.232611);
    assert_eq!(sym[(1, 0)], 0.00321462);
    assert_eq!(sym[(2, 3)], -0.0792063);
    assert_eq!(sym[(3, 3)], 1.0);
    assert_eq!(info[&11].symmetries_discrete[0][(1, 3)], -0.197966);
    // The full models' file agrees.
    let full = read_models_info(&data.models_dir().join("models_info.json")).unwrap();
    assert_eq!(full, info);
}

#[test]
fn every_model_reads_in_both_encodings_with_load_plys_values() {
    let Some(dir) = sample_dir("models") else {
        return;
    };
    let data = BopDataset::open(&dir).unwrap();
    for obj_id in LMO_OBJECTS {
        let eval = read_ply(&data.model_eval_path(obj_id)).unwrap();
        let full = read_ply(&data.model_path(obj_id)).unwrap();
        assert!(eval.vertices_mm.len() > 1000, "object {obj_id}");
        assert!(
            !eval.faces.is_empty() && !full.faces.is_empty(),
            "object {obj_id}"
        );
    }
    // Binary little-endian, `float` x y z: the f32 widened (struct.unpack gives these).
    let eval = read_ply(&data.model_eval_path(1)).unwrap();
    assert_eq!(eval.vertices_mm.len(), 2825);
    assert_eq!(eval.faces.len(), 5646);
    assert_eq!(
        eval.vertices_mm[0],
        [8.359546661376953, -38.31044387817383, -17.868562698364258]
    );
    assert_eq!(
        eval.vertices_mm[2824],
        [-2.797858953475952, 38.55565643310547, -7.354274749755859]
    );
    assert_eq!(eval.faces[0], [1, 0, 6]);
    // ASCII with normals and colours: the text parsed to f64, as Python's float() does.
    let full = read_ply(&data.model_path(1)).unwrap();
    assert_eq!(full.vertices_mm.len(), 5841);
    assert_eq!(full.faces.len(), 11678);
    assert_eq!(full.vertices_mm[0], [-23.0565, 17.4191, -6.756]);
    assert_eq!(full.vertices_mm[3], [23.7724, -25.6159, -1.7245]);
}

#[test]
fn the_bop19_targets_are_1445_instances_in_200_images() {
    let Some(dir) = sample_dir("targets") else {
        return;
    };
    let data = BopDataset::open(&dir).unwrap();
    let targets = read_targets(&data.targets_bop19_path()).unwrap();
    let instances: u32 = targets.iter().map(|t| t.inst_count).sum();
    let images: BTreeSet<(u32, u32)> = targets.iter().map(|t| (t.scene_id, t.im_id)).collect();
    assert_eq!(instances, 1445);
    assert_eq!(images.len(), 200);
    assert_eq!(
        (
            targets[0].scene_id,
            targets[0].im_id,
            targets[0].obj_id,
            targets[0].inst_count
        ),
        (2, 3, 1, 1)
    );
    let gt = read_scene_gt(&data.scene("test", 2).scene_gt_path()).unwrap();
    let gt_images: BTreeSet<(u32, u32)> = gt.keys().map(|&im| (2, im)).collect();
    assert_eq!(images, gt_images);
}

#[test]
fn the_three_golden_result_files_parse_and_fit_the_dataset() {
    let Some(dir) = sample_dir("results") else {
        return;
    };
    let golden = dir.join("golden");
    let objects: BTreeSet<u32> = LMO_OBJECTS.into_iter().collect();
    let gt = read_scene_gt(&dir.join("test/000002/scene_gt.json")).unwrap();
    let images: BTreeSet<(u32, u32)> = gt.keys().map(|&im| (2, im)).collect();
    for (name, rows_expected) in [
        (
            "cnos-fastsammegapose_lmo-test_16ab01bd-f020-4194-9750-d42fc7f875d2.csv",
            1645,
        ),
        ("gtim3_lmo-test.csv", 8),
        ("pertim3_lmo-test.csv", 8),
    ] {
        let path = golden.join(name);
        let rows = read_results_csv(&path).unwrap();
        assert_eq!(rows.len(), rows_expected, "{name}");
        check_results_against(&path, &rows, &objects, &images).unwrap();
    }
    // The megapose file's first row, as written (`R` row-major, `t` in mm).
    let rows = read_results_csv(
        &golden.join("cnos-fastsammegapose_lmo-test_16ab01bd-f020-4194-9750-d42fc7f875d2.csv"),
    )
    .unwrap();
    let row = &rows[0];
    assert_eq!(
        (row.scene_id, row.im_id, row.obj_id, row.line),
        (2, 96, 6, 2)
    );
    assert_eq!(row.score, 0.9998466968536377);
    assert_eq!(row.r[(0, 1)], -0.6788662075996399);
    assert_eq!(row.r[(1, 0)], -0.32196521759033203);
    assert_eq!(
        row.t_mm.as_slice(),
        [340.72003173828125, 89.8849105834961, 1295.476318359375]
    );
    assert_eq!(row.time_s, 37.42189549255371);
    // The ground-truth file repeats scene_gt.json's poses.
    let gt_rows = read_results_csv(&golden.join("gtim3_lmo-test.csv")).unwrap();
    for (row, pose) in gt_rows.iter().zip(&gt[&3]) {
        assert_eq!(
            (row.obj_id, row.r, row.t_mm),
            (pose.obj_id, pose.r, pose.t_mm)
        );
    }
}

#[test]
fn depth_of_image_3_is_scaled_in_f32_as_numpy_does() {
    let Some(dir) = sample_dir("depth") else {
        return;
    };
    let scene = BopDataset::open(&dir).unwrap().scene("test", 2);
    let depth = read_depth_mm(&scene.depth_path(3), 1.0).unwrap();
    assert_eq!((depth.width, depth.height), (640, 480));
    assert_eq!(depth.at(320, 240), Some(1004.0));
    assert_eq!(depth.mm.iter().filter(|&&d| d > 0.0).count(), 291_323);
    // With depth_scale 0.1 (YCB-V, T-LESS), f32(d)·f32(0.1) in f32, not f64 rounded once.
    let scaled = read_depth_mm(&scene.depth_path(3), 0.1).unwrap();
    assert_eq!(f64::from(scaled.at(10, 1).unwrap()), 102.20000457763672);
    assert_eq!(scaled.at(10, 1).unwrap().to_bits(), 0x42cc6667);
    let via_f64 = depth
        .mm
        .iter()
        .zip(&scaled.mm)
        .filter(|&(&d, &s)| (f64::from(d) * 0.1) as f32 != s)
        .count();
    assert_eq!(via_f64, 62_381);
}

#[test]
fn masks_of_image_3_agree_with_the_visible_pixel_counts() {
    let Some(dir) = sample_dir("masks") else {
        return;
    };
    let scene = BopDataset::open(&dir).unwrap().scene("test", 2);
    let info = read_scene_gt_info(&scene.scene_gt_info_path()).unwrap();
    // Counted with pypng: the sample's masks were recomputed by bop_toolkit's calc_gt_masks.py.
    let counted = [226, 4165, 1636, 5109, 1940, 1720, 1364, 3245];
    for (k, (gt, expected)) in info[&3].iter().zip(counted).enumerate() {
        let (w, h, mask) = read_mask(&scene.mask_visib_path(3, k)).unwrap();
        assert_eq!((w, h), (640, 480));
        let on = mask.iter().filter(|&&m| m).count() as u64;
        assert_eq!(on, expected, "mask {k}");
        assert!(
            on.abs_diff(gt.px_count_visib) <= 5,
            "mask {k}: {on} against {}",
            gt.px_count_visib
        );
        let (_, _, full) = read_mask(&scene.mask_path(3, k)).unwrap();
        assert!(full.iter().filter(|&&m| m).count() as u64 >= on);
    }
}

#[test]
fn the_dataset_lists_its_scenes() {
    let Some(dir) = sample_dir("scenes") else {
        return;
    };
    let data = BopDataset::open(&dir).unwrap();
    assert_eq!(data.scene_ids("test").unwrap(), [2]);
    assert!(
        data.model_eval_path(1)
            .ends_with("models_eval/obj_000001.ply")
    );
}
