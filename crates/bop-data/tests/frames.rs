//! `BopFrames`: the real LM-O sample read as the pipeline's frames, in metres, and bad datasets.

use bop_data::{
    BopDataset, BopFrames, read_depth_mm, read_mask, read_scene_gt, read_scene_gt_info,
};
use frames::{ClassId, FrameId, FrameOptions, FrameSource, SplitName};
use std::path::Path;

use crate::common::sample_dir;

fn image_3() -> FrameId {
    FrameId::Bop {
        split: SplitName::new("test").unwrap(),
        scene: 2,
        image: 3,
    }
}

#[test]
fn the_lmo_frame_agrees_with_the_files_in_metres() {
    let Some(dir) = sample_dir("bop_frames") else {
        return;
    };
    let source = BopFrames::open(&dir).unwrap();
    let objects = source.objects();
    // LM-O's eight objects become classes 1..=8 in id order; eggbox (10) and glue (11) are the
    // symmetric ones of its models_info.json.
    let ids: Vec<u32> = objects.objects().iter().map(|o| o.dataset_id).collect();
    assert_eq!(ids, [1, 5, 6, 8, 9, 10, 11, 12]);
    assert_eq!(objects.num_classes(), 9);
    let symmetric: Vec<u32> = objects
        .symmetric_classes()
        .iter()
        .map(|c| objects.get(ClassId(*c)).unwrap().dataset_id)
        .collect();
    assert_eq!(symmetric, [10, 11]);

    let frame = source
        .frame_with(&image_3(), &FrameOptions::full())
        .unwrap();
    assert_eq!((frame.width, frame.height), (640, 480));
    let scene = BopDataset::open(&dir).unwrap().scene("test", 2);
    let gt = &read_scene_gt(&scene.scene_gt_path()).unwrap()[&3];
    let info = &read_scene_gt_info(&scene.scene_gt_info_path()).unwrap()[&3];
    assert_eq!(frame.meta.num_objects(), gt.len());
    let instance = frame.instance.as_ref().unwrap();
    for (k, g) in gt.iter().enumerate() {
        let class = frame.meta.cls_indexes[k];
        assert_eq!(objects.get(class).unwrap().dataset_id, g.obj_id);
        // Millimetres became metres, once.
        let t = frame.meta.translation_m(k).unwrap();
        for a in 0..3 {
            assert_eq!(t[a], g.t_mm[a] / 1000.0);
        }
        // The instance map holds the visible mask's pixels, less those of overlaps that a
        // nearer instance takes; the counts agree with scene_gt_info.json's within the overlaps.
        let mask = read_mask(&scene.mask_visib_path(3, k)).unwrap().2;
        let mine: Vec<bool> = instance.iter().map(|i| usize::from(*i) == k + 1).collect();
        assert!(
            mine.iter().zip(&mask).all(|(i, m)| !*i || *m),
            "instance {k} ⊆ its mask"
        );
        let taken = mask.iter().zip(&mine).filter(|(m, i)| **m && !**i).count();
        for p in (0..mask.len()).filter(|p| mask[*p] && !mine[*p]) {
            let owner = usize::from(instance[p]) - 1;
            assert!(
                gt[owner].t_mm.z < g.t_mm.z,
                "a nearer instance took pixel {p}"
            );
        }
        let pixels = mine.iter().filter(|i| **i).count() + taken;
        assert!(
            pixels.abs_diff(info[k].px_count_visib as usize) <= 4,
            "instance {k}"
        );
        assert!(taken <= 26);
        let labelled = (0..instance.len())
            .filter(|p| usize::from(instance[*p]) == k + 1)
            .all(|p| frame.label[p] == class.0);
        assert!(labelled);
        // The centre is the projection of the origin.
        let c = frame.meta.center_px(k).unwrap();
        let kt = frame.meta.intrinsic_matrix * g.t_mm;
        assert!((c.x - kt.x / kt.z).abs() < 1e-9 && (c.y - kt.y / kt.z).abs() < 1e-9);
    }
    // "cam_K": [572.4114, 0.0, 325.2611, 0.0, 573.57043, 242.04899, 0.0, 0.0, 1.0].
    assert_eq!(
        frame.meta.fx_fy_cx_cy(),
        [572.4114, 573.57043, 325.2611, 242.04899]
    );
    // Depth: the file's millimetres (× the image's depth_scale, 1.0 in LM-O) ÷ 1000.
    let depth = read_depth_mm(&scene.depth_path(3), 1.0).unwrap();
    let p = 10 + 640;
    assert_eq!(frame.depth_m[p], (f64::from(depth.mm[p]) / 1000.0) as f32);
    assert!((frame.depth_m[p] - 1.022).abs() < 1e-6);

    // Targets use the instance map: every visible pixel of an annotated object is weighted.
    let targets = frame.targets().unwrap();
    let weighted = targets.vertex_weight.iter().filter(|w| **w > 0.0).count();
    assert_eq!(weighted, instance.iter().filter(|i| **i > 0).count());
    assert!(weighted > 19_000);

    // The BOP19 targets give the one scene's images; the points are the eval meshes in metres.
    let frames = source.evaluation_frames("test", None).unwrap();
    assert_eq!(frames.len(), 200);
    assert!(frames.contains(&image_3()));
    let models = source.models().unwrap();
    assert_eq!(models.len(), 8);
    let diameter = objects.objects()[0].diameter_m.unwrap();
    assert!(
        models[0]
            .points
            .iter()
            .all(|p| p.coords.norm() < diameter as f32)
    );
}

