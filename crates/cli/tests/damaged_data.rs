//! A damaged file inside an otherwise valid dataset: truncated, wrongly sized or wrongly typed PNGs,
//! corrupt and MAT v7.3 meta files, class ids out of range, non-finite poses. Each fails with one
//! error line naming the file and the value, and writes no report or run folder.

use crate::common::{
    arg, assert_clean_failure, assert_no_results, dataset_copy, first_frame, frame_file,
    oracle_eval_args,
};
use std::path::Path;

/// `eval --oracle` on the keyframes of `data` into `out` fails naming every one of `needles`, and
/// leaves no report behind.
fn oracle_fails(data: &Path, out: &Path, needles: &[&str]) -> String {
    let line = assert_clean_failure(&oracle_eval_args(data, out), needles);
    assert_no_results(out);
    line
}

/// Keeps the first `keep` bytes of `path`.
fn truncate(path: &Path, keep: usize) {
    let bytes = std::fs::read(path).unwrap();
    assert!(bytes.len() > keep);
    std::fs::write(path, &bytes[..keep]).unwrap();
}

/// The path's last three components (`data/0006/000001-depth.png`), as the error prints it.
fn tail(path: &Path) -> String {
    let parts: Vec<_> = path.iter().collect();
    parts[parts.len() - 3..]
        .iter()
        .map(|p| p.to_string_lossy())
        .collect::<Vec<_>>()
        .join("/")
}

#[test]
fn truncated_pngs_fail_naming_the_file() {
    let tmp = tempfile::tempdir().unwrap();
    for suffix in ["-color.png", "-depth.png", "-label.png"] {
        let case = tmp.path().join(suffix.trim_start_matches('-'));
        let data = dataset_copy(&case);
        let png = frame_file(&data, &first_frame(&data, "keyframe"), suffix);
        // Past the IHDR chunk, inside the image data.
        truncate(&png, 120);
        let line = oracle_fails(&data, &case.join("report"), &[&tail(&png)]);
        assert!(line.contains("cannot decode image"), "{line}");
    }
}

/// Rewrites one PNG of a frame.
type Damage = fn(&Path);

#[test]
fn pngs_of_the_wrong_size_or_bit_depth_fail_naming_the_file_and_what_was_found() {
    let tmp = tempfile::tempdir().unwrap();
    let damage: [(&str, &str, Damage); 4] = [
        // A label image half the size of its colour image.
        ("-label.png", "image is 80x64, expected 160x128", |p| {
            image::GrayImage::new(80, 64).save(p).unwrap()
        }),
        // A depth image saved as 8-bit greyscale instead of 16-bit.
        (
            "-depth.png",
            "image is L8, expected 16-bit greyscale",
            |p| {
                let depth = image::open(p).unwrap().to_luma16();
                image::DynamicImage::ImageLuma16(depth)
                    .to_luma8()
                    .save(p)
                    .unwrap()
            },
        ),
        // A label image saved as 16-bit greyscale.
        (
            "-label.png",
            "image is L16, expected 8-bit greyscale",
            |p| {
                let label = image::open(p).unwrap().to_luma8();
                image::DynamicImage::ImageLuma8(label)
                    .to_luma16()
                    .save(p)
                    .unwrap()
            },
        ),
        // A colour image saved as 16-bit RGB.
        (
            "-color.png",
            "image is Rgb16, expected 8-bit RGB or RGBA",
            |p| {
                let color = image::open(p).unwrap().to_rgb8();
                image::DynamicImage::ImageRgb8(color)
                    .to_rgb16()
                    .save(p)
                    .unwrap()
            },
        ),
    ];
    for (i, (suffix, found, damage)) in damage.into_iter().enumerate() {
        let case = tmp.path().join(i.to_string());
        let data = dataset_copy(&case);
        let png = frame_file(&data, &first_frame(&data, "keyframe"), suffix);
        damage(&png);
        oracle_fails(&data, &case.join("report"), &[&tail(&png), found]);
    }
}

#[test]
fn a_damaged_validation_frame_stops_training_before_anything_is_written() {
    let tmp = tempfile::tempdir().unwrap();
    let data = dataset_copy(tmp.path());
    let png = frame_file(&data, &first_frame(&data, "val"), "-color.png");
    truncate(&png, 120);
    let run = tmp.path().join("run");
    assert_clean_failure(
        &[
            "train",
            "--data",
            arg(&data),
            "--out",
            arg(&run),
            "--iters",
            "1",
            "--val-split",
            "val",
            "--val-frames",
            "1",
        ],
        &[&tail(&png), "cannot decode image"],
    );
    assert!(!run.exists(), "a failed start leaves no run folder");
}

