//! The distributions of the DreamerV3 world model: symlog/symexp, the two-hot discrete
//! regression distribution, unimix categoricals with straight-through samples, and their KL.

use tch::{Kind, Tensor};

/// `sign(x) * ln(1 + |x|)`: compresses large magnitudes (DreamerV3 eq. 1).
pub fn symlog(x: &Tensor) -> Tensor {
    x.sign() * x.abs().log1p()
}

/// `sign(x) * (exp(|x|) - 1)`: the inverse of [`symlog`].
pub fn symexp(x: &Tensor) -> Tensor {
    x.sign() * x.abs().expm1()
}

/// Two-hot regression over evenly spaced bins in symlog space.
#[derive(Debug)]
pub struct TwoHot {
    /// Bin centres in symlog space, `[bins]`.
    bins: Tensor,
    low: f64,
    high: f64,
}

impl TwoHot {
    /// `count` bins spanning `[-range, range]` in symlog space, on `device`.
    pub fn new(count: i64, range: f64, device: tch::Device) -> Self {
        let bins = Tensor::linspace(-range, range, count, (Kind::Float, device));
        Self {
            bins,
            low: -range,
            high: range,
        }
    }

    /// Number of bins.
    pub fn len(&self) -> i64 {
        self.bins.size()[0]
    }

    /// Always false: a two-hot distribution has at least two bins.
    pub fn is_empty(&self) -> bool {
        false
    }

    /// Targets `[..]` (raw units) -> two-hot weights `[.., bins]` on the two bins around
    /// `symlog(target)`, clamped to the range.
    pub fn encode(&self, target: &Tensor) -> Tensor {
        let count = self.len();
        let y = symlog(target).clamp(self.low, self.high);
        let step = (self.high - self.low) / (count - 1) as f64;
        let position = (&y - self.low) / step;
        let below = position.floor().clamp(0.0, (count - 2) as f64);
        let weight_above = (&position - &below).clamp(0.0, 1.0).unsqueeze(-1);
        let below = below.to_kind(Kind::Int64);
        let above = &below + 1;
        let one_below = below.one_hot(count).to_kind(Kind::Float);
        let one_above = above.one_hot(count).to_kind(Kind::Float);
        one_below * (1.0 - &weight_above) + one_above * weight_above
    }

    /// Logits `[.., bins]` -> expected value in raw units: the probability-weighted mean of
    /// the bins in symlog space, symexp'd (as DreamerV3's `DiscDist.mean`).
    pub fn mean(&self, logits: &Tensor) -> Tensor {
        let probs = logits.softmax(-1, Kind::Float);
        symexp(&(probs * &self.bins).sum_dim_intlist(-1, false, Kind::Float))
    }

    /// Cross-entropy of the two-hot encoding of `target` under `logits` (the training loss).
    pub fn loss(&self, logits: &Tensor, target: &Tensor) -> Tensor {
        let weights = self.encode(target);
        -(weights * logits.log_softmax(-1, Kind::Float)).sum_dim_intlist(-1, false, Kind::Float)
    }
}

/// Softmax over the last axis mixed with a uniform distribution: `(1 - mix) p + mix / classes`.
/// Every class keeps at least `mix / classes` probability, so KL terms stay finite.
pub fn unimix_probs(raw_logits: &Tensor, mix: f64) -> Tensor {
    let classes = raw_logits.size().last().copied().unwrap_or(1) as f64;
    raw_logits.softmax(-1, Kind::Float) * (1.0 - mix) + mix / classes
}

/// A one-hot sample of `probs` `[.., classes]` whose gradient is that of `probs`
/// (straight-through estimator): forward value one-hot, backward identity.
pub fn straight_through_sample(probs: &Tensor) -> Tensor {
    let shape = probs.size();
    let classes = *shape.last().unwrap_or(&1);
    let flat = probs.reshape([-1, classes]);
    let index = flat.detach().multinomial(1, true).squeeze_dim(-1);
    let one_hot = index
        .one_hot(classes)
        .to_kind(probs.kind())
        .reshape(shape.as_slice());
    &one_hot + probs - probs.detach()
}

/// The most likely class of each categorical as a one-hot tensor (deterministic imagination);
/// `scores` may be logits or probabilities, `[.., classes]`.
pub fn mode_one_hot(scores: &Tensor) -> Tensor {
    let index = scores.argmax(-1, true);
    scores.zeros_like().scatter_value(-1, &index, 1.0)
}

/// `KL(p || q)` of factorised categoricals given as probabilities `[.., groups, classes]`,
/// summed over groups and classes.
pub fn categorical_kl(p: &Tensor, q: &Tensor) -> Tensor {
    (p * (p.log() - q.log())).sum_dim_intlist([-1, -2].as_slice(), false, Kind::Float)
}