#[test]
fn an_image_without_masks_is_refused_naming_the_mask() {
    let Some(dir) = sample_dir("bop_frames_no_mask") else {
        return;
    };
    let source = BopFrames::open(&dir).unwrap();
    // Image 8 has a colour image but no masks in the sample.
    let image_8 = FrameId::Bop {
        split: SplitName::new("test").unwrap(),
        scene: 2,
        image: 8,
    };
    let message = source
        .frame_with(&image_8, &FrameOptions::full())
        .unwrap_err()
        .to_string();
    assert!(message.contains("000008_000000.png"), "{message}");
}

#[test]
fn a_folder_without_models_info_is_not_a_bop_dataset() {
    let dir = tempfile::tempdir().unwrap();
    let message = BopFrames::open(dir.path()).unwrap_err().to_string();
    assert!(message.contains("models_info.json"), "{message}");
}

/// A tiny BOP dataset: objects 3 and 7, one 16×12 test image holding two instances of object 7
/// (left and right) and one of object 3 (middle), with masks, depth and cameras.
mod tiny {
    use std::collections::BTreeMap;
    use std::path::Path;

    use bop_data::{
        DatasetCamera, GtPose, ModelInfo, PlyMesh, SceneCamera, write_camera, write_mask,
        write_models_info, write_ply, write_scene_camera, write_scene_gt,
    };
    use nalgebra::{Matrix3, Vector3};

    pub(super) const W: u32 = 16;
    pub(super) const H: u32 = 12;

    /// The instances, in scene_gt order: (obj_id, columns covered, t in mm).
    pub(super) const INSTANCES: [(u32, std::ops::Range<u32>, [f64; 3]); 3] = [
        (7, 1..5, [-100.0, 0.0, 800.0]),
        (3, 6..10, [0.0, 10.0, 700.0]),
        (7, 11..15, [100.0, 0.0, 900.0]),
    ];

    pub(super) fn k() -> Matrix3<f64> {
        Matrix3::new(20.0, 0.0, 7.5, 0.0, 20.0, 5.5, 0.0, 0.0, 1.0)
    }

    pub(super) fn write(root: &Path) {
        let info = ModelInfo {
            diameter_mm: 100.0,
            min_mm: [-40.0, -30.0, -20.0],
            size_mm: [80.0, 60.0, 40.0],
            symmetries_discrete: Vec::new(),
            symmetries_continuous: Vec::new(),
        };
        let infos: BTreeMap<u32, ModelInfo> = [(3, info.clone()), (7, info)].into();
        std::fs::create_dir_all(root.join("models")).unwrap();
        write_models_info(&root.join("models/models_info.json"), &infos).unwrap();
        let mesh = PlyMesh {
            vertices_mm: vec![
                [-40.0, -30.0, -20.0],
                [40.0, -30.0, -20.0],
                [0.0, 30.0, -20.0],
                [0.0, 0.0, 20.0],
            ],
            faces: vec![[0, 1, 2], [0, 1, 3], [1, 2, 3], [2, 0, 3]],
            colors: Vec::new(),
        };
        for id in [3, 7] {
            write_ply(&root.join(format!("models/obj_{id:06}.ply")), &mesh).unwrap();
        }
        write_camera(
            &root.join("camera.json"),
            &DatasetCamera {
                width: W,
                height: H,
                fx_fy_cx_cy: [20.0, 20.0, 7.5, 5.5],
                depth_scale: 0.1,
            },
        )
        .unwrap();
        let scene = root.join("test/000000");
        for sub in ["rgb", "mask_visib"] {
            std::fs::create_dir_all(scene.join(sub)).unwrap();
        }
        let gt: Vec<GtPose> = INSTANCES
            .iter()
            .map(|(id, _, t)| GtPose {
                obj_id: *id,
                r: Matrix3::identity(),
                t_mm: Vector3::from(*t),
            })
            .collect();
        write_scene_gt(&scene.join("scene_gt.json"), &[(0, gt)].into()).unwrap();
        let camera = SceneCamera {
            k: k(),
            depth_scale: 0.1,
        };
        write_scene_camera(&scene.join("scene_camera.json"), &[(0, camera)].into()).unwrap();
        frames::files::write_rgb8_png(
            &scene.join("rgb/000000.png"),
            &vec![90u8; (W * H * 3) as usize],
            W,
            H,
        )
        .unwrap();
        for (k, (_, cols, _)) in INSTANCES.iter().enumerate() {
            let mask: Vec<bool> = (0..W * H)
                .map(|p| cols.contains(&(p % W)) && (3..9).contains(&(p / W)))
                .collect();
            write_mask(
                &scene.join(format!("mask_visib/000000_{k:06}.png")),
                W,
                H,
                &mask,
            )
            .unwrap();
        }
    }
}

