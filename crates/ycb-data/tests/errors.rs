//! Bad input gives errors that name the file and field; the MAT parser never panics.

use std::path::Path;

use frames::{BadFramePolicy, BatchSampler, ClassId, FrameId, LoaderConfig};
use proptest::prelude::*;
use ycb_data::mat::{
    MatArray, MatData, ReadOptions, WriteOptions, encode_arrays, encode_meta, meta_arrays,
    parse_arrays, parse_meta, read_meta, read_meta_with,
};
use ycb_data::{Dataset, Error};

use crate::common::{TINY_H, TINY_W, synthetic_meta, tiny_label, tiny_meta, write_tiny_dataset};
use crate::mat_bomb;

fn tiny(real: usize) -> (tempfile::TempDir, Dataset) {
    let dir = tempfile::tempdir().expect("tempdir");
    write_tiny_dataset(dir.path(), real, 0);
    let dataset = Dataset::open(dir.path()).expect("open");
    (dir, dataset)
}

fn frame_error(dataset: &Dataset, k: u32) -> Error {
    dataset
        .frame(&FrameId::Video { video: 0, frame: k })
        .expect_err("a bad frame must not load")
}

#[test]
fn missing_file_names_the_path() {
    let (dir, dataset) = tiny(1);
    std::fs::remove_file(dir.path().join("data/0000/000001-depth.png")).expect("rm");
    let err = frame_error(&dataset, 1);
    assert!(
        matches!(err, Error::Frames(frames::Error::Io { .. })),
        "{err}"
    );
    assert!(err.to_string().contains("000001-depth.png"), "{err}");
}

#[test]
fn truncated_png_names_the_path() {
    let (dir, dataset) = tiny(1);
    let path = dir.path().join("data/0000/000001-label.png");
    let bytes = std::fs::read(&path).expect("read");
    std::fs::write(&path, &bytes[..bytes.len() / 2]).expect("cut");
    let err = frame_error(&dataset, 1);
    assert!(
        matches!(err, Error::Frames(frames::Error::ImageDecode { .. })),
        "{err}"
    );
    assert!(err.to_string().contains("000001-label.png"), "{err}");
}

#[test]
fn wrong_size_label_is_rejected() {
    let (dir, dataset) = tiny(1);
    let path = dir.path().join("data/0000/000001-label.png");
    frames::files::write_label_png(
        &path,
        &vec![0; ((TINY_W + 1) * TINY_H) as usize],
        TINY_W + 1,
        TINY_H,
    )
    .expect("w");
    match frame_error(&dataset, 1) {
        Error::Frames(frames::Error::ImageSize {
            path: p,
            found_width,
            expected_width,
            ..
        }) => {
            assert_eq!((found_width, expected_width), (TINY_W + 1, TINY_W));
            assert!(p.ends_with("000001-label.png"));
        }
        other => panic!("expected ImageSize, got {other}"),
    }
}

#[test]
fn a_colour_image_of_the_wrong_size_is_named_rather_than_the_depth_image() {
    let (dir, dataset) = tiny(1);
    let path = dir.path().join("data/0000/000001-color.png");
    let (w, h) = (TINY_W + 2, TINY_H - 1);
    frames::files::write_rgb8_png(&path, &vec![90; (w * h * 3) as usize], w, h).expect("w");
    let err = frame_error(&dataset, 1);
    match &err {
        Error::Frames(frames::Error::ImageSize {
            path: p,
            found_width,
            found_height,
            expected_width,
            expected_height,
        }) => {
            assert!(p.ends_with("000001-color.png"), "{err}");
            assert_eq!(
                (
                    *found_width,
                    *found_height,
                    *expected_width,
                    *expected_height
                ),
                (w, h, TINY_W, TINY_H)
            );
        }
        other => panic!("expected ImageSize, got {other}"),
    }
    assert!(
        err.to_string().ends_with(&format!(
            "000001-color.png: image is {w}x{h}, expected {TINY_W}x{TINY_H}"
        )),
        "{err}"
    );
}

#[test]
fn an_empty_point_model_is_refused_naming_the_file() {
    let (dir, dataset) = tiny(1);
    let points = dir.path().join("models/002_master_chef_can/points.xyz");
    std::fs::create_dir_all(points.parent().expect("a parent")).expect("mkdir");
    for text in ["", "\n  \n\n"] {
        std::fs::write(&points, text).expect("write");
        let err = dataset
            .model(ClassId(1))
            .expect_err("a model without points");
        assert!(matches!(err, Error::NoPoints { .. }), "{err}");
        assert_eq!(
            err.to_string(),
            format!(
                "{}: holds no points; a point model has one `x y z` line per point",
                points.display()
            )
        );
    }
}

