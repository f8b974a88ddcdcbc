//! Consistency of generated datasets: the `ycb_data` reader reads them, and every annotation agrees
//! with the rendered pixels.

// The BOP layout (`generate_bop`), read back with `bop_data`.
mod bop;

use std::collections::BTreeSet;
use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use frames::{ClassId, Frame, FrameId, FrameOptions};
use nalgebra::{Point3, Vector3};
use ycb_data::{Dataset, MetaFile, frame_file, ycb_first_camera};
use ycb_synth::{FACTOR_DEPTH, Mesh, ObjectsPerFrame, SynthConfig, generate, object_mesh};

const WIDTH: usize = 160;
const HEIGHT: usize = 120;
const MIN_PIXELS: usize = 40;

fn small_config(dir: &Path, seed: u64) -> SynthConfig {
    let mut cfg = SynthConfig::small(dir).with_resolution(WIDTH, HEIGHT);
    cfg.frames = 6;
    cfg.frames_per_video = 3;
    cfg.val_fraction = 0.5;
    cfg.keyframe_every = 2;
    cfg.syn_frames = 3;
    cfg.seed = seed;
    cfg.objects_per_frame = ObjectsPerFrame::new(2, 4).unwrap_or_else(|e| panic!("{e}"));
    cfg.min_pixels = MIN_PIXELS;
    cfg
}

/// One dataset shared by the tests that only read it.
fn dataset() -> &'static (tempfile::TempDir, ycb_synth::Summary) {
    static DATASET: OnceLock<(tempfile::TempDir, ycb_synth::Summary)> = OnceLock::new();
    DATASET.get_or_init(|| {
        let dir = tempfile::tempdir().unwrap_or_else(|e| panic!("tempdir: {e}"));
        let mut calls = Vec::new();
        let summary = generate(&small_config(dir.path(), 7), &mut |done, total| {
            calls.push((done, total))
        })
        .unwrap_or_else(|e| panic!("generate: {e}"));
        let total = 6 + 3;
        assert_eq!(
            calls.last(),
            Some(&(total, total)),
            "progress ends at the total"
        );
        assert!(
            calls.windows(2).all(|w| w[1].0 == w[0].0 + 1),
            "progress counts up by one"
        );
        (dir, summary)
    })
}

fn open() -> Dataset {
    Dataset::open(dataset().0.path()).unwrap_or_else(|e| panic!("open: {e}"))
}

/// A class as messages name it: its id and YCB-Video name.
fn named(class: ClassId) -> String {
    format!("{} ({})", class.0, ycb_data::class_name(class))
}

