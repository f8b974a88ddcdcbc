//! Bounded reads: files beyond their kind's limit, and endless streams, are refused at the limit.

use bop_data::files::{MAX_LIST_JSON_BYTES, MAX_PLY_BYTES, MAX_RESULTS_CSV_BYTES};
use bop_data::{read_ply, read_results_csv, read_targets};

use crate::common::message_naming;

#[test]
fn files_one_byte_beyond_their_limit_are_refused_unread() {
    let dir = tempfile::tempdir().unwrap();
    // Sparse files: their length refuses them before a byte is read.
    let ply = dir.path().join("obj_000001.ply");
    std::fs::File::create(&ply)
        .unwrap()
        .set_len(MAX_PLY_BYTES + 1)
        .unwrap();
    assert_eq!(
        message_naming(read_ply(&ply), &ply),
        format!(
            "{}: larger than 1024 MiB, the most a PLY mesh may hold",
            ply.display()
        )
    );
    let csv = dir.path().join("m_lmo-test.csv");
    std::fs::File::create(&csv)
        .unwrap()
        .set_len(MAX_RESULTS_CSV_BYTES + 1)
        .unwrap();
    assert_eq!(
        message_naming(read_results_csv(&csv), &csv),
        format!(
            "{}: larger than 1024 MiB, the most a BOP19 result file may hold",
            csv.display()
        )
    );
}

#[cfg(unix)]
#[test]
fn a_file_linked_to_an_endless_stream_is_refused_at_its_limit() {
    let dir = tempfile::tempdir().unwrap();
    let targets = dir.path().join("test_targets_bop19.json");
    std::os::unix::fs::symlink("/dev/zero", &targets).unwrap();
    let message = message_naming(read_targets(&targets), &targets);
    assert_eq!(
        message,
        format!(
            "{}: larger than {} MiB, the most a targets file may hold",
            targets.display(),
            MAX_LIST_JSON_BYTES >> 20
        )
    );
}
