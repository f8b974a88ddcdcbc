//! Data-parallel coordination: the few collective operations that training and evaluation need
//! from a group of processes, behind the [`Collective`] trait, with [`SingleProcess`] for one
//! process and, with the `mpi` feature, `mpi::MpiCollective` over MPI (and with `nccl`,
//! `nccl::NcclCollective`, whose gradient sums run on the GPUs).
//!
//! A data-parallel run is the same run whatever the number of processes. Every process builds the
//! same network from the same seed; in each step, process r of N computes images
//! `r·b .. r·b + b − 1` of the global batch of `N·b` (the frames and the dropout masks are keyed by
//! that global position), the loss terms' counts are summed over the processes before the terms
//! are formed, and the gradients are summed in one buffer before the update. Rank 0 alone writes
//! the run folder and decides when to stop; it broadcasts the decision.

use crate::error::{Error, Result};

/// What the processes of a data-parallel run do together. Every method is collective: all ranks
/// call it, in the same order, with buffers of the same length.
pub trait Collective {
    /// This process's rank, 0 ≤ rank < [`Collective::world_size`].
    fn rank(&self) -> usize;

    /// The number of processes.
    fn world_size(&self) -> usize;

    /// Replaces `buf` on every rank by its element-wise sum over the ranks, the same bits on
    /// every rank.
    fn sum_f32(&self, buf: &mut [f32]) -> Result<()>;

    /// [`Collective::sum_f32`] in f64.
    fn sum_f64(&self, buf: &mut [f64]) -> Result<()>;

    /// Replaces `buf` on every rank by rank 0's.
    fn broadcast_u64(&self, buf: &mut [u64]) -> Result<()>;

    /// Every rank's `bytes`, in rank order, at rank 0; `None` on the other ranks.
    fn gather_bytes(&self, bytes: &[u8]) -> Result<Option<Vec<Vec<u8>>>>;

    /// Ends every process of the run with `code`, for an error on one rank that the others
    /// would otherwise wait on forever.
    fn abort(&self, code: i32) -> !;

    /// The element-wise sum over the ranks of `t`, a flat f32 tensor, where it lives, when this
    /// group can sum on that device (NCCL on GPUs); `None` sends the sum through
    /// [`Collective::sum_f32`] on the host.
    fn sum_device_tensor(&self, _t: &candle_core::Tensor) -> Result<Option<candle_core::Tensor>> {
        Ok(None)
    }

    /// The group to use for a network on `device`, when it differs from this one (NCCL on GPUs,
    /// in a build with the `nccl` feature); `None`: this one.
    fn for_device<'a>(
        &'a self,
        _device: &candle_core::Device,
    ) -> Result<Option<Box<dyn Collective + 'a>>> {
        Ok(None)
    }

    /// Whether this process writes the run's files and prints (rank 0).
    fn is_root(&self) -> bool {
        self.rank() == 0
    }
}

/// One process: every collective is the identity.
#[derive(Debug, Clone, Copy, Default)]
pub struct SingleProcess;

impl Collective for SingleProcess {
    fn rank(&self) -> usize {
        0
    }

    fn world_size(&self) -> usize {
        1
    }

    fn sum_f32(&self, _buf: &mut [f32]) -> Result<()> {
        Ok(())
    }

    fn sum_f64(&self, _buf: &mut [f64]) -> Result<()> {
        Ok(())
    }

    fn broadcast_u64(&self, _buf: &mut [u64]) -> Result<()> {
        Ok(())
    }

    fn gather_bytes(&self, bytes: &[u8]) -> Result<Option<Vec<Vec<u8>>>> {
        Ok(Some(vec![bytes.to_vec()]))
    }

    fn abort(&self, code: i32) -> ! {
        std::process::exit(code)
    }
}

/// The local batch of one rank when the global batch of `global_batch` images is split over
/// `world_size` processes; refused unless it divides evenly into at least one image each.
pub fn local_batch(global_batch: usize, world_size: usize) -> Result<usize> {
    if world_size == 0 || world_size > global_batch {
        return Err(Error::invalid(
            "batch",
            global_batch,
            format!(
                "is smaller than the {world_size} processes: each process needs at least one \
                 image of the global batch"
            ),
        ));
    }
    if !global_batch.is_multiple_of(world_size) {
        return Err(Error::invalid(
            "batch",
            global_batch,
            format!(
                "does not divide evenly over the {world_size} processes; pass a multiple of \
                 {world_size}"
            ),
        ));
    }
    Ok(global_batch / world_size)
}

/// The contiguous slice `start..end` of `len` items that rank `rank` of `world_size` takes: the
/// first `len % world_size` ranks take one more.
pub fn rank_slice(len: usize, rank: usize, world_size: usize) -> std::ops::Range<usize> {
    let world_size = world_size.max(1);
    let (base, extra) = (len / world_size, len % world_size);
    let start = rank * base + rank.min(extra);
    start..start + base + usize::from(rank < extra)
}

/// The error of a failed collective operation.
pub(crate) fn collective_error(operation: &str, reason: impl ToString) -> Error {
    Error::Distributed {
        operation: operation.to_string(),
        reason: reason.to_string(),
    }
}

#[cfg(feature = "nccl")]
pub mod nccl;

#[cfg(feature = "mpi")]
pub mod mpi {
    //! [`Collective`](super::Collective) over MPI (the `mpi` crate, on the system's OpenMPI or
    //! MPICH), for processes started by `mpirun`, `mpiexec` or Slurm's `srun`.

