//! Deterministic inputs for benchmarks, warm-up and tests, and the argmax every chooser uses.

use super::{CameraImage, Observation, Plans};
use crate::config::BundleConfig;

/// A deterministic observation (noise images of the model's size) and `batch` plans of
/// `horizon` steps in [-1, 1], for benchmarks and warm-up; a bundle with proprioception gets
/// its normalization's centre (a typical robot state).
pub fn synthetic_inputs(
    config: &BundleConfig,
    batch: usize,
    horizon: usize,
) -> (Observation, Plans) {
    let size = config.model.image_size as usize;
    let mut next = noise(1);
    let cameras = config
        .cameras
        .iter()
        .map(|name| noise_image(name, size, &mut next))
        .collect();
    let plans = Plans {
        count: batch,
        horizon,
        action_dim: config.action_dim,
        values: (0..batch * horizon * config.action_dim)
            .map(|_| next() * 2.0 - 1.0)
            .collect(),
    };
    let observation = Observation {
        proprio: config
            .proprio
            .as_ref()
            .map_or_else(Vec::new, |p| p.normalization.shift.clone()),
        ..Observation::current(cameras)
    };
    (observation, plans)
}

/// A `size x size` camera image of uniform noise bytes drawn from `next`.
pub fn noise_image(name: &str, size: usize, next: &mut impl FnMut() -> f32) -> CameraImage {
    CameraImage {
        name: name.to_string(),
        height: size,
        width: size,
        pixels: (0..size * size * 3)
            .map(|_| (next() * 255.0) as u8)
            .collect(),
    }
}

/// Index of the largest value (the first on ties).
pub fn argmax(values: &[f32]) -> usize {
    let mut best = 0;
    for (i, v) in values.iter().enumerate() {
        if *v > values[best] {
            best = i;
        }
    }
    best
}

/// A small deterministic uniform [0, 1) generator (xorshift), seeded.
pub fn noise(seed: u64) -> impl FnMut() -> f32 {
    let mut state = seed.wrapping_mul(0x9e3779b97f4a7c15) | 1;
    move || {
        state ^= state << 13;
        state ^= state >> 7;
        state ^= state << 17;
        (state >> 40) as f32 / (1u64 << 24) as f32
    }
}
