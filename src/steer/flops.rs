//! The FLOP model of one imagined plan step, for the benchmark's achieved-throughput figures.

use crate::config::ModelConfig;

/// Multiply-add FLOPs (2 per MAC) of imagining and valuing one plan step: the prior step
/// (input layer, GRU, output layer, logits) and the value head. Norms and activations are
/// left out; they are a few percent.
pub fn rollout_flops_per_step(cfg: &ModelConfig, action_dim: usize) -> f64 {
    let (s, a, h, d, u) = (
        cfg.stoch_flat() as f64,
        action_dim as f64,
        cfg.hidden as f64,
        cfg.deter as f64,
        cfg.mlp_units as f64,
    );
    let prior = (s + a) * h + (h + d) * 3.0 * d + d * h + h * s;
    let value = (d + s) * u + (cfg.mlp_layers as f64 - 1.0) * u * u + u * cfg.twohot_bins as f64;
    2.0 * (prior + value)
}
