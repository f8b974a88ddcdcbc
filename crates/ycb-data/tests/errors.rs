//! Bad input gives errors that name the file and field; the MAT parser never panics.

use std::path::Path;

use proptest::prelude::*;
use ycb_data::mat::{
    MatArray, MatData, WriteOptions, encode_arrays, encode_meta, meta_arrays, parse_meta,
};
use ycb_data::{BadFramePolicy, BatchSampler, Dataset, Error, FrameId, LoaderConfig};

use crate::common::{TINY_H, TINY_W, synthetic_meta, tiny_label, tiny_meta, write_tiny_dataset};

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
    assert!(matches!(err, Error::Io { .. }), "{err}");
    assert!(err.to_string().contains("000001-depth.png"), "{err}");
}

#[test]
fn truncated_png_names_the_path() {
    let (dir, dataset) = tiny(1);
    let path = dir.path().join("data/0000/000001-label.png");
    let bytes = std::fs::read(&path).expect("read");
    std::fs::write(&path, &bytes[..bytes.len() / 2]).expect("cut");
    let err = frame_error(&dataset, 1);
    assert!(matches!(err, Error::ImageDecode { .. }), "{err}");
    assert!(err.to_string().contains("000001-label.png"), "{err}");
}

#[test]
fn wrong_size_label_is_rejected() {
    let (dir, dataset) = tiny(1);
    let path = dir.path().join("data/0000/000001-label.png");
    ycb_data::files::write_label_png(
        &path,
        &vec![0; ((TINY_W + 1) * TINY_H) as usize],
        TINY_W + 1,
        TINY_H,
    )
    .expect("w");
    match frame_error(&dataset, 1) {
        Error::ImageSize {
            path: p,
            found_width,
            expected_width,
            ..
        } => {
            assert_eq!((found_width, expected_width), (TINY_W + 1, TINY_W));
            assert!(p.ends_with("000001-label.png"));
        }
        other => panic!("expected ImageSize, got {other}"),
    }
}

#[test]
fn label_ids_outside_the_class_range_are_rejected() {
    let (dir, dataset) = tiny(1);
    let mut label = tiny_label(&tiny_meta(1));
    label[(5 * TINY_W + 3) as usize] = 30;
    let path = dir.path().join("data/0000/000001-label.png");
    ycb_data::files::write_label_png(&path, &label, TINY_W, TINY_H).expect("w");
    match frame_error(&dataset, 1) {
        Error::LabelOutOfRange { value, u, v, .. } => assert_eq!((value, u, v), (30, 3, 5)),
        other => panic!("expected LabelOutOfRange, got {other}"),
    }
}

#[test]
fn label_classes_missing_from_the_meta_are_rejected_or_skipped() {
    let (dir, dataset) = tiny(2);
    let meta = tiny_meta(1);
    let mut label = tiny_label(&meta);
    let stranger = (1..=21u8)
        .find(|c| !meta.cls_indexes.iter().any(|m| m.0 == *c))
        .expect("a free class");
    label[0] = stranger;
    let path = dir.path().join("data/0000/000001-label.png");
    ycb_data::files::write_label_png(&path, &label, TINY_W, TINY_H).expect("w");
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
    let sampler = BatchSampler::new(dataset.clone(), config.clone()).expect("sampler");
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
    let sampler = BatchSampler::new(dataset, config).expect("sampler");
    assert!((0..6).any(|i| matches!(sampler.batch(i), Err(Error::LabelMetaMismatch { .. }))));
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
