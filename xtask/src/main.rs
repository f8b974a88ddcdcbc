//! Project automation, run as `cargo xtask <task>` (see <https://github.com/matklad/cargo-xtask/>).
//!
//! xtask owns conventions (paths, release builds, run folders) and orchestrates cargo; it builds
//! nothing of ours itself and depends on no project crate.
#![allow(
    clippy::print_stdout,
    clippy::print_stderr,
    reason = "xtask is a user-facing printer"
)]

mod bench_torch;
mod ci;
mod cuda_bundle;
mod demo;
mod lmo;
mod reproduce;
mod run;
mod tidy;

use anyhow::{Result, bail};
use std::path::PathBuf;

const HELP: &str = "\
cargo xtask <task> [args]

tasks:
  ci                 fmt check, the test suite, clippy -D warnings, rustdoc -D warnings, tidy
  tidy               check the architecture invariants and file conventions only
  demo [--quick]     synthesize a small dataset, train the small preset on the CPU, evaluate it
                     next to the untrained model and print the AUC table (run folder: runs/demo)
  reproduce [--quick] train the small preset once per orientation loss on the demo's data, evaluate
                     each with the paper's aggregations and GT segmentation and write
                     docs/reproduction.md (28 min measured on 2 cores; --quick: a smoke run that
                     writes runs/reproduce/reproduction.md; --eval-only: evaluate the last run's
                     models again; --report-only: rewrite the document from its reports)
  lmo [--data-only]  rebuild the real-image model from ../shared/data/lmo-real (LMO_REAL_DIR): split
                     the photographs into blocks, render their masks, train, evaluate on the test
                     block (runs/lmo; docs/real-images.md)
  train [ARGS]       `convposecnn train` in a release build; default --out runs/<name>
  eval [ARGS]        `convposecnn eval` in a release build; default --out runs/<name>/eval
  bench [ARGS]       `convposecnn bench` in a release build
  bench-torch [ARGS] `convposecnn bench` and the PyTorch reference (xtask/torch) side by side;
                     needs python3 with torch (`pip install torch`)
  cuda-bundle        build the `cuda` CLI and GPU tests here (no GPU needed) and pack them with
                     xtask/cuda/device-check.sh for a GPU machine (cuda-bundle/)

Any task accepts --features cuda after the task name to build the CUDA variant.";

fn main() -> Result<()> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let Some((task, rest)) = args.split_first() else {
        println!("{HELP}");
        return Ok(());
    };
    match task.as_str() {
        "ci" => ci::run(),
        "tidy" => tidy::run(),
        "demo" => demo::run(rest),
        "reproduce" => reproduce::run(rest),
        "lmo" => lmo::run(rest),
        "train" => run::train(rest),
        "eval" => run::eval(rest),
        "bench" => run::bench(rest),
        "bench-torch" => bench_torch::run(rest),
        "cuda-bundle" => cuda_bundle::run(rest),
        "-h" | "--help" | "help" => {
            println!("{HELP}");
            Ok(())
        }
        other => bail!("unknown task `{other}`\n\n{HELP}"),
    }
}

/// The workspace root: the parent of xtask's manifest folder.
fn project_root() -> PathBuf {
    let dir = PathBuf::from(env!("CARGO_MANIFEST_DIR"));
    dir.parent().map(PathBuf::from).unwrap_or(dir)
}

/// The cargo that runs us, so that the pinned toolchain is used throughout.
fn cargo() -> std::process::Command {
    let cargo = std::env::var_os("CARGO").unwrap_or_else(|| "cargo".into());
    let mut cmd = std::process::Command::new(cargo);
    cmd.current_dir(project_root());
    cmd
}

/// Runs `cmd`, echoing it first, and fails with its exit status.
fn run_checked(mut cmd: std::process::Command) -> Result<()> {
    eprintln!("$ {}", describe(&cmd));
    let status = cmd.status()?;
    if !status.success() {
        bail!("`{}` failed with {status}", describe(&cmd));
    }
    Ok(())
}

fn describe(cmd: &std::process::Command) -> String {
    let mut s = cmd.get_program().to_string_lossy().into_owned();
    for a in cmd.get_args() {
        s.push(' ');
        s.push_str(&a.to_string_lossy());
    }
    s
}
