//! Process-wide allocator policy.
//!
//! The network's activations and gradients are buffers of up to hundreds of MiB (conv1 of the
//! full preset at 640×480, batch 2: 157 MiB each). glibc serves every allocation above 32 MiB
//! with its own mmap and unmaps it on free, so each training step faulted all of its buffers in
//! again: on the development machine a third of a full-preset step's CPU time was the kernel's.
//! Serving them from the heap and never trimming it keeps the pages for the next step, and the
//! step repeats the same sizes, so the heap does not keep growing.

/// Makes glibc keep freed memory for reuse (no mmap chunks, trimming only beyond 2 GiB free).
#[cfg(all(target_os = "linux", target_env = "gnu"))]
pub(crate) fn retain_freed_memory() {
    // SAFETY: mallopt only sets allocator parameters; it is called first in `main`, before any
    // other thread exists. A refusal (return value 0) leaves glibc's defaults, which also work.
    unsafe {
        libc::mallopt(libc::M_MMAP_MAX, 0);
        libc::mallopt(libc::M_TRIM_THRESHOLD, i32::MAX);
    }
}

/// Other C libraries keep their defaults.
#[cfg(not(all(target_os = "linux", target_env = "gnu")))]
pub(crate) fn retain_freed_memory() {}