#[test]
fn label_ids_outside_the_class_range_are_rejected() {
    let (dir, dataset) = tiny(1);
    let mut label = tiny_label(&tiny_meta(1).frame);
    label[(5 * TINY_W + 3) as usize] = 30;
    let path = dir.path().join("data/0000/000001-label.png");
    frames::files::write_label_png(&path, &label, TINY_W, TINY_H).expect("w");
    match frame_error(&dataset, 1) {
        Error::LabelOutOfRange { value, u, v, .. } => assert_eq!((value, u, v), (30, 3, 5)),
        other => panic!("expected LabelOutOfRange, got {other}"),
    }
}

#[test]
fn label_classes_missing_from_the_meta_are_rejected_or_skipped() {
    let (dir, dataset) = tiny(2);
    let meta = tiny_meta(1).frame;
    let mut label = tiny_label(&meta);
    let stranger = (1..=21u8)
        .find(|c| !meta.cls_indexes.iter().any(|m| m.0 == *c))
        .expect("a free class");
    label[0] = stranger;
    let path = dir.path().join("data/0000/000001-label.png");
    frames::files::write_label_png(&path, &label, TINY_W, TINY_H).expect("w");
    match frame_error(&dataset, 1) {
        Error::LabelMetaMismatch {
            class_id, pixels, ..
        } => assert_eq!((class_id, pixels), (stranger, 1)),
        other => panic!("expected LabelMetaMismatch, got {other}"),
    }

    // With the skip policy every sample comes from the good frame 2; with `Fail` some batch errs.
    let mut config = LoaderConfig::posecnn(3);
    config.augment = None;
    config.on_bad_frame = BadFramePolicy::SkipWithWarning;
    let sampler =
        BatchSampler::new(std::sync::Arc::new(dataset.clone()), config.clone()).expect("sampler");
    for i in 0..6 {
        for sample in sampler
            .batch(i)
            .expect("skipping keeps batches coming")
            .samples
        {
            assert_eq!(sample.id, FrameId::Video { video: 0, frame: 2 });
        }
    }
    config.on_bad_frame = BadFramePolicy::Fail;
    let sampler = BatchSampler::new(std::sync::Arc::new(dataset), config).expect("sampler");
    // Through the loader, the reader's own error travels inside the shared one.
    let mismatch = |e: &frames::Error| match e {
        frames::Error::Reader(e) => {
            matches!(e.downcast_ref(), Some(Error::LabelMetaMismatch { .. }))
        }
        _ => false,
    };
    assert!((0..6).any(|i| sampler.batch(i).is_err_and(|e| mismatch(&e))));
}

#[test]
fn v73_hdf5_file_is_named_as_such() {
    let mut bytes = b"MATLAB 7.3 MAT-file, Platform: GLNXA64, Created on: Mon Jan  1 00:00:00 2018 HDF5 schema 1.00 .".to_vec();
    bytes.resize(116, b' ');
    bytes.extend_from_slice(&[0; 8]);
    bytes.extend_from_slice(&0x0200u16.to_le_bytes());
    bytes.extend_from_slice(b"IM");
    bytes.resize(512, 0);
    bytes.extend_from_slice(b"\x89HDF\r\n\x1a\n");
    bytes.resize(2048, 0);
    let err = parse_meta(&bytes, Path::new("v73-meta.mat")).expect_err("v7.3 is not v5");
    assert!(matches!(err, Error::MatV73 { .. }), "{err}");
    assert!(
        err.to_string().contains("v73-meta.mat") && err.to_string().contains("HDF5"),
        "{err}"
    );
}

