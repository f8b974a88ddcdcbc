//! `cargo xtask bench-torch`: `convposecnn bench` and the PyTorch reference of the same network,
//! run alternately on this machine, and a table of their forward and training-step times.
//!
//! The reference is `xtask/torch/convposecnn_torch.py`; it needs `python3` with `torch`, which
//! CI does not install. Runs alternate (candle, torch, candle, torch, …) so that load on a shared
//! machine affects both sides alike; each side's figure is the median over its runs of the
//! per-run medians. Peak memory is each process's peak resident set (forward passes and
//! training steps), the largest over the runs.

use crate::{cargo, describe, project_root, run_checked};
use anyhow::{Context, Result, bail};
use serde_json::Value;
use std::path::PathBuf;
use std::process::Command;

const USAGE: &str = "\
cargo xtask bench-torch [--rounds N] [--iters N] [--only full|small]

  --rounds N   runs of each side per configuration, alternating (default 2)
  --iters N    timed forward passes and training steps per run, after one warm-up (default 3)
  --only P     measure only `full` (640x480) or only `small` (160x128)

Environment: PYTHON (default python3) runs xtask/torch/convposecnn_torch.py.";

/// One compared configuration: the preset (same name in the CLI and the script) and input size.
struct Case {
    preset: &'static str,
    width: u32,
    height: u32,
}

const CASES: [Case; 2] = [
    Case {
        preset: "full",
        width: 640,
        height: 480,
    },
    Case {
        preset: "small",
        width: 160,
        height: 128,
    },
];

/// Images per training step on both sides.
const BATCH: u32 = 2;

/// Median forward and training-step seconds of one side, and its process's peak memory.
#[derive(Debug, Clone, Copy)]
struct Timing {
    forward_s: f64,
    train_step_s: f64,
    peak_rss_mib: f64,
}

struct Options {
    rounds: usize,
    iters: u32,
    only: Option<String>,
}

fn parse(args: &[String]) -> Result<Options> {
    let mut opts = Options {
        rounds: 2,
        iters: 3,
        only: None,
    };
    let mut it = args.iter();
    while let Some(a) = it.next() {
        let mut value = || {
            it.next()
                .with_context(|| format!("{a} needs a value\n\n{USAGE}"))
        };
        match a.as_str() {
            "--rounds" => opts.rounds = value()?.parse().context("--rounds")?,
            "--iters" => opts.iters = value()?.parse().context("--iters")?,
            "--only" => opts.only = Some(value()?.clone()),
            "-h" | "--help" => {
                println!("{USAGE}");
                std::process::exit(0);
            }
            other => bail!("unknown argument `{other}`\n\n{USAGE}"),
        }
    }
    if opts.rounds == 0 || opts.iters == 0 {
        bail!("--rounds and --iters must be at least 1");
    }
    if let Some(only) = &opts.only
        && !CASES.iter().any(|c| c.preset == only)
    {
        bail!("--only takes `full` or `small`, got `{only}`");
    }
    Ok(opts)
}

fn python() -> String {
    std::env::var("PYTHON").unwrap_or_else(|_| "python3".into())
}

/// Fails with an install hint unless `python3 -c "import torch"` works.
fn check_torch() -> Result<()> {
    let py = python();
    let out = Command::new(&py)
        .args(["-c", "import torch; print(torch.__version__)"])
        .output();
    match out {
        Err(e) => bail!(
            "`{py}` could not be started ({e}); bench-torch needs Python 3 with PyTorch \
             (install Python 3, then `pip install torch`)"
        ),
        Ok(o) if !o.status.success() => bail!(
            "`{py}` cannot import torch; install it with `pip install torch`\n{}",
            String::from_utf8_lossy(&o.stderr).trim()
        ),
        Ok(o) => {
            eprintln!(
                "bench-torch: {py} with torch {}",
                String::from_utf8_lossy(&o.stdout).trim()
            );
            Ok(())
        }
    }
}

/// The release CLI that `cargo build --release -p cli` leaves.
fn cli_binary() -> PathBuf {
    let target = std::env::var_os("CARGO_TARGET_DIR")
        .map(PathBuf::from)
        .unwrap_or_else(|| project_root().join("target"));
    target.join("release").join("convposecnn")
}

/// Runs `cmd`, returning the JSON object on the last line of its standard output.
fn json_of(mut cmd: Command) -> Result<Value> {
    eprintln!("$ {}", describe(&cmd));
    let out = cmd
        .output()
        .with_context(|| format!("starting `{}`", describe(&cmd)))?;
    if !out.status.success() {
        bail!(
            "`{}` failed with {}\n{}",
            describe(&cmd),
            out.status,
            String::from_utf8_lossy(&out.stderr).trim()
        );
    }
    let stdout = String::from_utf8_lossy(&out.stdout);
    let line = stdout.lines().rev().find(|l| l.starts_with('{'));
    let line = line.with_context(|| format!("`{}` printed no JSON:\n{stdout}", describe(&cmd)))?;
    serde_json::from_str(line).with_context(|| format!("parsing `{line}`"))
}

