//! `cargo xtask ci`: the checks CI runs, in the order a developer wants their failures.

use crate::{cargo, run_checked};
use anyhow::Result;

/// The README's test command; CI runs exactly this.
pub(crate) const TEST_COMMAND: [&str; 2] = ["test", "--workspace"];

pub(crate) fn run() -> Result<()> {
    crate::tidy::run()?;

    let mut fmt = cargo();
    fmt.args(["fmt", "--all", "--check"]);
    run_checked(fmt)?;

    let mut test = cargo();
    test.args(TEST_COMMAND);
    run_checked(test)?;

    let mut clippy = cargo();
    clippy.args([
        "clippy",
        "--workspace",
        "--all-targets",
        "--",
        "-D",
        "warnings",
    ]);
    run_checked(clippy)?;

    let mut doc = cargo();
    doc.args(["doc", "--no-deps", "--workspace"])
        .env("RUSTDOCFLAGS", "-D warnings");
    run_checked(doc)?;

    eprintln!("xtask ci: all checks passed");
    Ok(())
}
