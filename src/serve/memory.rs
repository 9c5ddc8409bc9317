//! Keeping freed memory in the serving process (issue 10): glibc's allocator hands large
//! freed blocks back to the kernel (`munmap`, heap trimming), so the next request touches
//! fresh pages again. Measured with `lps serve --threads 1` on `paper`, B = 400, H = 16: 4162
//! minor page faults per request (~16 MB of first touches: the rollout's per-call buffers and
//! libtorch's temporaries) where `lps bench` in one process had none per call, and the
//! server's model time ran 8-15 ms above the in-process Score of the same round.
//! [`keep_freed_memory`] raises the thresholds once at start-up, so the process keeps its peak
//! working set and reuses it.

/// Largest block glibc then still takes from its heaps instead of a private `mmap` (its own
/// cap for this setting is half its 64 MB heap size). The `paper` preset's biggest per-call
/// buffer at B = 400, H = 16 is 13 MB.
const MMAP_THRESHOLD_BYTES: i32 = 32 * 1024 * 1024;
/// Free space at the top of a heap that glibc may keep before trimming it.
const TRIM_THRESHOLD_BYTES: i32 = 1 << 30;

/// Sets glibc's mmap and trim thresholds (see the module docs); true where both took. Without
/// glibc (another libc) this does nothing and returns false.
pub fn keep_freed_memory() -> bool {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    {
        // SAFETY: mallopt only changes allocator tuning; it is called before the server's
        // threads start allocating heavily, and glibc serializes it internally.
        unsafe {
            libc::mallopt(libc::M_MMAP_THRESHOLD, MMAP_THRESHOLD_BYTES) == 1
                && libc::mallopt(libc::M_TRIM_THRESHOLD, TRIM_THRESHOLD_BYTES) == 1
        }
    }
    #[cfg(not(all(target_os = "linux", target_env = "gnu")))]
    {
        false
    }
}

#[cfg(test)]
mod tests {
    /// On glibc both settings are accepted (the values are inside glibc's limits).
    #[test]
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    fn glibc_takes_both_thresholds() {
        assert!(super::keep_freed_memory());
    }
}
