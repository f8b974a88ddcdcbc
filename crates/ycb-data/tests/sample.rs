//! The real sample frame must read exactly as scipy and PIL read it (`expected-000001.json`).

use serde_json::Value;
use ycb_data::mat::read_meta;

use crate::common::sample_dir;

fn expected(dir: &std::path::Path) -> Value {
    let text = std::fs::read_to_string(dir.join("expected-000001.json"))
        .expect("expected-000001.json is readable");
    serde_json::from_str(&text).expect("expected-000001.json is JSON")
}

fn numbers(v: &Value) -> Vec<f64> {
    v.as_array()
        .expect("an array")
        .iter()
        .map(|x| x.as_f64().expect("a number"))
        .collect()
}

fn shape(v: &Value) -> Vec<usize> {
    v["shape"]
        .as_array()
        .expect("a shape")
        .iter()
        .map(|x| x.as_u64().expect("a dim") as usize)
        .collect()
}

fn assert_close(found: &[f64], want: &[f64], what: &str) {
    assert_eq!(found.len(), want.len(), "{what}: length");
    for (i, (f, w)) in found.iter().zip(want).enumerate() {
        assert!((f - w).abs() <= 1e-12, "{what}[{i}]: {f} vs {w}");
    }
}

#[test]
fn meta_matches_scipy() {
    let Some(dir) = sample_dir("meta_matches_scipy") else {
        return;
    };
    let want = expected(&dir);
    let file = read_meta(&dir.join("data/0000/000001-meta.mat")).expect("the sample meta reads");
    let meta = &file.frame;

    let cls: Vec<f64> = meta.cls_indexes.iter().map(|c| f64::from(c.0)).collect();
    assert_eq!(cls, numbers(&want["cls_indexes"]["values_column_major"]));
    assert_eq!(shape(&want["cls_indexes"]), vec![cls.len(), 1]);
    assert_eq!(
        file.factor_depth,
        numbers(&want["factor_depth"]["values_column_major"])[0]
    );

    assert_close(
        meta.intrinsic_matrix.as_slice(),
        &numbers(&want["intrinsic_matrix"]["values_column_major"]),
        "K",
    );
    let rt = file
        .rotation_translation_matrix
        .expect("the real meta has a camera pose");
    assert_close(
        rt.as_slice(),
        &numbers(&want["rotation_translation_matrix"]["values_column_major"]),
        "RT",
    );

    assert_eq!(shape(&want["poses"]), vec![3, 4, meta.poses.len()]);
    let poses: Vec<f64> = meta
        .poses
        .iter()
        .flat_map(|p| p.as_slice().to_vec())
        .collect();
    assert_close(
        &poses,
        &numbers(&want["poses"]["values_column_major"]),
        "poses",
    );

    let n = meta.center.len();
    let center: Vec<f64> = (0..2)
        .flat_map(|a| meta.center.iter().map(move |c| c[a]))
        .collect();
    assert_eq!(shape(&want["center"]), vec![n, 2]);
    assert_close(
        &center,
        &numbers(&want["center"]["values_column_major"]),
        "center",
    );

    let vm = file.vertmap.as_ref().expect("the real meta has a vertmap");
    assert_eq!(shape(&want["vertmap"]), vec![vm.height, vm.width, 3]);
    let sum: f64 = vm.data.iter().map(|v| f64::from(*v)).sum();
    let abs_sum: f64 = vm.data.iter().map(|v| f64::from(v.abs())).sum();
    // Sums of 921,600 float32 values in a different order agree to about 1e-9 relative.
    assert!(
        (sum - want["vertmap"]["sum"].as_f64().expect("sum")).abs() < 1e-6,
        "vertmap sum {sum}"
    );
    assert!(
        (abs_sum - want["vertmap"]["abs_sum"].as_f64().expect("abs_sum")).abs() < 1e-6,
        "vertmap abs sum {abs_sum}"
    );
    for sample in want["vertmap"]["samples"].as_array().expect("samples") {
        let (v, u) = (
            sample["row"].as_u64().expect("row") as usize,
            sample["col"].as_u64().expect("col") as usize,
        );
        let found: Vec<f64> = vm
            .at(u, v)
            .expect("inside")
            .iter()
            .map(|x| f64::from(*x))
            .collect();
        assert_close(&found, &numbers(&sample["value"]), "vertmap sample");
    }
}
