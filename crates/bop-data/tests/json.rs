//! JSON annotation files: each bad input is refused naming the file and the key or line.

use bop_data::{
    parse_models_info, parse_scene_camera, parse_scene_gt, parse_scene_gt_info, parse_targets,
    read_scene_gt,
};
use std::path::Path;

use crate::common::{message_naming, write};

const GOOD_POSE: &str =
    r#"{"cam_R_m2c": [1, 0, 0, 0, 1, 0, 0, 0, 1], "cam_t_m2c": [1.5, -2, 3e2], "obj_id": 7}"#;

/// The message of parsing `text` as `scene_gt.json`, which must name the file.
fn scene_gt_error(text: &str) -> String {
    let path = Path::new("scene/scene_gt.json");
    message_naming(parse_scene_gt(text.as_bytes(), path), path)
}

#[test]
fn a_missing_key_is_named_with_its_image_and_annotation() {
    let text = format!(
        r#"{{"3": [{GOOD_POSE}, {{"cam_R_m2c": [1, 0, 0, 0, 1, 0, 0, 0, 1], "obj_id": 2}}]}}"#
    );
    assert_eq!(
        scene_gt_error(&text),
        "scene/scene_gt.json: image 3, annotation 1, key `cam_t_m2c`: is missing"
    );
    let path = Path::new("cam.json");
    let message = message_naming(
        parse_scene_camera(br#"{"0": {"cam_K": [1, 0, 0, 0, 1, 0, 0, 0, 1]}}"#, path),
        path,
    );
    assert_eq!(message, "cam.json: image 0, key `depth_scale`: is missing");
    let path = Path::new("models_info.json");
    let message = message_naming(
        parse_models_info(br#"{"1": {"diameter": 10, "min_x": 0, "min_y": 0, "size_x": 1, "size_y": 1, "size_z": 1}}"#, path),
        path,
    );
    assert_eq!(
        message,
        "models_info.json: object 1, key `min_z`: is missing"
    );
    let path = Path::new("targets.json");
    let message = message_naming(
        parse_targets(br#"[{"im_id": 3, "obj_id": 1, "scene_id": 2}]"#, path),
        path,
    );
    assert_eq!(
        message,
        "targets.json: target 0, key `inst_count`: is missing"
    );
}

#[test]
fn a_key_that_is_not_an_id_is_refused_naming_it() {
    for (key, shown) in [
        ("abc", "abc"),
        ("-3", "-3"),
        ("3.0", "3.0"),
        ("", ""),
        ("99999999999", "99999999999"),
    ] {
        let text = format!(r#"{{"{key}": [{GOOD_POSE}]}}"#);
        assert_eq!(
            scene_gt_error(&text),
            format!(
                "scene/scene_gt.json: key `{shown}`: is not an image id (digits, at most 4294967295)"
            )
        );
    }
    // A top level that is a list, not an object keyed by image id.
    let message = scene_gt_error(&format!("[{GOOD_POSE}]"));
    assert!(
        message
            .ends_with("invalid JSON: invalid type: sequence, expected a JSON object keyed by id"),
        "{message}"
    );
}

#[test]
fn an_image_given_twice_is_refused_even_when_spelt_differently() {
    let text = format!(r#"{{"3": [{GOOD_POSE}], "03": []}}"#);
    assert_eq!(
        scene_gt_error(&text),
        "scene/scene_gt.json: key `03`: image 3 is given twice (first as `3`)"
    );
}

#[test]
fn values_of_the_wrong_kind_or_length_are_refused_naming_the_key() {
    let cases = [
        (
            r#"{"1": [{"cam_R_m2c": [1, 0, 0, 0, 1, 0, 0, 0], "cam_t_m2c": [0, 0, 0], "obj_id": 1}]}"#,
            "image 1, annotation 0, key `cam_R_m2c`: holds 8 values, expected 9 numbers",
        ),
        (
            r#"{"1": [{"cam_R_m2c": [1, 0, 0, 0, 1, 0, 0, 0, "1"], "cam_t_m2c": [0, 0, 0], "obj_id": 1}]}"#,
            "image 1, annotation 0, key `cam_R_m2c`: value 8 is a string, expected a number",
        ),
        (
            r#"{"1": [{"cam_R_m2c": [1, 0, 0, 0, 1, 0, 0, 0, 1], "cam_t_m2c": [0, 0, 0], "obj_id": -1}]}"#,
            "image 1, annotation 0, key `obj_id`: is -1, expected an integer 0..=4294967295",
        ),
        (
            r#"{"1": [{"cam_R_m2c": [1, 0, 0, 0, 1, 0, 0, 0, 1], "cam_t_m2c": [0, 0, 0], "obj_id": 1.5}]}"#,
            "image 1, annotation 0, key `obj_id`: is 1.5, expected an integer 0..=4294967295",
        ),
        (
            r#"{"1": {"obj_id": 1}}"#,
            "image 1: is an object, expected a list",
        ),
        (
            r#"{"1": [7]}"#,
            "image 1, annotation 0: is a number, expected an object",
        ),
    ];
    for (text, expected) in cases {
        assert_eq!(
            scene_gt_error(text),
            format!("scene/scene_gt.json: {expected}")
        );
    }
    let path = Path::new("info.json");
    let message = message_naming(
        parse_scene_gt_info(br#"{"1": [{"bbox_obj": [1, 2, 3, 4], "bbox_visib": [1, 2, 3, 4], "px_count_all": 10, "px_count_valid": 2.5, "px_count_visib": 1, "visib_fract": 0.1}]}"#, path),
        path,
    );
    assert_eq!(
        message,
        "info.json: image 1, annotation 0, key `px_count_valid`: is 2.5, expected an integer of at least 0"
    );
}

#[test]
fn syntax_errors_give_the_line_and_column() {
    let message = scene_gt_error("{\n  \"3\": [\n    {\"obj_id\": 1,,}\n  ]\n}");
    assert_eq!(
        message,
        "scene/scene_gt.json:3:18: invalid JSON: key must be a string"
    );
    let message = scene_gt_error("{\"3\": [NaN]}");
    assert!(
        message.starts_with("scene/scene_gt.json:1:8: invalid JSON"),
        "{message}"
    );
    let message = scene_gt_error("");
    assert!(
        message.starts_with("scene/scene_gt.json:1:0: invalid JSON: EOF"),
        "{message}"
    );
}

#[test]
fn cameras_without_a_pinhole_k_or_with_a_bad_depth_scale_are_refused() {
    let path = Path::new("cam.json");
    let bop24 = br#"{"0": {"cam_model": {"projection_params": [1, 2, 3, 4]}, "depth_scale": 1}}"#;
    assert_eq!(
        message_naming(parse_scene_camera(bop24, path), path),
        "cam.json: image 0: has a BOP24 `cam_model` and no `cam_K`; only pinhole cameras given by `cam_K` are read"
    );
    let zero = br#"{"0": {"cam_K": [1, 0, 0, 0, 1, 0, 0, 0, 1], "depth_scale": 0}}"#;
    assert_eq!(
        message_naming(parse_scene_camera(zero, path), path),
        "cam.json: image 0: `depth_scale` is 0, expected a finite positive number"
    );
}

#[test]
fn floats_are_parsed_correctly_rounded_as_python_does() {
    // Python: json.loads("[2.2250738585072011e-308, 0.1, 1e23, 8.589973e9]"); serde_json
    // without `float_roundtrip` is off by one unit in the last place on some such inputs.
    let text = r#"{"1": [{"cam_R_m2c": [2.2250738585072011e-308, 0.1, 1e23, 8.589973e9, 0.3, 1.7976931348623157e308, 5e-324, 123456789012345678901234567890, 9007199254740993], "cam_t_m2c": [0, 0, 0], "obj_id": 1}]}"#;
    let gt = parse_scene_gt(text.as_bytes(), Path::new("x.json")).unwrap();
    let r = gt[&1][0].r;
    let expected: [f64; 9] = [
        "2.2250738585072011e-308".parse().unwrap(),
        0.1,
        1e23,
        8.589973e9,
        0.3,
        f64::MAX,
        5e-324,
        1.2345678901234568e29,
        9007199254740992.0,
    ];
    let row_major: Vec<f64> = r.transpose().iter().copied().collect();
    assert_eq!(row_major, expected);
}

#[test]
fn a_file_read_from_disk_is_named_and_a_missing_one_too() {
    let dir = tempfile::tempdir().unwrap();
    let path = write(dir.path(), "scene_gt.json", r#"{"1": [{"obj_id": 1}]}"#);
    assert_eq!(
        message_naming(read_scene_gt(&path), &path),
        format!(
            "{}: image 1, annotation 0, key `cam_R_m2c`: is missing",
            path.display()
        )
    );
    let missing = dir.path().join("nothing.json");
    message_naming(read_scene_gt(&missing), &missing);
}
