//! `cargo xtask ci`: the checks CI runs, in the order a developer wants their failures.

use crate::{cargo, run_checked};
use anyhow::Result;

/// The README's test command; CI runs exactly this.
pub(crate) const TEST_COMMAND: [&str; 2] = ["test", "--workspace"];

/// The multi-process tests of `--distributed mpi`, in a build with the `mpi` feature.
pub(crate) const MPI_TEST_COMMAND: [&str; 8] = [
    "test",
    "-p",
    "cli",
    "--features",
    "mpi",
    "--test",
    "tests",
    "distributed",
];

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

    // `--distributed mpi` needs the MPI headers and libclang, which come with `mpirun` here
    // (.ci/run installs OpenMPI from Debian's packages when it is absent).
    let mpi = mpirun_present();
    if mpi {
        let mut mpi_test = cargo();
        mpi_test.args(MPI_TEST_COMMAND);
        run_checked(mpi_test)?;
    } else {
        eprintln!("xtask ci: no `mpirun` on the PATH; skipping the `--features mpi` tests");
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
