//! Choosing the number format to serve in: `--dtype auto` picks bf16 where the hardware runs
//! bf16 GEMMs natively (x86 AVX512-BF16 or AMX-BF16, or a CUDA GPU), else f32, and says why.
//! Weights stay f32 in the bundle either way; bf16 is a cast at load time.

pub use crate::api::DtypeChoice;
use crate::api::Precision;
use tch::Device;

/// The CPU's bf16 features named in /proc/cpuinfo (`avx512_bf16`, `amx_bf16`), if any.
pub fn cpu_bf16_features() -> Vec<&'static str> {
    let flags = std::fs::read_to_string("/proc/cpuinfo").unwrap_or_default();
    let first = flags.lines().find(|l| l.starts_with("flags")).unwrap_or("");
    ["avx512_bf16", "amx_bf16"]
        .into_iter()
        .filter(|f| first.split_whitespace().any(|w| w == *f))
        .collect()
}

impl DtypeChoice {
    /// The precision to use on `device`, and the reason, for the start-up log.
    pub fn resolve(self, device: Device) -> (Precision, String) {
        match self {
            DtypeChoice::F32 => (Precision::F32, "f32 as asked (--dtype f32)".into()),
            DtypeChoice::Bf16 => (Precision::Bf16, "bf16 as asked (--dtype bf16)".into()),
            DtypeChoice::Auto => match device {
                Device::Cuda(i) => (
                    Precision::Bf16,
                    format!("auto: bf16 on cuda:{i} (tensor-core bf16 GEMMs)"),
                ),
                _ => {
                    let features = cpu_bf16_features();
                    if features.is_empty() {
                        (Precision::F32, "auto: f32, the CPU has neither AVX512-BF16 nor AMX-BF16 (bf16 would be emulated, slower)".into())
                    } else {
                        (
                            Precision::Bf16,
                            format!("auto: bf16, the CPU has {}", features.join(" + ")),
                        )
                    }
                }
            },
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn explicit_choices_are_kept_and_auto_follows_the_cpu() {
        assert_eq!(DtypeChoice::F32.resolve(Device::Cpu).0, Precision::F32);
        assert_eq!(DtypeChoice::Bf16.resolve(Device::Cpu).0, Precision::Bf16);
        assert_eq!(
            DtypeChoice::Auto.resolve(Device::Cuda(0)).0,
            Precision::Bf16
        );
        let (auto, reason) = DtypeChoice::Auto.resolve(Device::Cpu);
        assert_eq!(
            auto == Precision::Bf16,
            !cpu_bf16_features().is_empty(),
            "{reason}"
        );
        assert!(reason.starts_with("auto:"));
    }
}