#[cfg(test)]
mod tests {
    use super::*;
    use tch::Device;

    fn max_abs_diff(a: &Tensor, b: &Tensor) -> f64 {
        (a - b).abs().max().double_value(&[])
    }

    #[test]
    fn symlog_and_symexp_are_inverse() {
        let x = Tensor::from_slice(&[-1000.0f32, -3.5, -1e-3, 0.0, 1e-3, 2.0, 1234.5]);
        let back = symexp(&symlog(&x));
        assert!(max_abs_diff(&back, &x) / 1234.5 < 1e-5);
        assert_eq!(
            symlog(&Tensor::from_slice(&[0.0f32])).double_value(&[0]),
            0.0
        );
    }

    #[test]
    fn two_hot_round_trips_through_its_mean() {
        let twohot = TwoHot::new(255, 20.0, Device::Cpu);
        let targets = Tensor::from_slice(&[-50.0f32, -1.0, 0.0, 0.37, 1.0, 3.0, 400.0]);
        let weights = twohot.encode(&targets);
        assert_eq!(weights.size(), vec![7, 255]);
        let sums = weights.sum_dim_intlist(-1, false, Kind::Float);
        assert!(max_abs_diff(&sums, &Tensor::ones([7], (Kind::Float, Device::Cpu))) < 1e-6);
        // Weights as probabilities: log turns them into logits whose mean is the target.
        let decoded = twohot.mean(&(weights + 1e-12).log());
        let rel = ((&decoded - &targets).abs() / (targets.abs() + 1.0))
            .max()
            .double_value(&[]);
        assert!(rel < 1e-4, "decoded {decoded:?}");
    }

    #[test]
    fn two_hot_clamps_outside_the_range() {
        let twohot = TwoHot::new(11, 1.0, Device::Cpu);
        let weights = twohot.encode(&Tensor::from_slice(&[1e6f32]));
        assert_eq!(weights.double_value(&[0, 10]), 1.0);
    }

    #[test]
    fn unimix_keeps_a_floor_under_every_class() {
        let logits = Tensor::from_slice(&[100.0f32, -100.0, -100.0, -100.0]).reshape([1, 4]);
        let probs = unimix_probs(&logits, 0.01);
        let min = probs.min().double_value(&[]);
        assert!((min - 0.01 / 4.0).abs() < 1e-7, "min {min}");
        assert!((probs.sum(Kind::Float).double_value(&[]) - 1.0).abs() < 1e-6);
    }

    #[test]
    fn straight_through_is_one_hot_forward_and_identity_backward() {
        tch::manual_seed(1);
        let logits = Tensor::randn([5, 3, 6], (Kind::Float, Device::Cpu)).set_requires_grad(true);
        let probs = unimix_probs(&logits, 0.01);
        let sample = straight_through_sample(&probs);
        let sums = sample.sum_dim_intlist(-1, false, Kind::Float);
        assert!(max_abs_diff(&sums, &Tensor::ones([5, 3], (Kind::Float, Device::Cpu))) < 1e-6);
        // one_hot + p - p is one-hot up to float rounding.
        let values = sample.detach();
        assert!((&values - values.round()).abs().max().double_value(&[]) < 1e-6);
        // d(sum(sample * c))/d(logits) must equal d(sum(probs * c))/d(logits).
        let c = Tensor::randn([5, 3, 6], (Kind::Float, Device::Cpu));
        let g_sample =
            Tensor::run_backward(&[(&sample * &c).sum(Kind::Float)], &[&logits], true, false);
        let g_probs =
            Tensor::run_backward(&[(&probs * &c).sum(Kind::Float)], &[&logits], false, false);
        assert!(max_abs_diff(&g_sample[0], &g_probs[0]) < 1e-6);
    }

    #[test]
    fn kl_of_identical_distributions_is_zero_and_positive_otherwise() {
        tch::manual_seed(2);
        let p = unimix_probs(&Tensor::randn([4, 8, 8], (Kind::Float, Device::Cpu)), 0.01);
        let q = unimix_probs(&Tensor::randn([4, 8, 8], (Kind::Float, Device::Cpu)), 0.01);
        assert!(categorical_kl(&p, &p).abs().max().double_value(&[]) < 1e-5);
        assert!(categorical_kl(&p, &q).min().double_value(&[]) > 0.0);
    }

    #[test]
    fn mode_picks_the_largest_class() {
        let probs = Tensor::from_slice(&[0.1f32, 0.7, 0.2, 0.5, 0.3, 0.2]).reshape([2, 3]);
        let mode = mode_one_hot(&probs);
        assert_eq!(
            Vec::<f32>::try_from(mode.reshape([-1])).unwrap(),
            vec![0.0, 1.0, 0.0, 1.0, 0.0, 0.0]
        );
    }
}
