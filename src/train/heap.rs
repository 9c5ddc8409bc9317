//! Keeps freed memory in the process during training instead of handing it back to the OS.
//!
//! A training step allocates and frees the same large activations every step (tens of MB each
//! on the `small` preset). glibc serves blocks that large with fresh `mmap`s and unmaps them on
//! free, so every step page-faults its whole working set in again: on the 2-vCPU VM about 8% of
//! a bf16 step was spent in the kernel's page-fault path (`perf`), and the step ran at 0.56
//! steps/s against 0.66 with mmap off and trimming disabled, measured side by side
//! (`MALLOC_MMAP_MAX_=0 MALLOC_TRIM_THRESHOLD_=16G`, BENCHMARKS.md "Issue 19"). The cost is
//! that the process keeps its peak heap until it exits, which a training run does anyway.

/// Tells glibc's malloc to serve every block from the heap and never trim it (no-op on other
/// C libraries). Call once at the start of a training run.
pub fn keep_freed_memory() {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    {
        unsafe extern "C" {
            fn mallopt(param: std::ffi::c_int, value: std::ffi::c_int) -> std::ffi::c_int;
        }
        // glibc's malloc.h: M_TRIM_THRESHOLD -1, M_MMAP_MAX -4.
        const M_TRIM_THRESHOLD: std::ffi::c_int = -1;
        const M_MMAP_MAX: std::ffi::c_int = -4;
        // SAFETY: mallopt only changes allocator tuning parameters; both values are valid.
        unsafe {
            mallopt(M_MMAP_MAX, 0);
            mallopt(M_TRIM_THRESHOLD, std::ffi::c_int::MAX);
        }
    }
}
