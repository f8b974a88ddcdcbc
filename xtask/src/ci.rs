//! `cargo xtask ci`: the checks CI runs, in the order a developer wants their failures.

use crate::{cargo, run_checked};
use anyhow::Result;

/// The README's test command; CI runs exactly this.
pub(crate) const TEST_COMMAND: [&str; 2] = ["test", "--workspace"];

/// The multi-process tests of `--distributed mpi`, in a build with the `mpi` feature. Over the
/// whole workspace, so that every dependency keeps the features of the test build above and only
/// what the feature touches (the orchestrator, the binary and the `mpi` crate) is built again.
pub(crate) const MPI_TEST_COMMAND: [&str; 8] = [
    "test",
    "--workspace",
    "--features",
    "cli/mpi",
    "--test",
    "tests",
    "--",
    "distributed::",
];

/// Whether to run the MPI tests: `.ci/run` decides (`CONVPOSECNN_CI_MPI`, after checking for the
/// launcher, the headers and libclang each on its own); run by hand, whether `mpirun` is there.
fn mpi_tests_wanted() -> bool {
    match std::env::var("CONVPOSECNN_CI_MPI") {
        Ok(v) => v == "1",
        Err(_) => mpirun_present(),
    }
}

/// Whether an MPI launcher is on the PATH.
fn mpirun_present() -> bool {
    std::process::Command::new("mpirun")
        .arg("--version")
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .status()
        .is_ok_and(|s| s.success())
}

pub(crate) fn run() -> Result<()> {
    crate::tidy::run()?;

    let mut fmt = cargo();
    fmt.args(["fmt", "--all", "--check"]);
    run_checked(fmt)?;

    let mut test = cargo();
    test.args(TEST_COMMAND);
    run_checked(test)?;

    // `--distributed mpi` needs an MPI launcher, the MPI headers and libclang (`.ci/run` checks
    // and installs each).
    let mpi = mpi_tests_wanted();
    if mpi {
        let mut mpi_test = cargo();
        mpi_test.args(MPI_TEST_COMMAND);
        run_checked(mpi_test)?;
    } else {
        eprintln!(
            "xtask ci: the MPI prerequisites are missing; skipping the `--features mpi` tests"
        );
    }

    // With MPI present the lints see the `mpi` feature's code too; the default build's is
    // compiled by the tests above.
    let mut clippy = cargo();
    clippy.args(["clippy", "--workspace", "--all-targets"]);
    if mpi {
        clippy.args(["--features", "cli/mpi"]);
    }
    clippy.args(["--", "-D", "warnings"]);
    run_checked(clippy)?;

    let mut doc = cargo();
    doc.args(["doc", "--no-deps", "--workspace"])
        .env("RUSTDOCFLAGS", "-D warnings");
    run_checked(doc)?;

    eprintln!("xtask ci: all checks passed");
    Ok(())
}