/// The meta file of the first keyframe, replaced by `bytes`; returns the dataset root and the file.
fn with_meta(dir: &Path, bytes: &[u8]) -> (std::path::PathBuf, std::path::PathBuf) {
    let data = dataset_copy(dir);
    let meta = frame_file(&data, &first_frame(&data, "keyframe"), "-meta.mat");
    std::fs::write(&meta, bytes).unwrap();
    (data, meta)
}

#[test]
fn corrupt_and_hdf5_meta_files_fail_naming_the_file() {
    let tmp = tempfile::tempdir().unwrap();
    let valid = std::fs::read(frame_file(
        crate::common::small_dataset(),
        &first_frame(crate::common::small_dataset(), "keyframe"),
        "-meta.mat",
    ))
    .unwrap();

    // Cut inside its first variable.
    let case = tmp.path().join("cut");
    let (data, meta) = with_meta(&case, &valid[..valid.len() / 2]);
    let line = oracle_fails(&data, &case.join("report"), &[&tail(&meta)]);
    assert!(line.contains("corrupt MAT v5 file"), "{line}");

    // Random bytes after a valid 128-byte header.
    let case = tmp.path().join("garbage");
    let mut bytes = valid[..128].to_vec();
    let mut x = 0x2545_f491_u32;
    bytes.extend((0..400).map(|_| {
        x ^= x << 13;
        x ^= x >> 17;
        x ^= x << 5;
        x as u8
    }));
    let (data, meta) = with_meta(&case, &bytes);
    oracle_fails(
        &data,
        &case.join("report"),
        &[&tail(&meta), "corrupt MAT v5"],
    );

    // MATLAB `save -v7.3`: a text header in a 512-byte user block, then the HDF5 signature.
    let case = tmp.path().join("hdf5");
    let mut bytes =
        b"MATLAB 7.3 MAT-file, Platform: GLNXA64, Created on: Mon Jan  6 10:00:00 2020 HDF5 schema 1.00 ."
            .to_vec();
    bytes.resize(512, b' ');
    bytes.extend(b"\x89HDF\r\n\x1a\n");
    bytes.resize(2048, 0);
    let (data, meta) = with_meta(&case, &bytes);
    oracle_fails(&data, &case.join("report"), &[&tail(&meta), "v7.3 (HDF5)"]);
}

#[test]
fn class_ids_out_of_range_fail_naming_the_file_and_the_value() {
    let tmp = tempfile::tempdir().unwrap();

    // A label pixel of class 200.
    let case = tmp.path().join("label");
    let data = dataset_copy(&case);
    let png = frame_file(&data, &first_frame(&data, "keyframe"), "-label.png");
    let mut label = image::open(&png).unwrap().to_luma8();
    label.put_pixel(7, 3, image::Luma([200]));
    label.save(&png).unwrap();
    oracle_fails(
        &data,
        &case.join("report"),
        &[&tail(&png), "label id 200 at pixel (u 7, v 3)"],
    );

    // cls_indexes naming class 200.
    let case = tmp.path().join("meta");
    let data = dataset_copy(&case);
    let meta = frame_file(&data, &first_frame(&data, "keyframe"), "-meta.mat");
    let mut arrays = ycb_data::mat::read_arrays(&meta).unwrap();
    let cls = arrays
        .iter_mut()
        .find(|a| a.name == "cls_indexes")
        .expect("a cls_indexes variable");
    match &mut cls.data {
        ycb_data::mat::MatData::Double(v) => v[0] = 200.0,
        ycb_data::mat::MatData::Single(v) => v[0] = 200.0,
    }
    ycb_data::mat::write_arrays(&meta, &arrays, &ycb_data::mat::WriteOptions::compressed())
        .unwrap();
    oracle_fails(
        &data,
        &case.join("report"),
        &[&tail(&meta), "cls_indexes", "200"],
    );
}

#[test]
fn non_finite_poses_in_a_meta_file_fail_naming_the_file_the_field_and_the_index() {
    let tmp = tempfile::tempdir().unwrap();
    let data = dataset_copy(tmp.path());
    let meta = frame_file(&data, &first_frame(&data, "keyframe"), "-meta.mat");
    let mut arrays = ycb_data::mat::read_arrays(&meta).unwrap();
    let poses = arrays
        .iter_mut()
        .find(|a| a.name == "poses")
        .expect("a poses variable");
    // Column-major 3×4×N: row 0, column 3 (x of the translation) of the first object.
    match &mut poses.data {
        ycb_data::mat::MatData::Double(v) => v[9] = f64::NAN,
        ycb_data::mat::MatData::Single(v) => v[9] = f32::NAN,
    }
    ycb_data::mat::write_arrays(&meta, &arrays, &ycb_data::mat::WriteOptions::compressed())
        .unwrap();
    oracle_fails(
        &data,
        &tmp.path().join("report"),
        &[
            &tail(&meta),
            "MAT field `poses`: value NaN at [0, 3, 0] is not finite",
        ],
    );
}
