//! Fixed-length training windows from weighted sources, deterministic for a (seed, step):
//! the batch of step k is a pure function of the seed and k, so a resumed run sees exactly
//! the data an uninterrupted one would have. Windows never cross an episode boundary.

use super::source::Source;
use super::{Episode, to_model_pixels};
use tch::{Device, Kind, Tensor};

/// SplitMix64: a tiny, well-mixed PRNG; enough for picking windows.
#[derive(Debug, Clone)]
pub struct SplitMix(u64);

impl SplitMix {
    /// A generator for `(seed, stream)`.
    pub fn new(seed: u64, stream: u64) -> Self {
        let mut g = Self(seed ^ stream.wrapping_mul(0x9e37_79b9_7f4a_7c15));
        g.next_u64();
        g
    }

    /// The next 64 random bits.
    pub fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9e37_79b9_7f4a_7c15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
        z ^ (z >> 31)
    }

    /// Uniform in [0, 1).
    pub fn unit(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 / (1u64 << 53) as f64
    }

    /// Uniform in 0..n (n > 0).
    pub fn below(&mut self, n: usize) -> usize {
        (self.next_u64() % n as u64) as usize
    }
}

/// One training batch, `[B, L, ...]`, on the training device.
#[derive(Debug)]
pub struct Batch {
    /// Per camera, `[B, L, 3, S, S]` float in [-0.5, 0.5].
    pub images: Vec<Tensor>,
    /// `[B, L, A]` raw actions (finetuning).
    pub actions: Option<Tensor>,
    /// `[B, L, P]` raw proprioception, when every window's episode has it.
    pub proprio: Option<Tensor>,
    /// `[B, L, G]` raw reconstruction targets, when every window's episode has them.
    pub targets: Option<Tensor>,
    /// `[B, L - 1, 2 * cameras, S, S]` flow between consecutive frames (pretraining).
    pub flow: Option<Tensor>,
    /// `[B, L]` rewards, 0 where the source has none.
    pub rewards: Tensor,
    /// `[B, L]` 1 where the step continues, 0 at episode ends.
    pub continues: Tensor,
    /// `[B, L]` 1 where the source has rewards and dones (the reward/continue loss mask).
    pub labelled: Tensor,
}

/// Draws windows from sources by weight.
#[derive(Debug)]
pub struct Sampler<'a> {
    sources: &'a [Source],
    /// Per source, indices of episodes long enough for a window.
    eligible: Vec<Vec<usize>>,
    cumulative: Vec<f64>,
    length: usize,
    seed: u64,
}

impl<'a> Sampler<'a> {
    /// A sampler of windows of `length` steps; fails when no episode is long enough.
    pub fn new(sources: &'a [Source], length: usize, seed: u64) -> crate::Result<Self> {
        let eligible: Vec<Vec<usize>> = sources
            .iter()
            .map(|s| {
                s.episodes
                    .iter()
                    .enumerate()
                    .filter(|(_, e)| e.len() >= length)
                    .map(|(i, _)| i)
                    .collect()
            })
            .collect();
        let mut cumulative = Vec::new();
        let mut total = 0.0;
        for (source, ok) in sources.iter().zip(&eligible) {
            total += if ok.is_empty() {
                0.0
            } else {
                source.spec.weight
            };
            cumulative.push(total);
        }
        if total == 0.0 {
            let longest = sources
                .iter()
                .flat_map(|s| s.episodes.iter().map(Episode::len))
                .max()
                .unwrap_or(0);
            return Err(crate::Error::usage(
                format!("a window of {length} steps"),
                format!(
                    "no episode has {length} steps (the longest has {longest}); lower --seq-len"
                ),
            ));
        }
        Ok(Self {
            sources,
            eligible,
            cumulative,
            length,
            seed,
        })
    }

    /// `(source, episode, start)` of window `index` of step `step`.
    pub fn window(&self, step: u64, index: usize) -> (usize, usize, usize) {
        let mut rng = SplitMix::new(self.seed, step.wrapping_mul(1 << 20) + index as u64);
        let total = self.cumulative.last().copied().unwrap_or(1.0);
        let pick = rng.unit() * total;
        let source = self
            .cumulative
            .iter()
            .position(|c| pick < *c)
            .unwrap_or(self.cumulative.len() - 1);
        let episodes = &self.eligible[source];
        let episode = episodes[rng.below(episodes.len())];
        let len = self.sources[source].episodes[episode].len();
        (source, episode, rng.below(len - self.length + 1))
    }

    /// The batch of `step`: `batch` windows, on `device`.
    pub fn batch(&self, step: u64, batch: usize, device: Device) -> Batch {
        let l = self.length as i64;
        let mut images: Vec<Vec<Tensor>> = Vec::new();
        let (mut actions, mut flows, mut rewards, mut continues, mut labelled) =
            (Vec::new(), Vec::new(), Vec::new(), Vec::new(), Vec::new());
        let (mut proprio, mut targets) = (Vec::new(), Vec::new());
        for index in 0..batch {
            let (s, e, start) = self.window(step, index);
            let episode = &self.sources[s].episodes[e];
            let frames = episode.frames.narrow(0, start as i64, l);
            let cameras = frames.size()[1];
            if images.is_empty() {
                images = (0..cameras).map(|_| Vec::new()).collect();
            }
            for (c, list) in images.iter_mut().enumerate() {
                list.push(frames.select(1, c as i64));
            }
            if let Some(a) = &episode.actions {
                actions.push(a.narrow(0, start as i64, l));
            }
            if let Some(p) = &episode.proprio {
                proprio.push(p.narrow(0, start as i64, l));
            }
            if let Some(g) = &episode.targets {
                targets.push(g.narrow(0, start as i64, l));
            }
            if let Some(f) = &episode.flow {
                flows.push(f.narrow(0, start as i64, l - 1));
            }
            match (&episode.rewards, &episode.dones) {
                (Some(r), Some(d)) => {
                    rewards.push(r.narrow(0, start as i64, l));
                    continues.push(1.0 - d.narrow(0, start as i64, l));
                    labelled.push(Tensor::ones([l], (Kind::Float, Device::Cpu)));
                }
                _ => {
                    rewards.push(Tensor::zeros([l], (Kind::Float, Device::Cpu)));
                    continues.push(Tensor::ones([l], (Kind::Float, Device::Cpu)));
                    labelled.push(Tensor::zeros([l], (Kind::Float, Device::Cpu)));
                }
            }
        }
        let stack = |list: &[Tensor]| Tensor::stack(list, 0).to_device(device);
        Batch {
            images: images
                .iter()
                .map(|list| to_model_pixels(&stack(list)))
                .collect(),
            actions: (actions.len() == batch).then(|| stack(&actions)),
            proprio: (proprio.len() == batch).then(|| stack(&proprio)),
            targets: (targets.len() == batch).then(|| stack(&targets)),
            flow: (flows.len() == batch).then(|| stack(&flows)),
            rewards: stack(&rewards),
            continues: stack(&continues),
            labelled: stack(&labelled),
        }
    }
}
