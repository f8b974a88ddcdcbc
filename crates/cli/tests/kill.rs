//! `kill -9` during training, checkpoint writes included, then `--resume`: training continues from the
//! last complete checkpoint and reproduces an uninterrupted run's losses step for step.

use crate::common::{arg, run_ok, small_dataset};
use serde_json::Value;
use std::path::Path;
use std::time::{Duration, Instant};

const ITERS: &str = "10";

fn args<'a>(data: &'a Path, out: &'a Path) -> Vec<&'a str> {
    vec![
        "train",
        "--data",
        arg(data),
        "--out",
        arg(out),
        "--iters",
        ITERS,
        "--val-every",
        "100",
        "--checkpoint-every",
        "1",
        "--seed",
        "11",
    ]
}

/// Every `(step, loss)` the run folder's log holds, in order (a killed run may log a step twice).
fn logged_losses(run: &Path) -> Vec<(u64, f64)> {
    std::fs::read_to_string(run.join("train.jsonl"))
        .unwrap_or_default()
        .lines()
        .filter_map(|l| serde_json::from_str::<Value>(l).ok())
        .filter(|v| v["kind"] == "train")
        .map(|v| (v["step"].as_u64().unwrap(), v["loss"].as_f64().unwrap()))
        .collect()
}

#[test]
fn sigkill_then_resume_reproduces_the_uninterrupted_losses() {
    if !crate::common::run_slow_tests("sigkill_then_resume_reproduces_the_uninterrupted_losses") {
        return;
    }
    let data = small_dataset();
    let tmp = tempfile::tempdir().unwrap();
    let straight = tmp.path().join("straight");
    run_ok(&args(data, &straight));
    let expected: std::collections::BTreeMap<u64, f64> =
        logged_losses(&straight).into_iter().collect();
    assert_eq!(expected.len(), 10);

    let killed = tmp.path().join("killed");
    let mut child = std::process::Command::new(env!("CARGO_BIN_EXE_convposecnn"))
        .args(args(data, &killed))
        .stderr(std::process::Stdio::null())
        .spawn()
        .expect("the binary starts");
    // Kill with SIGKILL once a few steps (and so a few checkpoint writes) have happened.
    let deadline = Instant::now() + Duration::from_secs(300);
    while logged_losses(&killed).len() < 4 && Instant::now() < deadline {
        std::thread::sleep(Duration::from_millis(20));
    }
    child.kill().expect("SIGKILL is delivered");
    let status = child.wait().unwrap();
    assert!(!status.success(), "the run was killed before finishing");
    let before = logged_losses(&killed);
    assert!(
        before.len() >= 4 && before.len() < 10,
        "killed after {} steps",
        before.len()
    );

    let mut resume = args(data, &killed);
    resume.push("--resume");
    run_ok(&resume);
    let after = logged_losses(&killed);
    let steps: std::collections::BTreeSet<u64> = after.iter().map(|(s, _)| *s).collect();
    assert_eq!(steps.len(), 10, "every step ran: {after:?}");
    for (step, loss) in after {
        assert_eq!(
            loss, expected[&step],
            "step {step}: the resumed run diverged"
        );
    }
    // No temporary file of an interrupted write is left where a later run could mistake it for a result.
    for entry in std::fs::read_dir(&killed).unwrap().flatten() {
        let name = entry.file_name().to_string_lossy().into_owned();
        assert!(!name.contains(".tmp"), "leftover {name}");
    }
}