#[test]
fn missing_field_and_wrong_shape_name_the_field() {
    let meta = synthetic_meta(2, None);
    let arrays = meta_arrays(&meta).expect("arrays");
    let without_poses: Vec<MatArray> = arrays
        .iter()
        .filter(|a| a.name != "poses")
        .cloned()
        .collect();
    let bytes = encode_arrays(&without_poses, &WriteOptions::compressed()).expect("encode");
    match parse_meta(&bytes, Path::new("x-meta.mat")).expect_err("no poses") {
        Error::MissingField { field, path } => assert_eq!(
            (field.as_str(), path.to_str()),
            ("poses", Some("x-meta.mat"))
        ),
        other => panic!("expected MissingField, got {other}"),
    }

    let reshaped: Vec<MatArray> = arrays
        .iter()
        .map(|a| {
            if a.name == "poses" {
                MatArray {
                    name: a.name.clone(),
                    dims: vec![4, 3, 2],
                    data: a.data.clone(),
                }
            } else {
                a.clone()
            }
        })
        .collect();
    let bytes = encode_arrays(&reshaped, &WriteOptions::uncompressed()).expect("encode");
    match parse_meta(&bytes, Path::new("x-meta.mat")).expect_err("bad shape") {
        Error::FieldShape { field, found, .. } => {
            assert_eq!((field.as_str(), found), ("poses", vec![4, 3, 2]))
        }
        other => panic!("expected FieldShape, got {other}"),
    }

    let mut bad_class = arrays.clone();
    bad_class[0] = MatArray {
        name: "cls_indexes".to_string(),
        dims: vec![2, 1],
        data: MatData::Double(vec![3.0, 22.0]),
    };
    let bytes = encode_arrays(&bad_class, &WriteOptions::uncompressed()).expect("encode");
    assert!(matches!(
        parse_meta(&bytes, Path::new("x-meta.mat")),
        Err(Error::FieldValue { ref field, .. }) if field == "cls_indexes"
    ));
}

#[test]
fn non_finite_poses_centres_and_intrinsics_are_refused_naming_the_field_and_the_index() {
    let arrays = meta_arrays(&synthetic_meta(2, None)).expect("arrays");
    // (field, column-major index, value, the message); poses are 3×4×2, center 2×2, K 3×3.
    let cases = [
        (
            "poses",
            3 * 3 + 12,
            f64::NAN,
            "K-meta.mat: MAT field `poses`: value NaN at [0, 3, 1] is not finite",
        ),
        (
            "center",
            1,
            f64::INFINITY,
            "K-meta.mat: MAT field `center`: value inf at [1, 0] is not finite",
        ),
        (
            "intrinsic_matrix",
            6,
            f64::NEG_INFINITY,
            "K-meta.mat: MAT field `intrinsic_matrix`: value -inf at [0, 2] is not finite",
        ),
    ];
    for (field, at, value, message) in cases {
        let damaged: Vec<MatArray> = arrays
            .iter()
            .cloned()
            .map(|mut a| {
                if a.name == field {
                    match &mut a.data {
                        MatData::Double(v) => v[at] = value,
                        MatData::Single(v) => v[at] = value as f32,
                    }
                }
                a
            })
            .collect();
        for compress in [false, true] {
            let bytes = encode_arrays(&damaged, &WriteOptions { compress }).expect("encode");
            let err = parse_meta(&bytes, Path::new("K-meta.mat")).expect_err("non-finite values");
            assert!(
                matches!(&err, Error::FieldValue { field: f, .. } if f == field),
                "{err}"
            );
            assert_eq!(err.to_string(), message);
        }
    }
}

#[test]
fn an_image_set_listing_a_frame_twice_is_refused_naming_the_frame_and_both_lines() {
    let (dir, dataset) = tiny(2);
    let path = dir.path().join("image_sets/train.txt");
    // `data/0000/000001` is the same frame as `0000/000001`; the blank line still counts.
    std::fs::write(&path, "0000/000001\n0000/000002\n\ndata/0000/000001\n").expect("write");
    let err = dataset.image_set("train").expect_err("a repeated frame");
    assert!(matches!(err, Error::Parse { line: 4, .. }), "{err}");
    assert_eq!(
        err.to_string(),
        format!(
            "{}:4: frame 0000/000001 is listed twice, on lines 1 and 4",
            path.display()
        )
    );
    std::fs::write(&path, "0000/000001\n0000/000002\n").expect("write");
    assert_eq!(
        dataset.image_set("train").expect("distinct frames").len(),
        2
    );
}

