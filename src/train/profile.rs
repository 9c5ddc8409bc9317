//! Where a training step's time goes: wall time per named phase (data, encoders, the observe
//! scan, decoder, heads and KL, backward, optimizer), summed over steps.
//!
//! Timing a phase must wait for its work to finish; on the CPU libtorch runs every op
//! synchronously, so the wall clock between two marks is the phase's time. On CUDA a mark
//! synchronizes the device first, which slows the step slightly: profile separately from
//! throughput runs there.

use std::collections::BTreeMap;
use std::time::{Duration, Instant};
use tch::Device;

/// Per-phase wall times; a disabled profile costs one branch per mark.
#[derive(Debug)]
pub struct Phases {
    enabled: bool,
    device: Device,
    last: Instant,
    order: Vec<&'static str>,
    totals: BTreeMap<&'static str, Duration>,
    steps: u64,
}

impl Phases {
    /// A profile that records nothing.
    pub fn off() -> Self {
        Self::new(false, Device::Cpu)
    }

    /// A recording profile for work on `device`.
    pub fn on(device: Device) -> Self {
        Self::new(true, device)
    }

    fn new(enabled: bool, device: Device) -> Self {
        Self {
            enabled,
            device,
            last: Instant::now(),
            order: Vec::new(),
            totals: BTreeMap::new(),
            steps: 0,
        }
    }

    /// Whether marks are recorded.
    pub fn enabled(&self) -> bool {
        self.enabled
    }

    /// Starts the clock of the next phase without charging anything (the start of a step).
    pub fn restart(&mut self) {
        if self.enabled {
            self.sync();
            self.last = Instant::now();
        }
    }

    /// Charges the time since the last mark to `phase`.
    pub fn mark(&mut self, phase: &'static str) {
        if !self.enabled {
            return;
        }
        self.sync();
        let now = Instant::now();
        if !self.totals.contains_key(phase) {
            self.order.push(phase);
        }
        *self.totals.entry(phase).or_default() += now - self.last;
        self.last = now;
    }

    /// Counts one finished step (the denominator of [`Phases::mean_ms`]).
    pub fn end_step(&mut self) {
        if self.enabled {
            self.steps += 1;
        }
    }

    /// `(phase, mean milliseconds per step)` in the order phases first appeared.
    pub fn mean_ms(&self) -> Vec<(&'static str, f64)> {
        let steps = self.steps.max(1) as f64;
        self.order
            .iter()
            .map(|phase| (*phase, self.totals[phase].as_secs_f64() * 1e3 / steps))
            .collect()
    }

    /// The profile as JSON: `{"steps": n, "ms_per_step": {phase: ms, ...}, "total_ms": t}`.
    pub fn to_json(&self) -> serde_json::Value {
        let phases = self.mean_ms();
        let total: f64 = phases.iter().map(|(_, ms)| ms).sum();
        let mut map = serde_json::Map::new();
        for (phase, ms) in phases {
            map.insert(phase.to_string(), serde_json::json!(ms));
        }
        serde_json::json!({ "steps": self.steps, "ms_per_step": map, "total_ms": total })
    }

    fn sync(&self) {
        if let Device::Cuda(index) = self.device {
            tch::Cuda::synchronize(index as i64);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn phases_are_charged_in_order_and_averaged_over_steps() {
        let mut phases = Phases::on(Device::Cpu);
        for _ in 0..2 {
            phases.restart();
            std::thread::sleep(Duration::from_millis(4));
            phases.mark("first");
            std::thread::sleep(Duration::from_millis(1));
            phases.mark("second");
            phases.end_step();
        }
        let means = phases.mean_ms();
        assert_eq!(
            means.iter().map(|(p, _)| *p).collect::<Vec<_>>(),
            ["first", "second"]
        );
        assert!(means[0].1 >= 4.0 && means[1].1 >= 1.0, "{means:?}");
    }

    #[test]
    fn a_disabled_profile_records_nothing() {
        let mut phases = Phases::off();
        phases.mark("x");
        phases.end_step();
        assert!(phases.mean_ms().is_empty());
        assert_eq!(phases.to_json()["steps"], 0);
    }
}
