//! `--distributed`: which group of processes a command runs in, its progress bars (rank 0's
//! only), and how an error on one rank ends the others.

use crate::bars;
use anyhow::Result;
use convposecnn::distributed::{Collective, SingleProcess};
use convposecnn::progress::{Progress, Silent};

/// How the processes of a run are started and coordinated.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub(crate) enum Mode {
    /// One process.
    None,
    /// The processes of an MPI job (`mpirun`, `mpiexec`, Slurm's `srun`).
    Mpi,
}

/// The processes `mode` names.
pub(crate) fn collective(mode: Mode) -> Result<Box<dyn Collective>> {
    match mode {
        Mode::None => Ok(Box::new(SingleProcess)),
        Mode::Mpi => mpi(),
    }
}

#[cfg(feature = "mpi")]
fn mpi() -> Result<Box<dyn Collective>> {
    let world = convposecnn::distributed::mpi::MpiCollective::initialize()?;
    log::info!(
        "MPI: rank {} of {} processes",
        world.rank(),
        world.world_size()
    );
    Ok(Box::new(world))
}

#[cfg(not(feature = "mpi"))]
fn mpi() -> Result<Box<dyn Collective>> {
    anyhow::bail!(
        "invalid --distributed `mpi`: this convposecnn was built without MPI; rebuild it with \
         `cargo build --release -p cli --features mpi` (which needs an MPI library, e.g. Debian's \
         libopenmpi-dev, and libclang)"
    )
}

/// Progress bars on rank 0, nothing on the others.
pub(crate) fn progress(comm: &dyn Collective) -> Box<dyn Progress> {
    if comm.is_root() {
        Box::new(bars::Bars::default())
    } else {
        Box::new(Silent)
    }
}

/// A command's result; an error on one of several processes is printed and ends all of them,
/// since the others would wait for it forever.
pub(crate) fn settle<T>(comm: &dyn Collective, result: Result<T>) -> Result<T> {
    match result {
        Err(e) if comm.world_size() > 1 => {
            crate::diagnostics::print_error(&e.context(format!(
                "rank {} of {} failed; ending every process",
                comm.rank(),
                comm.world_size()
            )));
            comm.abort(1)
        }
        other => other,
    }
}
