//! MAT v5 writer round trips and reader errors on generated bad files.

use std::path::Path;

use ycb_data::Error;
use ycb_data::mat::{
    WriteOptions, encode_meta, parse_meta, read_meta, write_meta, write_meta_with,
};

use crate::common::synthetic_meta;

#[test]
fn round_trip_is_exact_compressed_and_not() {
    let dir = tempfile::tempdir().expect("tempdir");
    for n in [0, 1, 3] {
        let meta = synthetic_meta(n, Some((7, 5)));
        let compressed = dir.path().join(format!("c{n}-meta.mat"));
        let plain = dir.path().join(format!("p{n}-meta.mat"));
        write_meta(&compressed, &meta).expect("write compressed");
        write_meta_with(&plain, &meta, &WriteOptions::uncompressed()).expect("write plain");
        assert_eq!(
            read_meta(&compressed).expect("read compressed"),
            meta,
            "compressed, n = {n}"
        );
        assert_eq!(
            read_meta(&plain).expect("read plain"),
            meta,
            "plain, n = {n}"
        );
    }
}

#[test]
fn truncated_file_is_a_corrupt_error_naming_the_file() {
    let path = Path::new("cut-meta.mat");
    for compress in [true, false] {
        let bytes = encode_meta(&synthetic_meta(2, Some((4, 3))), &WriteOptions { compress })
            .expect("encode");
        for cut in [0, 100, 127, 130, bytes.len() / 2, bytes.len() - 3] {
            let err = parse_meta(&bytes[..cut], path).expect_err("a truncated file must not parse");
            let text = err.to_string();
            assert!(text.contains("cut-meta.mat"), "{text}");
            assert!(
                matches!(err, Error::MatCorrupt { .. } | Error::MissingField { .. }),
                "cut {cut}: {text}"
            );
        }
    }
}
