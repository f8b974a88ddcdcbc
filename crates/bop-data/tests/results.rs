//! BOP19 result CSVs: bop_toolkit's checks, each failure naming the file and the line.

use std::collections::BTreeSet;
use std::path::Path;

use bop_data::{BOP19_HEADER, check_results_against, parse_results_csv, read_results_csv};

use crate::common::{message_naming, write};

const R: &str = "1 0 0 0 1 0 0 0 1";

fn csv(rows: &[String]) -> String {
    let mut text = format!("{BOP19_HEADER}\n");
    for row in rows {
        text.push_str(row);
        text.push('\n');
    }
    text
}

fn row(im_id: u32, obj_id: u32, score: f64, time: &str) -> String {
    format!("2,{im_id},{obj_id},{score},{R},10 20 30,{time}")
}

fn error(text: &str) -> String {
    let path = Path::new("m_lmo-test.csv");
    message_naming(parse_results_csv(text.as_bytes(), path), path)
}

#[test]
fn rows_read_with_their_lines_and_python_floats() {
    let text = csv(&[
        row(3, 1, 0.5, "0.1"),
        String::new(),
        "2,3,5,0.25,0.1 0.2 0.3 0.4 0.5 0.6 0.7 0.8 0.9,1e-3 2.5 1000,0.1005\r".into(),
    ]);
    let rows = parse_results_csv(text.as_bytes(), Path::new("x.csv")).unwrap();
    assert_eq!(rows.len(), 2);
    assert_eq!((rows[0].line, rows[1].line), (2, 4));
    assert_eq!(rows[1].r[(0, 1)], 0.2);
    assert_eq!(rows[1].r[(1, 0)], 0.4);
    assert_eq!(rows[1].t_mm.as_slice(), [0.001, 2.5, 1000.0]);
    assert_eq!(rows[1].time_s, 0.1005);
    // No header: bop_toolkit reads the first line as a row.
    let bare = parse_results_csv(row(3, 1, 0.5, "-1").as_bytes(), Path::new("x.csv")).unwrap();
    assert_eq!((bare.len(), bare[0].line, bare[0].time_s), (1, 1, -1.0));
    // A header alone: no rows (bop_toolkit's checker calls this "Empty results").
    assert!(
        parse_results_csv(BOP19_HEADER.as_bytes(), Path::new("x.csv"))
            .unwrap()
            .is_empty()
    );
}

#[test]
fn a_bad_header_is_refused_naming_it() {
    assert_eq!(
        error("scene_id,im_id,obj_id,score,R,t\n"),
        "m_lmo-test.csv:1: the header is `scene_id,im_id,obj_id,score,R,t`, expected `scene_id,im_id,obj_id,score,R,t,time`"
    );
}

#[test]
fn rows_of_the_wrong_shape_are_refused_naming_the_line_and_field() {
    let eleven = format!("2,3,1,0.5,{R},10 20,0.1");
    let cases = [
        (eleven, "m_lmo-test.csv:3: t holds 2 numbers, expected 3"),
        (
            "2,3,1,0.5,1 0 0 0 1 0 0 0,10 20 30 40,0.1".to_string(),
            "m_lmo-test.csv:3: R holds 8 numbers, expected 9",
        ),
        (
            format!("2,3,1,0.5,{R},10 20 30"),
            "m_lmo-test.csv:3: has 6 comma-separated fields, expected 7 (scene_id,im_id,obj_id,score,R,t,time)",
        ),
        (
            format!("2,3,-1,0.5,{R},10 20 30,0.1"),
            "m_lmo-test.csv:3: obj_id `-1` is not an integer 0..=4294967295",
        ),
        (
            format!("2,3,1,high,{R},10 20 30,0.1"),
            "m_lmo-test.csv:3: score `high` is not a number",
        ),
        (
            format!("2,3,1,0.5,{R},10 nan 30,0.1"),
            "m_lmo-test.csv:3: t value 1 is NaN, expected a finite number",
        ),
        (
            format!("2,3,1,0.5,{R},10 20 30,inf"),
            "m_lmo-test.csv:3: time is inf, expected a finite number",
        ),
    ];
    for (bad, expected) in cases {
        assert_eq!(error(&csv(&[row(3, 5, 0.9, "0.1"), bad])), expected);
    }
}

#[test]
fn two_times_in_one_image_are_refused_naming_both_lines() {
    let text = csv(&[
        row(3, 1, 0.5, "0.1"),
        row(4, 1, 0.5, "7"),
        row(3, 5, 0.5, "0.1009"),
        row(3, 6, 0.5, "-1"),
        row(3, 8, 0.5, "0.2"),
    ]);
    assert_eq!(
        error(&text),
        "m_lmo-test.csv:6: time 0.2 s for scene 2 image 3 differs from 0.1 s on line 2; all estimates of an image share its time"
    );
}

#[test]
fn a_duplicate_row_is_refused_naming_both_lines() {
    let text = csv(&[
        row(3, 1, 0.5, "0.1"),
        row(3, 1, 0.75, "0.1"),
        row(3, 1, 0.5, "0.1"),
    ]);
    assert_eq!(
        error(&text),
        "m_lmo-test.csv:4: repeats the estimate on line 2"
    );
}

#[test]
fn unknown_objects_and_images_are_named_with_the_line() {
    let path = Path::new("m_lmo-test.csv");
    let rows = parse_results_csv(
        csv(&[
            row(3, 1, 0.5, "0.1"),
            row(3, 99, 0.5, "0.1"),
            row(4, 1, 0.5, "1"),
        ])
        .as_bytes(),
        path,
    )
    .unwrap();
    let objects: BTreeSet<u32> = [1, 5].into_iter().collect();
    let images: BTreeSet<(u32, u32)> = [(2, 3)].into_iter().collect();
    assert_eq!(
        message_naming(check_results_against(path, &rows, &objects, &images), path),
        "m_lmo-test.csv:3: object 99 is not one of the dataset's 2 objects"
    );
    assert_eq!(
        message_naming(
            check_results_against(path, &[rows[0].clone(), rows[2].clone()], &objects, &images),
            path
        ),
        "m_lmo-test.csv:4: scene 2 image 4 is not one of the dataset's 1 images"
    );
}

#[test]
fn a_file_on_disk_is_named_and_bytes_that_are_not_text_too() {
    let dir = tempfile::tempdir().unwrap();
    let path = write(
        dir.path(),
        "m_lmo-test.csv",
        b"scene_id,im_id,obj_id,score,R,t,time\n2,3,\xff\n",
    );
    assert_eq!(
        message_naming(read_results_csv(&path), &path),
        format!("{}:2: is not UTF-8 text", path.display())
    );
}