/// `/dev/zero` behind a meta file and a point model is read up to the kind's limit, then refused
/// naming the file and the limit (a stream has no length to refuse it by unread).
#[test]
fn files_linked_to_an_endless_stream_are_refused_at_their_limit() {
    let test = "files_linked_to_an_endless_stream_are_refused_at_their_limit";
    #[cfg(unix)]
    {
        let zero = Path::new("/dev/zero");
        if !zero.exists() {
            skip(test, "there is no /dev/zero");
            return;
        }
        let (dir, dataset) = tiny(1);
        let meta = dir.path().join("data/0000/000001-meta.mat");
        std::fs::remove_file(&meta).expect("rm");
        std::os::unix::fs::symlink(zero, &meta).expect("symlink");
        expect_too_large(
            frame_error(&dataset, 1),
            "000001-meta.mat: larger than 64 MiB, the most a meta file may hold",
        );

        let points = dir.path().join("models/002_master_chef_can/points.xyz");
        std::fs::create_dir_all(points.parent().expect("a parent")).expect("mkdir");
        std::os::unix::fs::symlink(zero, &points).expect("symlink");
        let err = dataset
            .model(ClassId(1))
            .expect_err("an endless point model");
        expect_too_large(
            err,
            "points.xyz: larger than 64 MiB, the most a point model may hold",
        );
    }
    #[cfg(not(unix))]
    skip(test, "symbolic links to /dev/zero need Unix");
}

/// Regular files one byte past their kind's limit (sparse, so cheap to make) are refused
/// unread, naming the file and the limit.
#[test]
fn files_beyond_their_kinds_limit_are_refused_naming_the_limit() {
    let oversize = |path: &Path, limit_mib: u64| {
        let file = std::fs::File::create(path).expect("create");
        file.set_len((limit_mib << 20) + 1).expect("set_len");
    };
    for (file, limit_mib, message) in [
        (
            "000001-color.png",
            576,
            "000001-color.png: larger than 576 MiB, the most an image may hold",
        ),
        (
            "000001-box.txt",
            1,
            "000001-box.txt: larger than 1 MiB, the most a box file may hold",
        ),
    ] {
        let (dir, dataset) = tiny(1);
        oversize(&dir.path().join("data/0000").join(file), limit_mib);
        expect_too_large(frame_error(&dataset, 1), message);
    }

    let (dir, dataset) = tiny(1);
    oversize(&dir.path().join("image_sets/train.txt"), 64);
    let err = dataset.image_set("train").expect_err("a huge image set");
    expect_too_large(
        err,
        "train.txt: larger than 64 MiB, the most an image set may hold",
    );

    oversize(&dir.path().join("classes.txt"), 1);
    let err = Dataset::open(dir.path()).expect_err("a huge class list");
    expect_too_large(
        err,
        "classes.txt: larger than 1 MiB, the most a class list may hold",
    );
}

/// A YCB-Video meta inflates to under 4 MB. Compressed variables that inflate beyond 64 MiB, the
/// limit of a meta file, one alone or several together, or whose tag claims more, are refused
/// naming the file and the limit, however small the file: no more than the limit is ever
/// decompressed, and nothing of a claim beyond it. (They used to pass up to 1 GiB each.)
#[test]
fn compressed_variables_inflating_beyond_the_meta_limit_are_refused_naming_the_file_and_limit() {
    let limit = "decompresses to more than 64 MiB, the most a meta file may hold";
    let valid = encode_meta(&synthetic_meta(2, None), &WriteOptions::compressed()).expect("encode");

    // A valid meta and a `vertmap` of 68 MB of zeros, in a file of a few dozen KB.
    let mut bomb = valid.clone();
    bomb.extend(mat_bomb::compressed_zeros("vertmap", 17_000_000));
    assert!(bomb.len() < 100_000, "the bomb is {} bytes", bomb.len());
    let dir = tempfile::tempdir().expect("tempdir");
    let path = dir.path().join("000001-meta.mat");
    std::fs::write(&path, &bomb).expect("write");
    expect_inflated_too_large(
        read_meta(&path).expect_err("a zip bomb"),
        &format!("000001-meta.mat: {limit}"),
    );
    // Training reads skip `vertmap` without decompressing it, so for them the file is valid.
    read_meta_with(&path, &ReadOptions::for_training()).expect("the bomb is not decompressed");

    // Two variables of 40 MB: each under the limit, together beyond it.
    let mut two = mat_bomb::header();
    two.extend(mat_bomb::compressed_zeros("poses", 10_000_000));
    two.extend(mat_bomb::compressed_zeros("center", 10_000_000));
    expect_inflated_too_large(
        parse_meta(&two, Path::new("two-meta.mat")).expect_err("two bombs"),
        &format!("two-meta.mat: {limit}"),
    );

    // A tag claiming 4 GiB over a stream of a few dozen bytes is refused by its claim; a MAT
    // file read as arrays (a result file) has the limit of 1 GiB.
    let mut claim = mat_bomb::header();
    claim.extend(mat_bomb::compressed_claiming("poses", u32::MAX - 8));
    expect_inflated_too_large(
        parse_meta(&claim, Path::new("claim-meta.mat")).expect_err("a huge claim"),
        &format!("claim-meta.mat: {limit}"),
    );
    expect_inflated_too_large(
        parse_arrays(&claim, Path::new("claim.mat")).expect_err("a huge claim"),
        "claim.mat: decompresses to more than 1024 MiB, the most a MAT file may hold",
    );
}

