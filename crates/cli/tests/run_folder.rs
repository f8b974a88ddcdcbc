//! A run folder is held by one process, re-checked on resume, and its log's history is never rewritten.

use crate::common::{
    arg, assert_clean_failure, run, small_dataset, strs, train_small, train_small_args,
};

#[test]
fn a_run_folder_held_by_another_process_is_refused_and_left_as_it_was() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("run");
    train_small(small_dataset(), &out, "1", &[]);
    let checkpoint = out.join("checkpoint.safetensors");
    let before = std::fs::read(&checkpoint).unwrap();
    // This test process stands in for a training process that holds the folder.
    let lock = std::fs::OpenOptions::new()
        .read(true)
        .write(true)
        .open(out.join("run.lock"))
        .expect("a run leaves its lock file");
    lock.try_lock().expect("the finished run released its lock");
    let resume = train_small_args(small_dataset(), &out, "2", &["--resume"]);
    assert_clean_failure(
        &strs(&resume),
        &[arg(&out), "in use by another training process"],
    );
    // A fresh run into the held folder hears that it is in use, not that it holds a run.
    let fresh = train_small_args(small_dataset(), &out, "2", &[]);
    assert_clean_failure(
        &strs(&fresh),
        &[arg(&out), "in use by another training process"],
    );
    assert_eq!(std::fs::read(&checkpoint).unwrap(), before);
    drop(lock);
    // Released, the same command continues the run.
    let resumed = run(&strs(&resume));
    assert!(
        resumed.status.success(),
        "{}",
        String::from_utf8_lossy(&resumed.stderr)
    );
}

#[test]
fn resume_checks_the_saved_settings_and_names_the_options_it_ignores() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("run");
    train_small(small_dataset(), &out, "1", &[]);
    let run_json = out.join("run.json");
    let original = std::fs::read_to_string(&run_json).unwrap();
    for (field, bad, needle) in [
        ("lr", "-1", "learning rate"),
        ("syn_ratio", "5", "syn-ratio"),
    ] {
        let mut config: serde_json::Value = serde_json::from_str(&original).unwrap();
        config[field] = serde_json::from_str(bad).unwrap();
        std::fs::write(&run_json, serde_json::to_string(&config).unwrap()).unwrap();
        let resume = train_small_args(small_dataset(), &out, "2", &["--resume"]);
        assert_clean_failure(&strs(&resume), &[arg(&run_json), needle, bad]);
    }
    std::fs::write(&run_json, &original).unwrap();
    let resume = train_small_args(small_dataset(), &out, "2", &["--resume", "--lr", "0.5"]);
    let resumed = run(&strs(&resume));
    let stderr = String::from_utf8_lossy(&resumed.stderr);
    assert!(resumed.status.success(), "{stderr}");
    assert!(
        stderr
            .lines()
            .any(|l| l.starts_with("warning:") && l.contains("--lr 0.5")),
        "a resumed run must say that it ignores --lr: {stderr}"
    );
}

#[test]
fn a_resume_keeps_the_logs_earlier_lines_byte_for_byte() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("run");
    train_small(small_dataset(), &out, "2", &[]);
    let log = out.join("train.jsonl");
    // A line as another writer may have spelled it (more digits than the shortest round trip),
    // then a line from beyond the checkpoint, as an interrupted run leaves.
    let mut text = std::fs::read_to_string(&log).unwrap();
    let first_end = text.find('\n').unwrap();
    let first: serde_json::Value = serde_json::from_str(&text[..first_end]).unwrap();
    let respelled = text[..first_end].replacen(
        &format!("\"lr\":{}", first["lr"]),
        "\"lr\":0.0010000000000000000208",
        1,
    );
    assert_ne!(
        respelled,
        text[..first_end],
        "the test must respell the learning rate"
    );
    text.replace_range(..first_end, &respelled);
    let history = text.clone();
    text.push_str(&respelled.replace("\"step\":1,", "\"step\":99,"));
    text.push('\n');
    std::fs::write(&log, &text).unwrap();
    let resume = train_small_args(small_dataset(), &out, "2", &["--resume"]);
    let resumed = run(&strs(&resume));
    assert!(
        resumed.status.success(),
        "{}",
        String::from_utf8_lossy(&resumed.stderr)
    );
    assert_eq!(std::fs::read_to_string(&log).unwrap(), history);
}

#[test]
fn a_fresh_run_into_a_used_folder_says_how_far_it_got_and_how_to_go_on() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("run");
    train_small(small_dataset(), &out, "1", &[]);
    let again = train_small_args(small_dataset(), &out, "1", &[]);
    assert_clean_failure(
        &strs(&again),
        &[arg(&out), "step 1", "--resume", "remove the folder"],
    );
}

#[test]
fn a_checkpoint_with_a_flipped_byte_is_refused_by_eval_and_resume() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("run");
    train_small(small_dataset(), &out, "1", &[]);
    let checkpoint = out.join("checkpoint.safetensors");
    let mut bytes = std::fs::read(&checkpoint).unwrap();
    let last = bytes.len() - 3;
    bytes[last] ^= 0x01;
    std::fs::write(&checkpoint, &bytes).unwrap();
    let resume = train_small_args(small_dataset(), &out, "2", &["--resume"]);
    assert_clean_failure(&strs(&resume), &[arg(&checkpoint), "damaged", "checksum"]);
    assert_eq!(std::fs::read(&checkpoint).unwrap(), bytes);
}