/// A frame's whole `-meta.mat`, with the fields no `Frame` carries (`factor_depth`, `vertmap`).
fn meta_file(frame: &Frame) -> MetaFile {
    let path = frame_file(dataset().0.path(), &frame.id, "-meta.mat");
    ycb_data::mat::read_meta(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

/// Every frame of the dataset, read in full (vertmap included and checked).
fn all_frames() -> Vec<Frame> {
    let ds = open();
    let mut ids: Vec<FrameId> = ds.image_set("trainval").unwrap_or_else(|e| panic!("{e}"));
    ids.extend(ds.synthetic_frames().unwrap_or_else(|e| panic!("{e}")));
    ids.iter()
        .map(|id| {
            ds.frame_with(id, &FrameOptions::full())
                .unwrap_or_else(|e| panic!("{id}: {e}"))
        })
        .collect()
}

#[test]
fn the_reader_reads_every_generated_frame_and_model() {
    let ds = open();
    let summary = &dataset().1;
    let set = |name: &str| ds.image_set(name).unwrap_or_else(|e| panic!("{name}: {e}"));
    let (train, val, keyframes) = (set("train"), set("val"), set("keyframe"));
    assert_eq!(
        (train.len(), val.len(), summary.keyframes),
        (3, 3, keyframes.len())
    );
    let video = |id: &FrameId| match id {
        FrameId::Video { video, .. } => *video,
        FrameId::Synthetic { .. } | FrameId::Bop { .. } => u32::MAX,
    };
    let train_videos: BTreeSet<u32> = train.iter().map(video).collect();
    let val_videos: BTreeSet<u32> = val.iter().map(video).collect();
    assert!(
        train_videos.is_disjoint(&val_videos),
        "{train_videos:?} and {val_videos:?} overlap"
    );
    assert!(
        keyframes.iter().all(|k| val.contains(k)),
        "keyframes come from the val videos"
    );
    assert_eq!(
        ds.synthetic_frames()
            .unwrap_or_else(|e| panic!("{e}"))
            .len(),
        3
    );

    let frames = all_frames();
    assert_eq!(frames.len(), 9);
    for frame in &frames {
        assert_eq!(
            (frame.width as usize, frame.height as usize),
            (WIDTH, HEIGHT)
        );
        let n = frame.meta.num_objects();
        assert!((2..=4).contains(&n), "{}: {n} objects", frame.id);
        let distinct: BTreeSet<ClassId> = frame.meta.cls_indexes.iter().copied().collect();
        assert_eq!(distinct.len(), n, "{}: a class repeats", frame.id);
        for class in &frame.meta.cls_indexes {
            let pixels = frame.label.iter().filter(|&&l| l == class.0).count();
            assert!(
                pixels >= MIN_PIXELS,
                "{}: {} shows {pixels} pixels",
                frame.id,
                named(*class)
            );
        }
        assert_eq!(meta_file(frame).factor_depth, FACTOR_DEPTH);
        match frame.id {
            FrameId::Synthetic { .. } => {
                let alpha = frame
                    .alpha
                    .as_ref()
                    .unwrap_or_else(|| panic!("{}: no alpha", frame.id));
                for (a, l) in alpha.iter().zip(&frame.label) {
                    assert_eq!(*a == 0, *l == 0, "{}: alpha and label disagree", frame.id);
                }
            }
            FrameId::Video { .. } => {
                assert!(
                    frame.alpha.is_none(),
                    "{}: real-style frames are RGB",
                    frame.id
                );
                assert_eq!(frame.boxes.len(), n, "{}: one box per object", frame.id);
            }
            FrameId::Bop { .. } => panic!("{}: the YCB-Video layout has no BOP ids", frame.id),
        }
    }

    let models = ds.models().unwrap_or_else(|e| panic!("{e}"));
    assert_eq!(models.len(), 21);
    for model in &models {
        assert_eq!(
            model.points.len(),
            ycb_synth::POINTS_PER_MODEL,
            "{}",
            model.name
        );
        let mesh = mesh_of(model.class_id);
        for p in model.points.iter().step_by(37) {
            let d = distance_to_surface(mesh, &p.cast::<f64>());
            assert!(
                d < 2e-6,
                "{}: sample {p:?} is {d} m off the surface",
                model.name
            );
        }
    }
}

#[test]
fn center_is_the_projection_of_the_translation() {
    let k = ycb_first_camera(WIDTH, HEIGHT).matrix();
    for frame in all_frames() {
        assert!(
            (frame.meta.intrinsic_matrix - k).abs().max() < 1e-12,
            "{}: K",
            frame.id
        );
        for i in 0..frame.meta.num_objects() {
            let t = frame
                .meta
                .translation_m(i)
                .unwrap_or_else(|| panic!("pose {i}"));
            let c = k * t;
            let centre = frame.meta.center[i];
            assert!(
                (centre[0] - c.x / c.z).abs() < 1e-9 && (centre[1] - c.y / c.z).abs() < 1e-9,
                "{}: centre {centre:?} vs K·t/t_z",
                frame.id
            );
        }
    }
}

/// Tolerance of a back-projected label pixel to the model surface: depth is quantised to 0.05 mm and
/// the rasterizer works in f32.
const SURFACE_TOLERANCE_M: f64 = 5e-4;

#[test]
fn label_pixels_back_project_onto_the_model_surface() {
    let intrinsics = ycb_first_camera(WIDTH, HEIGHT);
    let mut checked = 0;
    for frame in all_frames() {
        for (i, &l) in frame.label.iter().enumerate() {
            if l == 0 {
                continue;
            }
            let class = ClassId(l);
            let k = frame
                .meta
                .object_index(class)
                .unwrap_or_else(|| panic!("{}: label {l} is not in cls_indexes", frame.id));
            let pose = frame
                .meta
                .cam_from_obj(k)
                .unwrap_or_else(|| panic!("pose {k}"));
            let (u, v) = ((i % WIDTH) as f64, (i / WIDTH) as f64);
            let depth = f64::from(frame.depth_m[i]);
            assert!(depth > 0.0, "{}: object pixel without depth", frame.id);
            let p_obj = pose.inverse() * intrinsics.back_project(u, v, depth);
            let d = distance_to_surface(mesh_of(class), &p_obj);
            assert!(
                d < SURFACE_TOLERANCE_M,
                "{}: pixel ({u}, {v}) of {} is {d} m off its surface",
                frame.id,
                named(class)
            );
            checked += 1;
        }
    }
    assert!(checked > 1000, "only {checked} pixels checked");
}

#[test]
fn the_vertmap_agrees_with_the_pose_and_the_depth() {
    let intrinsics = ycb_first_camera(WIDTH, HEIGHT);
    for frame in all_frames() {
        let file = meta_file(&frame);
        let vertmap = file
            .vertmap
            .as_ref()
            .unwrap_or_else(|| panic!("{}: no vertmap", frame.id));
        assert_eq!((vertmap.width, vertmap.height), (WIDTH, HEIGHT));
        for (i, &l) in frame.label.iter().enumerate() {
            let (u, v) = (i % WIDTH, i / WIDTH);
            let m = vertmap
                .at(u, v)
                .unwrap_or_else(|| panic!("vertmap ({u}, {v})"));
            if l == 0 {
                assert_eq!(
                    m, [0.0; 3],
                    "{}: background vertmap at ({u}, {v})",
                    frame.id
                );
                continue;
            }
            let k = frame
                .meta
                .object_index(ClassId(l))
                .unwrap_or_else(|| panic!("class {l}"));
            let pose = frame
                .meta
                .cam_from_obj(k)
                .unwrap_or_else(|| panic!("pose {k}"));
            let p_cam = pose * Point3::new(f64::from(m[0]), f64::from(m[1]), f64::from(m[2]));
            let [pu, pv] = intrinsics.project(&p_cam);
            assert!(
                (pu - u as f64).abs() < 0.01 && (pv - v as f64).abs() < 0.01,
                "{}: vertmap at ({u}, {v}) projects to ({pu}, {pv})",
                frame.id
            );
            let depth = f64::from(frame.depth_m[i]);
            assert!(
                (p_cam.z - depth).abs() < 1e-4,
                "{}: vertmap depth {} vs {depth}",
                frame.id,
                p_cam.z
            );
        }
    }
}

#[test]
fn boxes_contain_every_visible_pixel_of_their_object() {
    for frame in all_frames().into_iter().filter(|f| !f.id.is_synthetic()) {
        for b in &frame.boxes {
            let [x1, y1, x2, y2] = b.box_px;
            for (i, &l) in frame.label.iter().enumerate() {
                if l == b.class_id.0 {
                    let (u, v) = ((i % WIDTH) as f32, (i / WIDTH) as f32);
                    assert!(
                        u >= x1 - 0.01 && u <= x2 + 0.01 && v >= y1 - 0.01 && v <= y2 + 0.01,
                        "{}: pixel ({u}, {v}) of {} lies outside its box {:?}",
                        frame.id,
                        named(b.class_id),
                        b.box_px
                    );
                }
            }
        }
    }
}

fn files_under(root: &Path) -> Vec<PathBuf> {
    let mut out = Vec::new();
    let mut stack = vec![root.to_path_buf()];
    while let Some(dir) = stack.pop() {
        for entry in std::fs::read_dir(&dir).unwrap_or_else(|e| panic!("{}: {e}", dir.display())) {
            let path = entry.unwrap_or_else(|e| panic!("{e}")).path();
            if path.is_dir() {
                stack.push(path);
            } else {
                out.push(path.strip_prefix(root).unwrap_or(&path).to_path_buf());
            }
        }
    }
    out.sort();
    out
}

#[test]
fn the_same_seed_gives_byte_identical_files() {
    let dirs: Vec<tempfile::TempDir> = (0..3)
        .map(|_| tempfile::tempdir().unwrap_or_else(|e| panic!("tempdir: {e}")))
        .collect();
    for (dir, seed) in dirs.iter().zip([11, 11, 12]) {
        let mut cfg = small_config(dir.path(), seed);
        cfg.frames = 4;
        cfg.frames_per_video = 2;
        cfg.syn_frames = 2;
        generate(&cfg, &mut |_, _| {}).unwrap_or_else(|e| panic!("generate: {e}"));
    }
    let listing = files_under(dirs[0].path());
    assert_eq!(listing, files_under(dirs[1].path()));
    assert!(listing.len() > 40, "{} files", listing.len());
    let mut differing = 0;
    for rel in &listing {
        let read = |d: &tempfile::TempDir| {
            std::fs::read(d.path().join(rel)).unwrap_or_else(|e| panic!("{e}"))
        };
        assert!(
            read(&dirs[0]) == read(&dirs[1]),
            "{} differs between two runs",
            rel.display()
        );
        if dirs[2].path().join(rel).is_file() && read(&dirs[0]) != read(&dirs[2]) {
            differing += 1;
        }
    }
    assert!(
        differing > 20,
        "another seed changed only {differing} files"
    );
}

#[test]
fn invalid_configurations_are_rejected() {
    let dir = tempfile::tempdir().unwrap_or_else(|e| panic!("tempdir: {e}"));
    let mut cfg = small_config(dir.path(), 0);
    cfg.frames = 1;
    assert!(
        generate(&cfg, &mut |_, _| {}).is_err(),
        "one frame cannot give disjoint splits"
    );
    let mut cfg = small_config(dir.path(), 0);
    cfg.val_fraction = 1.0;
    assert!(generate(&cfg, &mut |_, _| {}).is_err());
    let mut cfg = small_config(dir.path(), 0);
    cfg.backgrounds = Some(dir.path().join("missing"));
    assert!(generate(&cfg, &mut |_, _| {}).is_err());
}

#[test]
fn backgrounds_from_a_folder_fill_the_background_pixels() {
    let dir = tempfile::tempdir().unwrap_or_else(|e| panic!("tempdir: {e}"));
    let backgrounds = dir.path().join("backgrounds");
    std::fs::create_dir_all(&backgrounds).unwrap_or_else(|e| panic!("{e}"));
    let green = image::RgbImage::from_pixel(64, 48, image::Rgb([10, 200, 30]));
    green
        .save(backgrounds.join("green.png"))
        .unwrap_or_else(|e| panic!("{e}"));
    let mut cfg = small_config(&dir.path().join("out"), 3);
    cfg.frames = 2;
    cfg.frames_per_video = 1;
    cfg.syn_frames = 0;
    cfg.backgrounds = Some(backgrounds);
    generate(&cfg, &mut |_, _| {}).unwrap_or_else(|e| panic!("generate: {e}"));
    let ds = Dataset::open(dir.path().join("out")).unwrap_or_else(|e| panic!("{e}"));
    let id = FrameId::Video { video: 0, frame: 1 };
    let frame = ds.frame(&id).unwrap_or_else(|e| panic!("{e}"));
    for (px, &l) in frame.color.pixels().zip(&frame.label) {
        if l == 0 {
            assert_eq!(px.0, [10, 200, 30]);
        }
    }
}

fn mesh_of(class: ClassId) -> &'static Mesh {
    object_mesh(class).unwrap_or_else(|| panic!("no mesh for {}", named(class)))
}

/// Distance from `p` to the nearest triangle of `mesh` (brute force over triangles near `p`).
fn distance_to_surface(mesh: &Mesh, p: &Point3<f64>) -> f64 {
    let mut best = f64::INFINITY;
    for t in 0..mesh.triangles.len() {
        let [a, b, c] = mesh.corners(t).map(|q| q.cast::<f64>());
        let lo = a.coords.inf(&b.coords).inf(&c.coords);
        let hi = a.coords.sup(&b.coords).sup(&c.coords);
        let outside = (lo - p.coords).sup(&(p.coords - hi)).sup(&Vector3::zeros());
        if outside.norm() >= best {
            continue;
        }
        best = best.min((closest_on_triangle(p, &a, &b, &c) - p).norm());
    }
    best
}

/// The point of triangle abc nearest to p (Ericson, Real-Time Collision Detection, 5.1.5).
fn closest_on_triangle(
    p: &Point3<f64>,
    a: &Point3<f64>,
    b: &Point3<f64>,
    c: &Point3<f64>,
) -> Point3<f64> {
    let (ab, ac, ap) = (b - a, c - a, p - a);
    let (d1, d2) = (ab.dot(&ap), ac.dot(&ap));
    if d1 <= 0.0 && d2 <= 0.0 {
        return *a;
    }
    let bp = p - b;
    let (d3, d4) = (ab.dot(&bp), ac.dot(&bp));
    if d3 >= 0.0 && d4 <= d3 {
        return *b;
    }
    let vc = d1 * d4 - d3 * d2;
    if vc <= 0.0 && d1 >= 0.0 && d3 <= 0.0 {
        return a + ab * (d1 / (d1 - d3));
    }
    let cp = p - c;
    let (d5, d6) = (ab.dot(&cp), ac.dot(&cp));
    if d6 >= 0.0 && d5 <= d6 {
        return *c;
    }
    let vb = d5 * d2 - d1 * d6;
    if vb <= 0.0 && d2 >= 0.0 && d6 <= 0.0 {
        return a + ac * (d2 / (d2 - d6));
    }
    let va = d3 * d6 - d5 * d4;
    if va <= 0.0 && (d4 - d3) >= 0.0 && (d5 - d6) >= 0.0 {
        return b + (c - b) * ((d4 - d3) / ((d4 - d3) + (d5 - d6)));
    }
    let denom = 1.0 / (va + vb + vc);
    a + ab * (vb * denom) + ac * (vc * denom)
}

#[test]
fn a_folder_of_other_files_is_refused_and_left_untouched() {
    let dir = tempfile::tempdir().unwrap_or_else(|e| panic!("tempdir: {e}"));
    let precious = dir.path().join("000001-color.png");
    std::fs::write(&precious, b"a user's frame").unwrap_or_else(|e| panic!("{e}"));
    let cfg = small_config(dir.path(), 1);
    let err = generate(&cfg, &mut |_, _| {}).expect_err("a foreign folder must be refused");
    let message = err.to_string();
    assert!(
        message.contains(&dir.path().display().to_string()) && message.contains("000001-color.png"),
        "{message}"
    );
    assert_eq!(
        std::fs::read(&precious).unwrap_or_else(|e| panic!("{e}")),
        b"a user's frame"
    );
    assert_eq!(files_under(dir.path()), [PathBuf::from("000001-color.png")]);
}

#[test]
fn regenerating_replaces_the_whole_earlier_dataset_and_a_bad_option_keeps_it() {
    let dir = tempfile::tempdir().unwrap_or_else(|e| panic!("tempdir: {e}"));
    let big = small_config(dir.path(), 1);
    generate(&big, &mut |_, _| {}).unwrap_or_else(|e| panic!("generate: {e}"));
    let before = files_under(dir.path());
    // A bad option fails before any file is touched.
    let mut bad = small_config(dir.path(), 2);
    bad.val_fraction = 1.5;
    assert!(generate(&bad, &mut |_, _| {}).is_err());
    assert_eq!(files_under(dir.path()), before);
    // A smaller dataset leaves no frame of the bigger one behind.
    let mut small = small_config(dir.path(), 2);
    small.frames = 2;
    small.frames_per_video = 1;
    small.syn_frames = 1;
    generate(&small, &mut |_, _| {}).unwrap_or_else(|e| panic!("generate: {e}"));
    let fresh = tempfile::tempdir().unwrap_or_else(|e| panic!("tempdir: {e}"));
    generate(
        &SynthConfig {
            out_dir: fresh.path().to_path_buf(),
            ..small.clone()
        },
        &mut |_, _| {},
    )
    .unwrap_or_else(|e| panic!("generate: {e}"));
    assert_eq!(files_under(dir.path()), files_under(fresh.path()));
    assert!(files_under(dir.path()).len() < before.len());
}