/// The decompression limit leaves room: a meta with a 1920×1080 float32 `vertmap` (25 MB
/// inflated, beyond any YCB-Video frame) reads whole.
#[test]
fn a_meta_with_a_full_hd_vertmap_reads_within_the_decompression_limit() {
    let meta = synthetic_meta(3, Some((1920, 1080)));
    let bytes = encode_meta(&meta, &WriteOptions::compressed()).expect("encode");
    assert_eq!(
        parse_meta(&bytes, Path::new("hd-meta.mat")).expect("a full-HD meta"),
        meta
    );
}

fn expect_inflated_too_large(err: Error, message_end: &str) {
    assert!(matches!(err, Error::InflatedTooLarge { .. }), "{err}");
    assert!(err.to_string().ends_with(message_end), "{err}");
}

/// An optional file (`classes.txt`, an image set, a `-box.txt`) that is there but is not a
/// regular file is refused naming the path and what is there, without opening it. Such a path
/// used to count as absent (`is_file()` is false), so a link to `/dev/zero` silently dropped the
/// class check, an image set or a frame's boxes. A truly absent file still counts as absent.
#[cfg(unix)]
#[test]
fn optional_files_that_are_not_regular_files_are_refused_naming_the_path() {
    use std::os::unix::fs::symlink;
    let zero = Path::new("/dev/zero");
    let link = |target: &Path, path: &Path| {
        let _ = std::fs::remove_file(path);
        symlink(target, path).expect("symlink");
    };

    // classes.txt: a link to /dev/zero, then a FIFO in its second place, then nothing.
    let (dir, dataset) = tiny(1);
    let classes = dir.path().join("classes.txt");
    link(zero, &classes);
    let err = Dataset::open(dir.path()).expect_err("classes.txt on /dev/zero");
    expect_not_regular(err, &classes, "a character device");
    std::fs::remove_file(&classes).expect("rm");
    let fifo = dir.path().join("image_sets/classes.txt");
    let made = std::process::Command::new("mkfifo")
        .arg(&fifo)
        .status()
        .expect("mkfifo");
    assert!(made.success(), "mkfifo {}", fifo.display());
    // Opening a FIFO without a writer would block; it is refused from its metadata.
    let err = Dataset::open(dir.path()).expect_err("a FIFO as classes.txt");
    expect_not_regular(err, &fifo, "a FIFO");
    std::fs::remove_file(&fifo).expect("rm");
    Dataset::open(dir.path()).expect("no classes.txt: the built-in class table");

    // Image sets: a link to /dev/zero, a folder in the second place, a link to nothing, nothing.
    let train = dir.path().join("image_sets/train.txt");
    link(zero, &train);
    let err = dataset
        .image_set("train")
        .expect_err("train.txt on /dev/zero");
    expect_not_regular(err, &train, "a character device");
    let val = dir.path().join("data/val.txt");
    std::fs::create_dir_all(&val).expect("mkdir");
    let err = dataset.image_set("val").expect_err("a folder as val.txt");
    expect_not_regular(err, &val, "a folder");
    let test = dir.path().join("image_sets/test.txt");
    link(Path::new("no-such-file"), &test);
    let err = dataset.image_set("test").expect_err("a dangling link");
    expect_not_regular(err, &test, "a symbolic link to nothing");
    let err = dataset
        .image_set("nosuch")
        .expect_err("an absent image set");
    assert!(
        matches!(err, Error::Frames(frames::Error::Io { .. })),
        "{err}"
    );
    assert!(
        err.to_string()
            .ends_with("nosuch.txt: image set not found here nor under data/"),
        "{err}"
    );

    // A frame's box file: a link to /dev/zero, then nothing (no boxes, as in data_syn/).
    let boxes = dir.path().join("data/0000/000001-box.txt");
    link(zero, &boxes);
    expect_not_regular(frame_error(&dataset, 1), &boxes, "a character device");
    std::fs::remove_file(&boxes).expect("rm");
    let frame = dataset
        .frame(&FrameId::Video { video: 0, frame: 1 })
        .expect("a frame without a box file");
    assert!(frame.boxes.is_empty());
}

