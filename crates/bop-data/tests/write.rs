//! The writers: every file read back by its reader gives the values written, the JSON layout is
//! bop_toolkit's, and `gt_info` agrees with a hand count and with the LM-O sample's masks.

use std::collections::BTreeMap;
use std::path::Path;

use bop_data::{
    BopDataset, ContinuousSymmetry, DatasetCamera, GtInfo, GtPose, ModelInfo, PlyMesh, SceneCamera,
    Target, gt_info, read_camera, read_depth_mm, read_mask, read_models_info, read_ply,
    read_scene_gt, read_scene_gt_info, read_targets, write_camera, write_depth, write_mask,
    write_models_info, write_ply, write_scene_camera, write_scene_gt, write_scene_gt_info,
    write_targets,
};
use nalgebra::{Matrix3, Matrix4, Vector3};

use crate::common::{message_naming, sample_dir};

fn scratch() -> tempfile::TempDir {
    tempfile::tempdir().expect("a scratch folder")
}

/// Numbers that need all 17 digits, tiny and huge ones, negative zero and whole numbers.
const AWKWARD: [f64; 9] = [
    0.1 + 0.2,
    -1.0 / 3.0,
    1e-300,
    -2.5e-7,
    1.7976931348623157e308,
    -0.0,
    1.0,
    572.4114,
    123_456_789.0,
];

