//! `--distributed mpi`: two MPI processes at batch 1 each train the run one process trains at
//! batch 2, and evaluate to the same report; bad launches fail cleanly.
//!
//! The MPI tests need a binary built with the `mpi` feature and `mpirun` on the PATH
//! (`cargo test -p cli --features mpi --test tests distributed`; `cargo xtask ci` runs them when
//! `.ci/run` finds `mpirun`, the MPI headers and libclang); elsewhere they print why they skip.

use crate::common::{
    Safetensors, arg, assert_clean_failure, json, run_ok, small_dataset, strs, train_small_args,
};
use std::path::Path;
use std::process::{Command, Output};

/// Relative tolerance of every compared loss, norm and tensor.
const TOLERANCE: f64 = 1e-5;

/// Says why a test skips.
fn skip(why: &str) {
    #[allow(clippy::print_stderr, reason = "a skipped test must say why")]
    {
        eprintln!("{why}");
    }
}

/// Why the MPI tests cannot run here, if they cannot.
fn mpi_unavailable() -> Option<&'static str> {
    if !cfg!(feature = "mpi") {
        return Some("the binary is built without the `mpi` feature");
    }
    let found = Command::new("mpirun")
        .arg("--version")
        .output()
        .is_ok_and(|o| o.status.success());
    (!found).then_some("`mpirun` is not on the PATH (Debian: apt-get install openmpi-bin)")
}

/// `mpirun -np <processes> convposecnn <args>`, allowed to run as root and to place more processes
/// than cores (Open MPI's flags, which this machine's CI needs).
fn mpirun(processes: usize, args: &[&str]) -> Output {
    let version = Command::new("mpirun")
        .arg("--version")
        .output()
        .map(|o| String::from_utf8_lossy(&o.stdout).into_owned())
        .unwrap_or_default();
    let mut command = Command::new("mpirun");
    if version.contains("Open MPI") || version.contains("OpenRTE") {
        command
            .args(["--oversubscribe", "--mca", "btl", "self,vader"])
            .env("OMPI_ALLOW_RUN_AS_ROOT", "1")
            .env("OMPI_ALLOW_RUN_AS_ROOT_CONFIRM", "1")
            // Containers often forbid the cross-memory attach that Open MPI tries first.
            .env("OMPI_MCA_btl_vader_single_copy_mechanism", "none");
    }
    command
        .args(["-np", &processes.to_string()])
        .arg(env!("CARGO_BIN_EXE_convposecnn"))
        .args(args)
        .output()
        .expect("mpirun starts")
}

fn mpirun_ok(processes: usize, args: &[&str]) -> String {
    let out = mpirun(processes, args);
    assert!(
        out.status.success(),
        "mpirun -np {processes} convposecnn {args:?} failed: {}\n{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8_lossy(&out.stdout).into_owned()
}

/// Fails unless `a` and `b` agree within [`TOLERANCE`] of the larger magnitude.
fn assert_close(what: &str, a: f64, b: f64) {
    let scale = a.abs().max(b.abs()).max(f64::MIN_POSITIVE);
    assert!(
        (a - b).abs() <= TOLERANCE * scale,
        "{what}: {a} vs {b} (relative difference {:e})",
        (a - b).abs() / scale
    );
}

/// The logged training lines of a run: step, loss, seg, vertex, rot, grad_norm.
fn train_lines(run: &Path) -> Vec<serde_json::Value> {
    std::fs::read_to_string(run.join("train.jsonl"))
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str::<serde_json::Value>(l).unwrap())
        .filter(|v| v["kind"] == "train")
        .collect()
}

/// Every f32 tensor of a safetensors file, by name.
fn tensors(path: &Path) -> std::collections::BTreeMap<String, Vec<f32>> {
    let file = Safetensors::read(path);
    file.header
        .iter()
        .filter(|(name, _)| name.as_str() != "__metadata__")
        .filter(|(_, info)| info["dtype"] == "F32")
        .map(|(name, info)| {
            let offsets = &info["data_offsets"];
            let (start, end) = (
                offsets[0].as_u64().unwrap() as usize,
                offsets[1].as_u64().unwrap() as usize,
            );
            let values = file.data[start..end]
                .chunks_exact(4)
                .map(|c| f32::from_le_bytes(c.try_into().unwrap()))
                .collect();
            (name.clone(), values)
        })
        .collect()
}