    use super::{Collective, collective_error};
    use crate::error::Result;
    use ::mpi::collective::SystemOperation;
    use ::mpi::datatype::PartitionMut;
    use ::mpi::topology::SimpleCommunicator;
    use ::mpi::traits::*;

    /// The processes of `MPI_COMM_WORLD`.
    ///
    /// Sums are a reduction to rank 0 followed by a broadcast, so that every rank holds the same
    /// bits whatever reduction order the MPI library picks.
    pub struct MpiCollective {
        world: SimpleCommunicator,
        /// Finalises MPI when dropped, after `world`.
        _universe: ::mpi::environment::Universe,
    }

    impl std::fmt::Debug for MpiCollective {
        fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
            f.debug_struct("MpiCollective")
                .field("rank", &self.world.rank())
                .field("size", &self.world.size())
                .finish()
        }
    }

    impl MpiCollective {
        /// Initialises MPI (once per process).
        pub fn initialize() -> Result<Self> {
            let universe = ::mpi::initialize().ok_or_else(|| {
                collective_error(
                    "MPI_Init",
                    "MPI is already initialised in this process, or failed to start",
                )
            })?;
            Ok(Self {
                world: universe.world(),
                _universe: universe,
            })
        }

        fn sum<T: Equivalence + Copy + Default>(&self, buf: &mut [T]) {
            let root = self.world.process_at_rank(0);
            if self.world.rank() == 0 {
                let mut out = vec![T::default(); buf.len()];
                root.reduce_into_root(&buf[..], &mut out[..], SystemOperation::sum());
                buf.copy_from_slice(&out);
            } else {
                root.reduce_into(&buf[..], SystemOperation::sum());
            }
            root.broadcast_into(buf);
        }
    }

    impl Collective for MpiCollective {
        fn rank(&self) -> usize {
            self.world.rank() as usize
        }

        fn world_size(&self) -> usize {
            self.world.size() as usize
        }

        fn sum_f32(&self, buf: &mut [f32]) -> Result<()> {
            self.sum(buf);
            Ok(())
        }

        fn sum_f64(&self, buf: &mut [f64]) -> Result<()> {
            self.sum(buf);
            Ok(())
        }

        fn broadcast_u64(&self, buf: &mut [u64]) -> Result<()> {
            self.world.process_at_rank(0).broadcast_into(buf);
            Ok(())
        }

        fn gather_bytes(&self, bytes: &[u8]) -> Result<Option<Vec<Vec<u8>>>> {
            let root = self.world.process_at_rank(0);
            let len = i32::try_from(bytes.len())
                .map_err(|_| collective_error("gather", "more than 2 GiB from one rank"))?;
            if self.world.rank() != 0 {
                root.gather_into(&len);
                root.gather_varcount_into(bytes);
                return Ok(None);
            }
            let mut counts = vec![0i32; self.world_size()];
            root.gather_into_root(&len, &mut counts[..]);
            let mut displs = Vec::with_capacity(counts.len());
            let mut total = 0i32;
            for &c in &counts {
                displs.push(total);
                total = total
                    .checked_add(c)
                    .ok_or_else(|| collective_error("gather", "more than 2 GiB in all"))?;
            }
            let mut all = vec![0u8; total as usize];
            {
                let mut partition = PartitionMut::new(&mut all[..], &counts[..], &displs[..]);
                root.gather_varcount_into_root(bytes, &mut partition);
            }
            Ok(Some(
                counts
                    .iter()
                    .zip(&displs)
                    .map(|(&c, &d)| all[d as usize..(d + c) as usize].to_vec())
                    .collect(),
            ))
        }

        fn abort(&self, code: i32) -> ! {
            self.world.abort(code)
        }

        #[cfg(feature = "nccl")]
        fn for_device<'a>(
            &'a self,
            device: &candle_core::Device,
        ) -> Result<Option<Box<dyn Collective + 'a>>> {
            if !device.is_cuda() {
                return Ok(None);
            }
            let nccl = super::nccl::NcclCollective::new(self, device)?;
            Ok(Some(Box::new(nccl)))
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rank_slices_cover_the_list_in_order() {
        for len in 0..12 {
            for world in 1..5 {
                let slices: Vec<_> = (0..world).map(|r| rank_slice(len, r, world)).collect();
                assert_eq!(slices[0].start, 0);
                assert_eq!(slices[world - 1].end, len);
                assert!(slices.windows(2).all(|w| w[0].end == w[1].start));
                let sizes: Vec<usize> = slices.iter().map(|s| s.len()).collect();
                assert!(sizes.iter().max().unwrap_or(&0) - sizes.iter().min().unwrap_or(&0) <= 1);
            }
        }
    }

    #[test]
    fn local_batches_need_an_even_split() {
        assert_eq!(local_batch(4, 2).ok(), Some(2));
        assert_eq!(local_batch(2, 2).ok(), Some(1));
        let uneven = local_batch(3, 2).map_err(|e| e.to_string());
        assert!(
            matches!(&uneven, Err(m) if m.contains("`3`") && m.contains("multiple of 2")),
            "{uneven:?}"
        );
        let small = local_batch(2, 4).map_err(|e| e.to_string());
        assert!(
            matches!(&small, Err(m) if m.contains("`2`") && m.contains("4 processes")),
            "{small:?}"
        );
    }
}
