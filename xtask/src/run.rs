//! `cargo xtask train|eval|bench`: the CLI in a release build, with the project's run-folder conventions.
//!
//! Runs live in `runs/<name>/` (ignored by git): `train` writes checkpoints and logs there and
//! `eval` writes `runs/<name>/eval/`.

use crate::{cargo, project_root, run_checked};
use anyhow::Result;

/// Splits `--features X` off the front of the task's arguments.
pub(crate) fn split_features(args: &[String]) -> (Vec<String>, Vec<String>) {
    let mut features = Vec::new();
    let mut rest = Vec::new();
    let mut it = args.iter();
    while let Some(a) = it.next() {
        if a == "--features" {
            if let Some(f) = it.next() {
                features.push(f.clone());
            }
        } else {
            rest.push(a.clone());
        }
    }
    (features, rest)
}

/// `$CARGO run --release -p cli [--features ..] -- <sub> <args>`.
pub(crate) fn cli(sub: &str, args: &[String]) -> std::process::Command {
    let (features, rest) = split_features(args);
    let mut cmd = cargo();
    cmd.args(["run", "--quiet", "--release", "-p", "cli"]);
    for f in features {
        cmd.args(["--features", &f]);
    }
    cmd.arg("--").arg(sub).args(rest);
    cmd
}

fn has_flag(args: &[String], flag: &str) -> bool {
    args.iter()
        .any(|a| a == flag || a.starts_with(&format!("{flag}=")))
}

fn flag_value<'a>(args: &'a [String], flag: &str) -> Option<&'a str> {
    args.iter()
        .position(|a| a == flag)
        .and_then(|i| args.get(i + 1))
        .map(String::as_str)
}

pub(crate) fn train(args: &[String]) -> Result<()> {
    let mut args = args.to_vec();
    if !has_flag(&args, "--out") && !has_flag(&args, "--help") {
        let out = project_root().join("runs/train");
        eprintln!("xtask train: no --out given, using {}", out.display());
        args.extend(["--out".into(), out.display().to_string()]);
    }
    run_checked(cli("train", &args))
}

pub(crate) fn eval(args: &[String]) -> Result<()> {
    let mut args = args.to_vec();
    if !has_flag(&args, "--out") && !has_flag(&args, "--help") {
        let ckpt = flag_value(&args, "--checkpoint").map(String::from);
        let out = match ckpt {
            Some(c) => std::path::PathBuf::from(c).join("eval"),
            None => project_root().join("runs/eval"),
        };
        eprintln!("xtask eval: no --out given, using {}", out.display());
        args.extend(["--out".into(), out.display().to_string()]);
    }
    run_checked(cli("eval", &args))
}

pub(crate) fn bench(args: &[String]) -> Result<()> {
    run_checked(cli("bench", args))
}
