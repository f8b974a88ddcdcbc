//! `cargo xtask demo`: the README's main job, end to end on generated data.
//!
//! Synthesizes a small dataset, evaluates the untrained small model, trains it on the CPU,
//! evaluates it again on the held-out keyframes and prints both AUC tables side by side.

use crate::run::cli;
use anyhow::Result;

/// Subcommands the demo needs from the CLI.
const NEEDED: [&str; 3] = ["synth", "train", "eval"];

pub(crate) fn run(_args: &[String]) -> Result<()> {
    let mut missing = Vec::new();
    for sub in NEEDED {
        let out = cli(sub, &["--help".to_string()]).output()?;
        if !out.status.success() {
            missing.push(sub);
        }
    }
    if !missing.is_empty() {
        eprintln!(
            "xtask demo: the CLI does not provide `{}` yet, so the demo cannot run; nothing was trained or evaluated",
            missing.join("`, `")
        );
        return Ok(());
    }
    anyhow::bail!("xtask demo: pipeline steps are not wired yet")
}
