//! Which compiled width the kernels may use: the widest the CPU has, unless capped (by
//! `LPS_SIMD=plain|avx2|avx512` at start-up, or [`cap`]), so that every variant can be checked
//! against the op-by-op rollout on one machine and a suspected vector-code fault can be ruled
//! out in production by running the plain code.

use std::sync::atomic::{AtomicU8, Ordering};

/// A kernel width.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub enum Simd {
    /// Scalar code (what the compiler auto-vectorizes for the baseline target).
    Plain = 0,
    /// AVX2 + FMA.
    Avx2 = 1,
    /// AVX-512 (F, BW, VL).
    Avx512 = 2,
}

impl Simd {
    /// The widest width this CPU runs.
    pub fn detected() -> Simd {
        #[cfg(target_arch = "x86_64")]
        {
            if std::arch::is_x86_feature_detected!("avx512f")
                && std::arch::is_x86_feature_detected!("avx512bw")
                && std::arch::is_x86_feature_detected!("avx512vl")
            {
                return Simd::Avx512;
            }
            if std::arch::is_x86_feature_detected!("avx2")
                && std::arch::is_x86_feature_detected!("fma")
            {
                return Simd::Avx2;
            }
        }
        Simd::Plain
    }

    /// `plain`, `avx2` or `avx512`.
    pub fn parse(text: &str) -> Option<Simd> {
        match text {
            "plain" => Some(Simd::Plain),
            "avx2" => Some(Simd::Avx2),
            "avx512" => Some(Simd::Avx512),
            _ => None,
        }
    }

    /// Its name in `LPS_SIMD` and the logs.
    pub fn name(self) -> &'static str {
        match self {
            Simd::Plain => "plain",
            Simd::Avx2 => "avx2",
            Simd::Avx512 => "avx512",
        }
    }
}

/// The ceiling; `u8::MAX` until first read (then `LPS_SIMD`, else no cap).
static CEILING: AtomicU8 = AtomicU8::new(u8::MAX);

fn ceiling() -> Simd {
    let stored = CEILING.load(Ordering::Relaxed);
    if stored != u8::MAX {
        return from_u8(stored);
    }
    let initial = std::env::var("LPS_SIMD")
        .ok()
        .and_then(|v| Simd::parse(v.trim()))
        .unwrap_or(Simd::Avx512);
    let _ = CEILING.compare_exchange(u8::MAX, initial as u8, Ordering::Relaxed, Ordering::Relaxed);
    from_u8(CEILING.load(Ordering::Relaxed))
}

fn from_u8(value: u8) -> Simd {
    match value {
        0 => Simd::Plain,
        1 => Simd::Avx2,
        _ => Simd::Avx512,
    }
}

/// Caps the kernels at `width` from now on (for every thread).
pub fn cap(width: Simd) {
    CEILING.store(width as u8, Ordering::Relaxed);
}

/// The width the kernels run at: the detected one, capped.
pub fn active() -> Simd {
    Simd::detected().min(ceiling())
}

/// Tests that cap the width hold this while they run, so that one test's cap (or its
/// restoring) cannot land between another's cap and its check of what ran.
#[cfg(test)]
static CAPPING: std::sync::Mutex<()> = std::sync::Mutex::new(());

/// A test's hold on the width: the capping lock, and the widest width restored when dropped
/// (also when a check fails).
#[cfg(test)]
pub(crate) struct Uncapped(#[allow(dead_code)] std::sync::MutexGuard<'static, ()>);

#[cfg(test)]
impl Uncapped {
    /// Waits for the other capping tests, then holds the width until dropped.
    pub(crate) fn hold() -> Self {
        Uncapped(CAPPING.lock().unwrap_or_else(|e| e.into_inner()))
    }
}

#[cfg(test)]
impl Drop for Uncapped {
    fn drop(&mut self) {
        cap(Simd::Avx512);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn widths_parse_by_name_and_order_by_width() {
        for width in [Simd::Plain, Simd::Avx2, Simd::Avx512] {
            assert_eq!(Simd::parse(width.name()), Some(width));
        }
        assert_eq!(Simd::parse("sse"), None);
        assert!(Simd::Plain < Simd::Avx2 && Simd::Avx2 < Simd::Avx512);
        assert!(active() <= Simd::detected());
    }
}