fn seconds(v: &Value, key: &str) -> Result<f64> {
    v[key]
        .as_f64()
        .with_context(|| format!("no number `{key}` in {v}"))
}

fn candle_run(case: &Case, iters: u32) -> Result<Timing> {
    let mut cmd = Command::new(cli_binary());
    let (w, h, n) = (
        case.width.to_string(),
        case.height.to_string(),
        iters.to_string(),
    );
    cmd.args(["bench", "--json", "--preset", case.preset, "--agg", "naive"])
        .args(["--width", &w, "--height", &h, "--batch", &BATCH.to_string()])
        .args(["--frames", &n, "--train-iters", &n]);
    let v = json_of(cmd)?;
    Ok(Timing {
        forward_s: seconds(&v, "network_forward_s")?,
        train_step_s: seconds(&v, "train_step_s")?,
        peak_rss_mib: seconds(&v, "peak_rss_mib")?,
    })
}

fn torch_run(case: &Case, iters: u32) -> Result<Timing> {
    let mut cmd = Command::new(python());
    let script = project_root().join("xtask/torch/convposecnn_torch.py");
    let (w, h, n) = (
        case.width.to_string(),
        case.height.to_string(),
        iters.to_string(),
    );
    cmd.arg(script)
        .args(["--preset", case.preset, "--width", &w, "--height", &h])
        .args([
            "--batch",
            &BATCH.to_string(),
            "--frames",
            &n,
            "--train-iters",
            &n,
        ]);
    let v = json_of(cmd)?;
    Ok(Timing {
        forward_s: seconds(&v, "forward_s")?,
        train_step_s: seconds(&v, "train_step_s")?,
        peak_rss_mib: seconds(&v, "peak_rss_mib")?,
    })
}

fn median(mut xs: Vec<f64>) -> f64 {
    xs.sort_by(f64::total_cmp);
    let n = xs.len();
    if n % 2 == 1 {
        xs[n / 2]
    } else {
        (xs[n / 2 - 1] + xs[n / 2]) / 2.0
    }
}

fn combine(runs: &[Timing]) -> Timing {
    Timing {
        forward_s: median(runs.iter().map(|t| t.forward_s).collect()),
        train_step_s: median(runs.iter().map(|t| t.train_step_s).collect()),
        peak_rss_mib: runs.iter().map(|t| t.peak_rss_mib).fold(0.0, f64::max),
    }
}

/// The 1-, 5- and 15-minute load averages, where the system reports them.
fn load_average() -> String {
    std::fs::read_to_string("/proc/loadavg")
        .map(|s| s.split_whitespace().take(3).collect::<Vec<_>>().join(" "))
        .unwrap_or_else(|_| "unknown".into())
}

pub(crate) fn run(args: &[String]) -> Result<()> {
    let opts = parse(args)?;
    check_torch()?;
    let mut build = cargo();
    build.args(["build", "--release", "-p", "cli"]);
    run_checked(build)?;
    let load_before = load_average();
    let mut rows = Vec::new();
    for case in CASES
        .iter()
        .filter(|c| opts.only.as_deref().is_none_or(|o| o == c.preset))
    {
        let (mut candle, mut torch) = (Vec::new(), Vec::new());
        for _ in 0..opts.rounds {
            candle.push(candle_run(case, opts.iters)?);
            torch.push(torch_run(case, opts.iters)?);
        }
        rows.push((case, combine(&candle), combine(&torch)));
    }
    println!(
        "load average before: {load_before}; after: {}",
        load_average()
    );
    println!(
        "| preset @ WxH | forward candle s | forward torch s | ratio | \
         train step (batch {BATCH}) candle s | torch s | ratio | peak memory candle MiB | torch MiB |"
    );
    println!("|---|---:|---:|---:|---:|---:|---:|---:|---:|");
    for (case, c, t) in rows {
        println!(
            "| {} @ {}x{} | {:.3} | {:.3} | {:.2} | {:.3} | {:.3} | {:.2} | {:.0} | {:.0} |",
            case.preset,
            case.width,
            case.height,
            c.forward_s,
            t.forward_s,
            c.forward_s / t.forward_s,
            c.train_step_s,
            t.train_step_s,
            c.train_step_s / t.train_step_s,
            c.peak_rss_mib,
            t.peak_rss_mib
        );
    }
    Ok(())
}