#[test]
fn scene_gt_reads_back_with_every_number_and_the_instance_order() {
    let dir = scratch();
    let path = dir.path().join("scene_gt.json");
    let r = Matrix3::from_row_slice(&[
        AWKWARD[0], AWKWARD[1], AWKWARD[2], AWKWARD[3], AWKWARD[4], AWKWARD[5], AWKWARD[6],
        AWKWARD[7], AWKWARD[8],
    ]);
    let gt = BTreeMap::from([
        (
            0,
            vec![
                GtPose {
                    obj_id: 21,
                    r,
                    t_mm: Vector3::new(161.68945982, -113.74032768, 1112.83112737),
                },
                GtPose {
                    obj_id: 3,
                    r: Matrix3::identity(),
                    t_mm: Vector3::new(0.0, -0.0, 1e-9),
                },
            ],
        ),
        (7, Vec::new()),
        (
            1000,
            vec![GtPose {
                obj_id: 1,
                r: r.transpose(),
                t_mm: Vector3::new(1.0, 2.0, 3.0),
            }],
        ),
    ]);
    write_scene_gt(&path, &gt).unwrap();
    let back = read_scene_gt(&path).unwrap();
    assert_eq!(back, gt);
    // Bit for bit, negative zero included.
    assert_eq!(back[&0][1].t_mm[1].to_bits(), (-0.0f64).to_bits());
    // The file is bop_toolkit's layout: one line per image, ids in numeric order.
    let text = std::fs::read_to_string(&path).unwrap();
    let lines: Vec<&str> = text.lines().collect();
    assert_eq!(lines.len(), 5, "{text}");
    assert_eq!(lines[0], "{");
    assert!(lines[1].starts_with(r#"  "0": [{"cam_R_m2c": [0.30000000000000004, "#));
    assert_eq!(lines[2], r#"  "7": [],"#);
    assert!(lines[3].starts_with(r#"  "1000": [{"#) && !lines[3].ends_with(','));
    assert_eq!(lines[4], "}");
}

#[test]
fn scene_camera_and_gt_info_read_back() {
    let dir = scratch();
    let cam_path = dir.path().join("scene_camera.json");
    let k = Matrix3::new(
        286.2057, 0.0, 162.38055, 0.0, 286.785215, 120.774495, 0.0, 0.0, 1.0,
    );
    let cameras = BTreeMap::from([
        (
            0,
            SceneCamera {
                k,
                depth_scale: 0.1,
            },
        ),
        (
            5,
            SceneCamera {
                k: k * AWKWARD[0],
                depth_scale: 1.0,
            },
        ),
    ]);
    write_scene_camera(&cam_path, &cameras).unwrap();
    assert_eq!(bop_data::read_scene_camera(&cam_path).unwrap(), cameras);

    let info_path = dir.path().join("scene_gt_info.json");
    let info = BTreeMap::from([
        (
            0,
            vec![
                GtInfo {
                    bbox_obj: [388, 164, 34, 45],
                    bbox_visib: [401, 164, 20, 33],
                    px_count_all: 1127,
                    px_count_valid: 1105,
                    px_count_visib: 225,
                    visib_fract: 225.0 / 1127.0,
                },
                GtInfo {
                    bbox_obj: [-1; 4],
                    bbox_visib: [-1; 4],
                    px_count_all: 0,
                    px_count_valid: 0,
                    px_count_visib: 0,
                    visib_fract: 0.0,
                },
            ],
        ),
        (3, Vec::new()),
    ]);
    write_scene_gt_info(&info_path, &info).unwrap();
    assert_eq!(read_scene_gt_info(&info_path).unwrap(), info);
}

#[test]
fn camera_models_info_and_targets_read_back() {
    let dir = scratch();
    let camera = DatasetCamera {
        width: 160,
        height: 128,
        fx_fy_cx_cy: [286.2057, 305.904229, 81.065275, 64.5],
        depth_scale: 0.1,
    };
    let path = dir.path().join("camera.json");
    write_camera(&path, &camera).unwrap();
    assert_eq!(read_camera(&path).unwrap(), camera);

    let mut half_turn = Matrix4::identity();
    half_turn[(0, 0)] = -1.0;
    half_turn[(2, 2)] = -1.0;
    half_turn[(1, 3)] = AWKWARD[1];
    let info = BTreeMap::from([
        (
            1,
            ModelInfo {
                diameter_mm: 102.099,
                min_mm: [-37.9343, -38.7996, -45.8845],
                size_mm: [75.8686, 77.5992, 91.769],
                symmetries_discrete: Vec::new(),
                symmetries_continuous: Vec::new(),
            },
        ),
        (
            13,
            ModelInfo {
                diameter_mm: AWKWARD[0],
                min_mm: [AWKWARD[1]; 3],
                size_mm: [AWKWARD[2], AWKWARD[3], AWKWARD[4]],
                symmetries_discrete: Vec::new(),
                symmetries_continuous: vec![ContinuousSymmetry {
                    axis: [0.0, 0.0, 1.0],
                    offset_mm: [0.0, AWKWARD[3], -0.0],
                }],
            },
        ),
        (
            16,
            ModelInfo {
                diameter_mm: 1.0,
                min_mm: [0.0; 3],
                size_mm: [1.0; 3],
                symmetries_discrete: vec![half_turn, half_turn.transpose()],
                symmetries_continuous: Vec::new(),
            },
        ),
    ]);
    let path = dir.path().join("models_info.json");
    write_models_info(&path, &info).unwrap();
    assert_eq!(read_models_info(&path).unwrap(), info);
    // The symmetry keys appear only where there are symmetries.
    let text = std::fs::read_to_string(&path).unwrap();
    let line = |id: &str| {
        text.lines()
            .find(|l| l.starts_with(&format!("  \"{id}\"")))
            .unwrap()
            .to_string()
    };
    assert!(!line("1").contains("symmetries"));
    assert!(line("13").contains("symmetries_continuous") && !line("13").contains("discrete"));
    assert!(line("16").contains("symmetries_discrete") && !line("16").contains("continuous"));

    let targets = [
        Target {
            scene_id: 2,
            im_id: 3,
            obj_id: 1,
            inst_count: 1,
        },
        Target {
            scene_id: 0,
            im_id: 0,
            obj_id: 21,
            inst_count: 4,
        },
    ];
    let path = dir.path().join("test_targets_bop19.json");
    write_targets(&path, &targets).unwrap();
    assert_eq!(read_targets(&path).unwrap(), targets);
    assert_eq!(
        std::fs::read_to_string(&path).unwrap(),
        "[\n  {\"im_id\": 3, \"inst_count\": 1, \"obj_id\": 1, \"scene_id\": 2},\n  \
         {\"im_id\": 0, \"inst_count\": 4, \"obj_id\": 21, \"scene_id\": 0}\n]"
    );
    write_targets(&path, &[]).unwrap();
    assert!(read_targets(&path).unwrap().is_empty());
}

#[test]
fn a_number_json_cannot_hold_is_refused_naming_the_file_and_key() {
    let dir = scratch();
    let path = dir.path().join("scene_gt.json");
    let gt = BTreeMap::from([(
        4,
        vec![GtPose {
            obj_id: 1,
            r: Matrix3::identity(),
            t_mm: Vector3::new(0.0, f64::NAN, 1.0),
        }],
    )]);
    let message = message_naming(write_scene_gt(&path, &gt), &path);
    assert!(
        message.contains("image 4") && message.contains("cam_t_m2c"),
        "{message}"
    );
    assert!(!path.exists(), "nothing is written");
}

#[test]
fn a_ply_mesh_reads_back_its_f32_vertices_and_faces() {
    let dir = scratch();
    let path = dir.path().join("obj_000001.ply");
    let mesh = PlyMesh {
        vertices_mm: vec![
            [0.0, 0.0, 0.0],
            [36.5, -83.716, 111.561],
            [f64::from(0.1f32), -1e-3f32 as f64, 1e20f32 as f64],
        ],
        faces: vec![[0, 1, 2], [2, 1, 0]],
        colors: Vec::new(),
    };
    // The coordinates that are not f32 values are stored rounded to f32.
    let expected = PlyMesh {
        vertices_mm: mesh
            .vertices_mm
            .iter()
            .map(|v| v.map(|x| f64::from(x as f32)))
            .collect(),
        faces: mesh.faces.clone(),
        colors: Vec::new(),
    };
    write_ply(&path, &mesh).unwrap();
    assert_eq!(read_ply(&path).unwrap(), expected);
    let bytes = std::fs::read(&path).unwrap();
    let header_end = bytes
        .windows(11)
        .position(|w| w == b"end_header\n")
        .unwrap();
    assert_eq!(bytes.len(), header_end + 11 + 3 * 12 + 2 * 13);

    for bad in [
        PlyMesh::default(),
        PlyMesh {
            vertices_mm: vec![[0.0; 3]],
            faces: vec![[0, 0, 1]],
            colors: Vec::new(),
        },
        PlyMesh {
            vertices_mm: vec![[1e300, 0.0, 0.0]],
            faces: Vec::new(),
            colors: Vec::new(),
        },
    ] {
        let path = dir.path().join("bad.ply");
        message_naming(write_ply(&path, &bad), &path);
        assert!(!path.exists());
    }
}

#[test]
fn masks_and_depth_read_back() {
    let dir = scratch();
    let (w, h) = (5u32, 3u32);
    let mask: Vec<bool> = (0..15).map(|i| i % 3 == 0 || i == 7).collect();
    let path = dir.path().join("mask/000000_000001.png");
    write_mask(&path, w, h, &mask).unwrap();
    assert_eq!(read_mask(&path).unwrap(), (w, h, mask.clone()));
    let grey = frames::files::read_label_png(&path).unwrap().2;
    assert!(
        grey.iter()
            .zip(&mask)
            .all(|(&g, &m)| g == if m { 255 } else { 0 })
    );

    let depth: Vec<u16> = (0..15).map(|i| (i * 4681) as u16).collect();
    let path = dir.path().join("depth/000000.png");
    write_depth(&path, w, h, &depth).unwrap();
    assert_eq!(
        frames::files::read_depth_png(&path).unwrap(),
        (w, h, depth.clone())
    );
    let mm = read_depth_mm(&path, 0.1).unwrap();
    assert_eq!(mm.mm[3], 3.0 * 4681.0 * 0.1f32);

    let path = dir.path().join("short.png");
    message_naming(write_mask(&path, w, h, &mask[1..]), &path);
    message_naming(write_depth(&path, w, h, &depth[1..]), &path);
}

/// A 6×4 image (rows top to bottom):
/// ```text
/// full      visible   depth > 0
/// ......    ......    xxxxxx
/// .ffff.    .vv...    xxxxxx
/// .ffff.    .vv...    xx..xx
/// ...f..    ......    xxxxxx
/// ```
#[test]
fn gt_info_of_a_small_mask_matches_the_hand_count() {
    let (w, h) = (6u32, 4u32);
    let grid = |rows: [&str; 4], on: u8| -> Vec<bool> {
        rows.iter()
            .flat_map(|r| r.bytes().map(move |b| b == on))
            .collect()
    };
    let full = grid(["......", ".ffff.", ".ffff.", "...f.."], b'f');
    let visible = grid(["......", ".vv...", ".vv...", "......"], b'v');
    let depth: Vec<u16> = grid(["xxxxxx", "xxxxxx", "xx..xx", "xxxxxx"], b'x')
        .iter()
        .map(|&d| u16::from(d) * 7)
        .collect();
    let info = gt_info(&full, &visible, &depth, w, h);
    assert_eq!(
        info,
        GtInfo {
            // x 1..=4, y 1..=3: spans of 3 and 2, as bop_toolkit's calc_2d_bbox gives them.
            bbox_obj: [1, 1, 3, 2],
            bbox_visib: [1, 1, 1, 1],
            px_count_all: 9,
            // (2, 2) and (3, 2) have no depth.
            px_count_valid: 7,
            px_count_visib: 4,
            visib_fract: 4.0 / 9.0,
        }
    );
    // Nothing visible: both boxes are -1s, as calc_gt_info.py leaves them.
    let none = vec![false; 24];
    let hidden = gt_info(&full, &none, &depth, w, h);
    assert_eq!(
        (hidden.bbox_obj, hidden.bbox_visib, hidden.px_count_all),
        ([-1; 4], [-1; 4], 9)
    );
    assert_eq!(hidden.visib_fract, 0.0);
    let empty = gt_info(&none, &none, &depth, w, h);
    assert_eq!((empty.px_count_all, empty.visib_fract), (0, 0.0));
}

/// The LM-O sample's `scene_gt_info.json` was computed by calc_gt_info.py, its `mask` and
/// `mask_visib` files by bop_toolkit's `calc_masks.py`: `gt_info` on those masks and the depth
/// image gives the file's boxes (so its box convention is bop_toolkit's), silhouette counts and
/// valid counts exactly. The visible counts differ by up to 4 pixels in 1,000 to 5,000: the two
/// scripts ran different versions of the visibility test (bop_toolkit's re-evaluation note of
/// 27-01-2020), so `mask_visib` is not exactly the visible part the info file counts.
#[test]
fn gt_info_agrees_with_the_lmo_sample() {
    let Some(dir) = sample_dir("gt_info_agrees_with_the_lmo_sample") else {
        return;
    };
    let scene = BopDataset::open(&dir).unwrap().scene("test", 2);
    let infos = read_scene_gt_info(&scene.scene_gt_info_path()).unwrap();
    let im_id = 3;
    let (w, h, depth) = frames::files::read_depth_png(&scene.depth_path(im_id)).unwrap();
    let read = |path: &Path| {
        let (mw, mh, m) = read_mask(path).unwrap();
        assert_eq!((mw, mh), (w, h));
        m
    };
    assert_eq!(infos[&im_id].len(), 8);
    for (k, expected) in infos[&im_id].iter().enumerate() {
        let full = read(&scene.mask_path(im_id, k));
        let visible = read(&scene.mask_visib_path(im_id, k));
        let info = gt_info(&full, &visible, &depth, w, h);
        let same = GtInfo {
            px_count_visib: expected.px_count_visib,
            visib_fract: expected.visib_fract,
            ..info.clone()
        };
        assert_eq!(same, *expected, "instance {k}");
        assert!(
            info.px_count_visib.abs_diff(expected.px_count_visib) <= 4,
            "instance {k}: {} visible pixels in mask_visib, {} in the info file",
            info.px_count_visib,
            expected.px_count_visib
        );
    }
}
