//! Adam with global grad-norm clipping, written out so its state (moments and step) can be
//! checkpointed and restored exactly; tch's built-in optimizers do not expose theirs.

use std::collections::BTreeMap;
use tch::{Kind, Tensor};

/// Adam (Kingma & Ba) over named parameters.
#[derive(Debug)]
pub struct Adam {
    /// Learning rate.
    pub lr: f64,
    /// First-moment decay.
    pub beta1: f64,
    /// Second-moment decay.
    pub beta2: f64,
    /// Denominator epsilon.
    pub eps: f64,
    /// Global grad-norm bound (DreamerV3 clips the model's gradients).
    pub clip: f64,
    /// Updates applied so far.
    pub step: u64,
    first: BTreeMap<String, Tensor>,
    second: BTreeMap<String, Tensor>,
}

impl Adam {
    /// A fresh optimizer.
    pub fn new(lr: f64, clip: f64) -> Self {
        Self {
            lr,
            beta1: 0.9,
            beta2: 0.999,
            eps: 1e-8,
            clip,
            step: 0,
            first: BTreeMap::new(),
            second: BTreeMap::new(),
        }
    }

    /// One update of `params` from their `.grad()`; grads are zeroed. Returns the grad norm
    /// before clipping.
    pub fn step(&mut self, params: &BTreeMap<String, Tensor>) -> f64 {
        tch::no_grad(|| {
            let grads: Vec<(&String, Tensor)> = params
                .iter()
                .filter_map(|(name, p)| {
                    let g = p.grad();
                    g.defined().then_some((name, g))
                })
                .collect();
            let norm = grads
                .iter()
                .map(|(_, g)| g.square().sum(Kind::Float).double_value(&[]))
                .sum::<f64>()
                .sqrt();
            let scale = if norm > self.clip {
                self.clip / (norm + 1e-6)
            } else {
                1.0
            };
            self.step += 1;
            let bias1 = 1.0 - self.beta1.powi(self.step as i32);
            let bias2 = 1.0 - self.beta2.powi(self.step as i32);
            for (name, grad) in grads {
                let g = &grad * scale;
                let m = self
                    .first
                    .entry(name.clone())
                    .or_insert_with(|| g.zeros_like());
                *m = &*m * self.beta1 + &g * (1.0 - self.beta1);
                let v = self
                    .second
                    .entry(name.clone())
                    .or_insert_with(|| g.zeros_like());
                *v = &*v * self.beta2 + g.square() * (1.0 - self.beta2);
                let update = (&*m / bias1) / ((&*v / bias2).sqrt() + self.eps) * self.lr;
                let mut p = params[name].shallow_clone();
                let _ = p.f_sub_(&update);
                let mut grad = grad;
                let _ = grad.zero_();
            }
            norm
        })
    }

    /// The moments as named tensors (`m.NAME`, `v.NAME`) for a checkpoint.
    pub fn state(&self) -> BTreeMap<String, Tensor> {
        let mut out = BTreeMap::new();
        for (name, t) in &self.first {
            out.insert(format!("m.{name}"), t.shallow_clone());
        }
        for (name, t) in &self.second {
            out.insert(format!("v.{name}"), t.shallow_clone());
        }
        out
    }

    /// Restores moments saved by [`Adam::state`] and the step count.
    pub fn restore(&mut self, state: BTreeMap<String, Tensor>, step: u64, device: tch::Device) {
        self.step = step;
        for (key, tensor) in state {
            if let Some(name) = key.strip_prefix("m.") {
                self.first
                    .insert(name.to_string(), tensor.to_device(device));
            } else if let Some(name) = key.strip_prefix("v.") {
                self.second
                    .insert(name.to_string(), tensor.to_device(device));
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn adam_minimises_a_quadratic_and_clips() {
        let x = Tensor::from_slice(&[3.0f32, -2.0]).set_requires_grad(true);
        let params = BTreeMap::from([("x".to_string(), x.shallow_clone())]);
        let mut adam = Adam::new(0.1, 1000.0);
        for _ in 0..300 {
            x.square().sum(Kind::Float).backward();
            adam.step(&params);
        }
        assert!(x.abs().max().double_value(&[]) < 0.05, "{x:?}");
        let mut clipped = Adam::new(0.1, 0.5);
        (&x * 100.0).sum(Kind::Float).backward();
        let norm = clipped.step(&params);
        assert!(norm > 100.0);
        assert_eq!(clipped.step, 1);
    }
}
