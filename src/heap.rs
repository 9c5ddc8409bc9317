//! Keeping freed memory in the process, for serving and for training.
//!
//! Serving (issue 10): glibc's allocator hands large
//! freed blocks back to the kernel (`munmap`, heap trimming), so the next request touches
//! fresh pages again: thousands of minor page faults per request (the rollout's per-call
//! buffers and libtorch's temporaries) where `lps bench` in one process had none, and a
//! server's model time above the in-process Score's (BENCHMARKS.md, "Measurements behind the
//! code").
//! [`keep_freed_memory`] raises the thresholds once at start-up, so the process keeps its peak
//! working set and reuses it.
//!
//! Arenas (issue 22): glibc gives threads heaps of their own (up to 8 per core), and with the
//! thresholds above each keeps its own peak of freed blocks. A server's threads come and go
//! (tokio's blocking pool, the decoders), so over a long mixed load more heaps each keep a peak
//! and the resident size creeps up. [`keep_freed_memory`] can cap the heaps (`lps serve
//! --malloc-arenas`), so the freed blocks every thread reuses are the same few heaps'.
//!
//! Training (issue 19): a step allocates and frees activations far above the 32 MB mmap
//! threshold cap (a `small` step at 16 x 64 has 64 MB ones), so raising the threshold is not
//! enough: every step page-faulted its working set in again, about 8% of a bf16 step in the
//! kernel's fault path (`perf`). [`keep_every_freed_block`] serves every block from glibc's
//! heaps and never trims them, which is as fast as `MALLOC_MMAP_MAX_=0
//! MALLOC_TRIM_THRESHOLD_=16G` measured side by side (BENCHMARKS.md "Issue 19").

/// Largest block glibc then still takes from its heaps instead of a private `mmap` (its own
/// cap for this setting is half its 64 MB heap size). The `paper` preset's biggest per-call
/// buffer at B = 400, H = 16 is 13 MB.
const MMAP_THRESHOLD_BYTES: i32 = 32 * 1024 * 1024;
/// Free space at the top of a heap that glibc may keep before trimming it.
const TRIM_THRESHOLD_BYTES: i32 = 1 << 30;

/// Sets glibc's mmap and trim thresholds (see the module docs) and, when `arenas > 0`, caps
/// its heaps at `arenas` (0 keeps glibc's own cap); true where every setting took. Without
/// glibc (another libc) this does nothing and returns false.
pub fn keep_freed_memory(arenas: i32) -> bool {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    {
        // SAFETY: mallopt only changes allocator tuning; it is called before the server's
        // threads start allocating heavily, and glibc serializes it internally.
        unsafe {
            libc::mallopt(libc::M_MMAP_THRESHOLD, MMAP_THRESHOLD_BYTES) == 1
                && libc::mallopt(libc::M_TRIM_THRESHOLD, TRIM_THRESHOLD_BYTES) == 1
                && (arenas <= 0 || libc::mallopt(libc::M_ARENA_MAX, arenas) == 1)
        }
    }
    #[cfg(not(all(target_os = "linux", target_env = "gnu")))]
    {
        let _ = arenas;
        false
    }
}

/// For training: no private `mmap`s at all and no trimming, so every freed block is reused (the
/// process keeps its peak heap until it exits, as a training run does anyway); true where both
/// settings took. Without glibc this does nothing and returns false.
pub fn keep_every_freed_block() -> bool {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    {
        // SAFETY: as in keep_freed_memory; both values are inside glibc's limits.
        unsafe {
            libc::mallopt(libc::M_MMAP_MAX, 0) == 1
                && libc::mallopt(libc::M_TRIM_THRESHOLD, i32::MAX) == 1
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
        assert!(super::keep_freed_memory(2));
        assert!(super::keep_every_freed_block());
    }
}