#[test]
fn two_processes_at_batch_one_train_the_run_of_one_at_batch_two() {
    if let Some(reason) = mpi_unavailable() {
        skip(&format!("skipping the two-process training test: {reason}"));
        return;
    }
    let data = small_dataset();
    let tmp = tempfile::tempdir().unwrap();
    let (one, two) = (tmp.path().join("one"), tmp.path().join("two"));
    // Warm-up and clipping on, so that both see the summed gradients.
    let extra = [
        "--batch",
        "2",
        "--downsample",
        "2",
        "--warmup-steps",
        "2",
        "--max-grad-norm",
        "5",
    ];
    let single = train_small_args(data, &one, "4", &extra);
    run_ok(&strs(&single));
    let mut distributed = train_small_args(data, &two, "4", &extra);
    distributed.extend(["--distributed".to_string(), "mpi".to_string()]);
    let stdout = mpirun_ok(2, &strs(&distributed));
    assert!(
        stdout.contains("2 processes; weights and momentum bit-identical on every rank"),
        "{stdout}"
    );
    assert_eq!(json(&two.join("run.json"))["world_size"], 2);
    assert_eq!(json(&one.join("run.json"))["world_size"], 1);

    let (a, b) = (train_lines(&one), train_lines(&two));
    assert_eq!(a.len(), 4);
    assert_eq!(a.len(), b.len());
    for (la, lb) in a.iter().zip(&b) {
        assert_eq!(la["step"], lb["step"]);
        for key in ["loss", "seg", "vertex", "rot", "grad_norm", "lr"] {
            let what = format!("step {} {key}", la["step"]);
            assert_close(&what, la[key].as_f64().unwrap(), lb[key].as_f64().unwrap());
        }
    }
    let (ta, tb) = (
        tensors(&one.join("checkpoint.safetensors")),
        tensors(&two.join("checkpoint.safetensors")),
    );
    assert_eq!(ta.keys().collect::<Vec<_>>(), tb.keys().collect::<Vec<_>>());
    assert!(
        ta.keys()
            .any(|k| k.contains("momentum") || k.contains("velocity"))
    );
    for (name, va) in &ta {
        let vb = &tb[name];
        // Relative to the tensor's largest magnitude: elements near 0 have no relative precision.
        let scale = va
            .iter()
            .fold(0f32, |m, v| m.max(v.abs()))
            .max(f32::MIN_POSITIVE);
        let worst = va
            .iter()
            .zip(vb)
            .map(|(x, y)| (x - y).abs())
            .fold(0f32, f32::max);
        assert!(
            f64::from(worst) <= TOLERANCE * f64::from(scale),
            "{name}: largest difference {worst:e} against magnitude {scale:e}"
        );
    }

    // The two-process run resumes in one process, and continues as the one-process run does.
    let more = train_small_args(data, &two, "5", &["--resume"]);
    run_ok(&strs(&more));
    let more = train_small_args(data, &one, "5", &["--resume"]);
    run_ok(&strs(&more));
    let (a, b) = (train_lines(&one), train_lines(&two));
    assert_close(
        "step 5 loss after resuming",
        a[4]["loss"].as_f64().unwrap(),
        b[4]["loss"].as_f64().unwrap(),
    );
}

#[test]
fn two_processes_evaluate_to_the_report_of_one() {
    if let Some(reason) = mpi_unavailable() {
        skip(&format!(
            "skipping the two-process evaluation test: {reason}"
        ));
        return;
    }
    let data = small_dataset();
    let tmp = tempfile::tempdir().unwrap();
    let run = tmp.path().join("run");
    run_ok(&strs(&train_small_args(
        data,
        &run,
        "1",
        &["--downsample", "2"],
    )));
    let eval = |out: &Path| -> Vec<String> {
        [
            "eval",
            "--data",
            arg(data),
            "--checkpoint",
            arg(&run),
            "--agg",
            "markley,wransac(0.2)",
            "--max-frames",
            "5",
            "--no-timings",
            "--out",
            arg(out),
        ]
        .map(String::from)
        .to_vec()
    };
    let (one, two) = (tmp.path().join("one"), tmp.path().join("two"));
    run_ok(&strs(&eval(&one)));
    let mut args = eval(&two);
    args.extend(["--distributed".to_string(), "mpi".to_string()]);
    mpirun_ok(2, &strs(&args));
    assert_eq!(
        json(&one.join("report.json")),
        json(&two.join("report.json"))
    );
    let csv = |dir: &Path| {
        let name = std::fs::read_dir(dir)
            .unwrap()
            .filter_map(|e| e.ok())
            .map(|e| e.path())
            .find(|p| p.extension().is_some_and(|e| e == "csv") && p != &dir.join("curves.csv"))
            .expect("a BOP CSV");
        std::fs::read(name).unwrap()
    };
    assert_eq!(csv(&one), csv(&two));
}

#[test]
fn bad_distributed_launches_fail_naming_the_value() {
    let data = small_dataset();
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("run");
    let mut args = train_small_args(data, &out, "1", &["--batch", "3"]);
    args.extend(["--distributed".to_string(), "mpi".to_string()]);
    if !cfg!(feature = "mpi") {
        assert_clean_failure(&strs(&args), &["--distributed `mpi`", "--features mpi"]);
        return;
    }
    if let Some(reason) = mpi_unavailable() {
        skip(&format!(
            "skipping the bad-launch tests under mpirun: {reason}"
        ));
        return;
    }
    for (batch, needles) in [
        ("3", ["invalid batch `3`", "multiple of 2"]),
        ("1", ["invalid batch `1`", "2 processes"]),
    ] {
        let mut args = train_small_args(data, &out, "1", &["--batch", batch]);
        args.extend(["--distributed".to_string(), "mpi".to_string()]);
        let result = mpirun(2, &strs(&args));
        let stderr = String::from_utf8_lossy(&result.stderr);
        assert!(!result.status.success(), "batch {batch} over 2: {stderr}");
        assert!(!stderr.contains("panicked"), "{stderr}");
        for needle in needles {
            assert!(stderr.contains(needle), "`{needle}` not in {stderr}");
        }
        assert!(!out.join("run.json").exists());
    }

    // A run from before per-image dropout keying (no `sampler_version`) resumes in one process
    // only.
    run_ok(&strs(&train_small_args(data, &out, "1", &["--batch", "2"])));
    let mut config = json(&out.join("run.json"));
    let fields = config.as_object_mut().expect("run.json is an object");
    fields.remove("sampler_version");
    fields.remove("world_size");
    std::fs::write(out.join("run.json"), config.to_string()).unwrap();
    let mut resume = train_small_args(data, &out, "2", &["--resume"]);
    resume.extend(["--distributed".to_string(), "mpi".to_string()]);
    let result = mpirun(2, &strs(&resume));
    let stderr = String::from_utf8_lossy(&result.stderr);
    assert!(!result.status.success(), "{stderr}");
    assert!(
        stderr.contains("sampler version 1") && stderr.contains("without --distributed"),
        "{stderr}"
    );
    run_ok(&strs(&train_small_args(data, &out, "2", &["--resume"])));
}
