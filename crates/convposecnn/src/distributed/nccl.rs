//! Gradient sums on the GPUs with NCCL (cudarc's bindings, through candle's `nccl` feature), for
//! `--device cuda` runs launched by MPI: MPI starts the processes and broadcasts rank 0's NCCL
//! unique id, every rank joins one NCCL communicator on its GPU, and the fused gradient buffer is
//! summed in place on the device. Everything else (the small count and loss sums, the decisions,
//! the evaluation's gather) stays on MPI.
//!
//! Not built on the development machine, which has no CUDA toolkit; see the crate README.

use super::mpi::MpiCollective;
use super::{Collective, collective_error};
use crate::error::Result;
use candle_core::backend::BackendStorage;
use candle_core::{CudaStorage, CustomOp1, Layout, Shape, Tensor};
use cudarc::nccl::safe::{Comm, Id, ReduceOp};

/// The processes of an MPI job, each on one GPU, with an NCCL communicator over those GPUs.
pub struct NcclCollective<'a> {
    mpi: &'a MpiCollective,
    comm: Comm,
}

impl std::fmt::Debug for NcclCollective<'_> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("NcclCollective")
            .field("rank", &self.mpi.rank())
            .field("size", &self.mpi.world_size())
            .finish()
    }
}

impl<'a> NcclCollective<'a> {
    /// Joins the NCCL communicator of `mpi`'s processes on `device` (the GPU this rank trains on):
    /// rank 0 creates the unique id and MPI broadcasts it, as NCCL's documentation shows.
    pub fn new(mpi: &'a MpiCollective, device: &candle_core::Device) -> Result<Self> {
        let candle_core::Device::Cuda(cuda) = device else {
            return Err(collective_error(
                "NCCL",
                "needs --device cuda (the CPU path sums over MPI)",
            ));
        };
        let id = if mpi.is_root() {
            Some(Id::new().map_err(|e| collective_error("ncclGetUniqueId", format!("{e:?}")))?)
        } else {
            None
        };
        // The 128-byte id travels as 16 words.
        let mut words = [0u64; 16];
        if let Some(id) = &id {
            for (k, byte) in id.internal().iter().enumerate() {
                words[k / 8] |= u64::from(*byte as u8) << (8 * (k % 8));
            }
        }
        mpi.broadcast_u64(&mut words)?;
        let mut internal = [0 as std::ffi::c_char; 128];
        for (k, byte) in internal.iter_mut().enumerate() {
            *byte = ((words[k / 8] >> (8 * (k % 8))) & 0xff) as u8 as std::ffi::c_char;
        }
        let comm = Comm::from_rank(
            cuda.cuda_stream(),
            mpi.rank(),
            mpi.world_size(),
            Id::uninit(internal),
        )
        .map_err(|e| collective_error("ncclCommInitRank", format!("{e:?}")))?;
        Ok(Self { mpi, comm })
    }
}

/// The element-wise sum over the ranks of a contiguous f32 tensor on the GPU.
struct AllReduceSum<'c> {
    comm: &'c Comm,
}

impl CustomOp1 for AllReduceSum<'_> {
    fn name(&self) -> &'static str {
        "nccl-all-reduce-sum"
    }

    fn cpu_fwd(
        &self,
        _: &candle_core::CpuStorage,
        _: &Layout,
    ) -> candle_core::Result<(candle_core::CpuStorage, Shape)> {
        candle_core::bail!("the NCCL sum runs on the GPU only")
    }

    fn cuda_fwd(&self, s: &CudaStorage, l: &Layout) -> candle_core::Result<(CudaStorage, Shape)> {
        if !l.is_contiguous() || l.start_offset() != 0 {
            candle_core::bail!("the NCCL sum needs a contiguous buffer");
        }
        let src = s.as_cuda_slice::<f32>()?;
        let dev = s.device().clone();
        let mut dst = dev.alloc_zeros::<f32>(l.shape().elem_count())?;
        self.comm
            .all_reduce(src, &mut dst, &ReduceOp::Sum)
            .map_err(|e| candle_core::Error::Msg(format!("ncclAllReduce: {e:?}")))?;
        Ok((CudaStorage::wrap_cuda_slice(dst, dev), l.shape().clone()))
    }
}

impl Collective for NcclCollective<'_> {
    fn rank(&self) -> usize {
        self.mpi.rank()
    }

    fn world_size(&self) -> usize {
        self.mpi.world_size()
    }

    fn sum_f32(&self, buf: &mut [f32]) -> Result<()> {
        self.mpi.sum_f32(buf)
    }

    fn sum_f64(&self, buf: &mut [f64]) -> Result<()> {
        self.mpi.sum_f64(buf)
    }

    fn broadcast_u64(&self, buf: &mut [u64]) -> Result<()> {
        self.mpi.broadcast_u64(buf)
    }

    fn gather_bytes(&self, bytes: &[u8]) -> Result<Option<Vec<Vec<u8>>>> {
        self.mpi.gather_bytes(bytes)
    }

    fn abort(&self, code: i32) -> ! {
        self.mpi.abort(code)
    }

    fn sum_device_tensor(&self, t: &Tensor) -> Result<Option<Tensor>> {
        if !t.device().is_cuda() {
            return Ok(None);
        }
        let op = AllReduceSum { comm: &self.comm };
        t.contiguous()
            .and_then(|t| t.apply_op1_no_bwd(&op))
            .map(Some)
            .map_err(|e| collective_error("ncclAllReduce", e))
    }
}