fn tiny_image() -> FrameId {
    FrameId::Bop {
        split: SplitName::new("test").unwrap(),
        scene: 0,
        image: 0,
    }
}

#[test]
fn two_instances_of_one_object_keep_their_own_pixels_and_targets() {
    let dir = tempfile::tempdir().unwrap();
    tiny::write(dir.path());
    let source = BopFrames::open(dir.path()).unwrap();
    // Objects 3 and 7 are classes 1 and 2.
    assert_eq!(source.objects().class_of(3), Some(ClassId(1)));
    assert_eq!(source.objects().class_of(7), Some(ClassId(2)));
    let frame = source
        .frame_with(&tiny_image(), &FrameOptions::full())
        .unwrap();
    assert_eq!(frame.meta.cls_indexes, [ClassId(2), ClassId(1), ClassId(2)]);
    // No depth file: zeros.
    assert!(frame.depth_m.iter().all(|d| *d == 0.0));
    let instance = frame.instance.as_ref().unwrap();
    let targets = frame.targets().unwrap();
    let n = (tiny::W * tiny::H) as usize;
    for (k, (id, cols, t)) in tiny::INSTANCES.iter().enumerate() {
        let pixels: Vec<usize> = (0..n)
            .filter(|p| usize::from(instance[*p]) == k + 1)
            .collect();
        assert_eq!(pixels.len(), cols.len() * 6);
        assert_eq!(targets.objects[k].pixels, pixels.len());
        let kt = tiny::k() * nalgebra::Vector3::from(*t);
        let (cu, cv) = (kt.x / kt.z, kt.y / kt.z);
        for &p in &pixels {
            assert_eq!(frame.label[p], source.objects().class_of(*id).unwrap().0);
            // Each pixel points at its own instance's centre and carries its depth.
            let (u, v) = ((p % tiny::W as usize) as f64, (p / tiny::W as usize) as f64);
            let (nx, ny) = (
                f64::from(targets.vertex[p]),
                f64::from(targets.vertex[n + p]),
            );
            let (dx, dy) = (cu - u, cv - v);
            assert!((nx * dy - ny * dx).abs() < 1e-4 * (dx.hypot(dy) + 1.0));
            assert!((f64::from(targets.vertex[2 * n + p]) - (t[2] / 1000.0).ln()).abs() < 1e-6);
        }
    }
}

#[test]
fn bad_files_are_refused_naming_the_file_and_the_field() {
    let message = |setup: &dyn Fn(&Path)| -> String {
        let dir = tempfile::tempdir().unwrap();
        tiny::write(dir.path());
        setup(dir.path());
        let opened = BopFrames::open(dir.path());
        match opened {
            Err(e) => e.to_string(),
            Ok(source) => source
                .frame_with(&tiny_image(), &FrameOptions::full())
                .and_then(|_| source.models().map(|_| ()))
                .map_or_else(|e| e.to_string(), |()| "no error".to_string()),
        }
    };
    let scene = |root: &Path| root.join("test/000000");

    // A mask of the wrong size.
    let m = message(&|root| {
        bop_data::write_mask(
            &scene(root).join("mask_visib/000000_000001.png"),
            8,
            12,
            &[true; 96],
        )
        .unwrap();
    });
    assert!(
        m.contains("000000_000001.png") && m.contains("8x12") && m.contains("16x12"),
        "{m}"
    );

    // An object the dataset does not have.
    let m = message(&|root| {
        let path = scene(root).join("scene_gt.json");
        let text = std::fs::read_to_string(&path)
            .unwrap()
            .replace("\"obj_id\": 3", "\"obj_id\": 9");
        std::fs::write(&path, text).unwrap();
    });
    assert!(
        m.contains("scene_gt.json") && m.contains("obj_id") && m.contains('9'),
        "{m}"
    );

    // A missing key.
    let m = message(&|root| {
        let path = scene(root).join("scene_camera.json");
        let text = std::fs::read_to_string(&path)
            .unwrap()
            .replace("cam_K", "cam_Q");
        std::fs::write(&path, text).unwrap();
    });
    assert!(
        m.contains("scene_camera.json") && m.contains("cam_K"),
        "{m}"
    );

    // A PLY with no vertices.
    let m = message(&|root| {
        let empty = "ply\nformat ascii 1.0\nelement vertex 0\nproperty float x\nproperty float y\n\
                     property float z\nelement face 0\nproperty list uchar int vertex_indices\n\
                     end_header\n";
        std::fs::write(root.join("models/obj_000007.ply"), empty).unwrap();
    });
    assert!(m.contains("obj_000007.ply"), "{m}");

    // An unsupported PLY encoding.
    let m = message(&|root| {
        let path = root.join("models/obj_000003.ply");
        let bytes = std::fs::read(&path).unwrap();
        let text =
            String::from_utf8_lossy(&bytes).replace("binary_little_endian", "binary_big_endian");
        std::fs::write(&path, text.as_bytes()).unwrap();
    });
    assert!(m.contains("obj_000003.ply") && m.contains("big"), "{m}");
}
