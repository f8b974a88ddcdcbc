//! Process-wide thread policy.
//!
//! Two thread pools run the network on the CPU: rayon's, which runs `gemm` and the model crate's
//! fused ops (convolutions, pooling, upsampling, losses), and candle's own pool for its
//! element-wise ops, of `CANDLE_NUM_THREADS` threads (the calling thread included; by default
//! as many as rayon's). Both spin while they wait, so on a machine with few cores the one pool's
//! waiting threads take the cores the other's need: the calling thread spins until candle's
//! worker, descheduled, gets a core again. With candle's ops on the calling thread alone, the
//! small preset's training step on the 2-core development machine took 0.21 s instead of 0.40 s,
//! and the full preset's 9.3 s instead of 9.6 s (`convposecnn bench`, both under load 4–5 from
//! other builds; the model crate's README has the commands and the loads).

/// Runs candle's element-wise CPU ops on the calling thread, unless `CANDLE_NUM_THREADS` is set.
pub(crate) fn one_candle_thread() {
    if std::env::var_os("CANDLE_NUM_THREADS").is_none() {
        // SAFETY: called first in `main`, before any other thread exists, so nothing reads the
        // environment concurrently.
        unsafe { std::env::set_var("CANDLE_NUM_THREADS", "1") };
    }
}