#[cfg(unix)]
fn expect_not_regular(err: Error, path: &Path, found: &str) {
    assert!(
        matches!(err, Error::Frames(frames::Error::NotRegularFile { .. })),
        "{err}"
    );
    assert_eq!(
        err.to_string(),
        format!("{}: is not a regular file but {found}", path.display())
    );
}

fn expect_too_large(err: Error, message_end: &str) {
    assert!(
        matches!(err, Error::Frames(frames::Error::FileTooLarge { .. })),
        "{err}"
    );
    assert!(err.to_string().ends_with(message_end), "{err}");
}

fn skip(test: &str, why: &str) {
    #[allow(
        clippy::print_stderr,
        reason = "a test that returns early must say why"
    )]
    {
        eprintln!("{test}: skipped, {why}");
    }
}

/// A PNG whose header claims `width`×`height`: a valid frame's colour PNG with its IHDR patched.
fn png_claiming(valid: &[u8], width: u32, height: u32) -> Vec<u8> {
    // Signature (8), IHDR length (4) and type (4), then width and height, big-endian.
    assert_eq!(&valid[12..16], b"IHDR");
    let mut bytes = valid.to_vec();
    bytes[16..20].copy_from_slice(&width.to_be_bytes());
    bytes[20..24].copy_from_slice(&height.to_be_bytes());
    let mut crc = flate2::Crc::new();
    crc.update(&bytes[12..29]);
    bytes[29..33].copy_from_slice(&crc.sum().to_be_bytes());
    bytes
}

#[test]
fn a_png_header_claiming_a_huge_size_is_refused_before_decoding() {
    let (dir, dataset) = tiny(1);
    let path = dir.path().join("data/0000/000001-color.png");
    let valid = std::fs::read(&path).expect("read");
    // 100000×100000 RGB would be 30 GB; 20000×1 is small but wider than any camera.
    for (width, height) in [(100_000, 100_000), (20_000, 1)] {
        std::fs::write(&path, png_claiming(&valid, width, height)).expect("write");
        let err = frame_error(&dataset, 1);
        assert!(
            matches!(err, Error::Frames(frames::Error::ImageDecode { .. })),
            "{err}"
        );
        let text = err.to_string();
        assert!(
            text.contains("000001-color.png")
                && text.contains(&format!("the header claims {width}x{height} pixels"))
                && text.contains("limit of 16384 pixels a side and 512 MiB"),
            "{text}"
        );
    }
    // The patch itself keeps a valid file: the true size decodes again.
    std::fs::write(&path, png_claiming(&valid, TINY_W, TINY_H)).expect("write");
    dataset
        .frame(&FrameId::Video { video: 0, frame: 1 })
        .expect("the unpatched size loads");
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(256))]

    /// Flipping bytes or cutting a valid file gives a result or an error, never a panic.
    #[test]
    fn mutated_meta_files_never_panic(
        compress in any::<bool>(),
        flips in proptest::collection::vec((any::<prop::sample::Index>(), any::<u8>()), 1..8),
        cut in any::<prop::sample::Index>(),
    ) {
        let mut bytes = encode_meta(&synthetic_meta(2, Some((3, 2))), &WriteOptions { compress }).expect("encode");
        for (at, value) in flips {
            let i = at.index(bytes.len());
            bytes[i] ^= value;
        }
        let cut = cut.index(bytes.len() + 1);
        let _ = parse_meta(&bytes[..cut], Path::new("fuzz-meta.mat"));
    }

    /// Arbitrary bytes after a valid header never panic the parser.
    #[test]
    fn random_bodies_never_panic(body in proptest::collection::vec(any::<u8>(), 0..600)) {
        let mut bytes = encode_meta(&synthetic_meta(0, None), &WriteOptions::uncompressed()).expect("encode");
        bytes.truncate(128);
        bytes.extend_from_slice(&body);
        let _ = parse_meta(&bytes, Path::new("fuzz-meta.mat"));
    }
}
