//! Dense optical flow, the pretraining transition input (SPEC "Three phases").
//!
//! When a dataset carries flow (precomputed with GMFlow or RAFT) lps uses it (see
//! `data::robomimic` for the key layout); otherwise it runs this estimator, a coarse-to-fine
//! pyramidal Lucas-Kanade on libtorch tensors (so on the GPU when the frames are there): for
//! each pyramid level, warp frame t+1 by the current flow, solve the 2x2 least-squares system
//! of brightness constancy over a window at every pixel, and add the update; a few iterations
//! per level, the flow box-smoothed after each update and doubled on the way up. `flow(x) = (dx, dy)` in pixels means the content
//! at `x` in frame t is at `x + flow(x)` in frame t+1.

use tch::{Kind, Tensor};

/// Bumped whenever the estimator's output changes, so cached flow is recomputed.
pub const ESTIMATOR_VERSION: u32 = 2;

/// Knobs of the estimator.
#[derive(Debug, Clone, Copy)]
pub struct LucasKanade {
    /// Pyramid levels (each halves the size); stops early at 8 px.
    pub levels: usize,
    /// Gauss-Newton iterations per level.
    pub iterations: usize,
    /// Side of the square window the least-squares sums run over (odd).
    pub window: i64,
    /// Tikhonov term on the structure tensor's diagonal: keeps flat regions at ~0 flow.
    pub regularization: f64,
    /// Side of the box filter applied to the flow after every update. Per-pixel solutions
    /// are otherwise free to develop a high-frequency oscillation through the warp (measured:
    /// the spread of a uniform shift's estimate grows 10x in 12 iterations without it, and
    /// stays at 0.05 px with a 5x5 box); it also blurs motion boundaries by that much.
    pub smoothing: i64,
}

impl Default for LucasKanade {
    fn default() -> Self {
        Self {
            levels: 3,
            iterations: 5,
            window: 7,
            regularization: 1e-4,
            smoothing: 5,
        }
    }
}

fn kernel(values: &[f32], shape: [i64; 4], like: &Tensor) -> Tensor {
    Tensor::from_slice(values)
        .reshape(shape)
        .to_device(like.device())
}

fn blur(x: &Tensor) -> Tensor {
    let k = kernel(
        &[1.0, 2.0, 1.0, 2.0, 4.0, 2.0, 1.0, 2.0, 1.0].map(|v| v / 16.0),
        [1, 1, 3, 3],
        x,
    );
    x.replication_pad2d([1, 1, 1, 1])
        .conv2d(&k, None::<Tensor>, [1, 1], [0, 0], [1, 1], 1)
}

fn gradients(x: &Tensor) -> (Tensor, Tensor) {
    let padded = x.replication_pad2d([1, 1, 1, 1]);
    let dx = kernel(&[-0.5, 0.0, 0.5], [1, 1, 1, 3], x);
    let dy = kernel(&[-0.5, 0.0, 0.5], [1, 1, 3, 1], x);
    let ix =
        padded
            .narrow(2, 1, x.size()[2])
            .conv2d(&dx, None::<Tensor>, [1, 1], [0, 0], [1, 1], 1);
    let iy =
        padded
            .narrow(3, 1, x.size()[3])
            .conv2d(&dy, None::<Tensor>, [1, 1], [0, 0], [1, 1], 1);
    (ix, iy)
}

/// Samples `image` `[N, C, H, W]` at `x + flow(x)` (bilinear, border padding).
pub fn warp(image: &Tensor, flow: &Tensor) -> Tensor {
    let (n, h, w) = (image.size()[0], image.size()[2], image.size()[3]);
    let opts = (Kind::Float, image.device());
    let xs = Tensor::arange(w, opts)
        .view([1, 1, w])
        .expand([n, h, w], false);
    let ys = Tensor::arange(h, opts)
        .view([1, h, 1])
        .expand([n, h, w], false);
    let gx = (xs + flow.select(1, 0)) * (2.0 / (w - 1).max(1) as f64) - 1.0;
    let gy = (ys + flow.select(1, 1)) * (2.0 / (h - 1).max(1) as f64) - 1.0;
    let grid = Tensor::stack(&[gx, gy], -1);
    image.grid_sampler(&grid, 0, 1, true)
}

fn box_mean(x: &Tensor, window: i64) -> Tensor {
    x.avg_pool2d(
        [window, window],
        [1, 1],
        [window / 2, window / 2],
        false,
        false,
        None::<i64>,
    )
}

impl LucasKanade {
    /// Flow from `prev` to `next`, both `[N, 1, H, W]` grayscale in [0, 1]; `[N, 2, H, W]`.
    pub fn estimate(&self, prev: &Tensor, next: &Tensor) -> Tensor {
        tch::no_grad(|| {
            let mut p0 = vec![blur(prev)];
            let mut p1 = vec![blur(next)];
            while p0.len() < self.levels.max(1)
                && p0
                    .last()
                    .is_some_and(|t| t.size()[2] >= 16 && t.size()[3] >= 16)
            {
                let (a, b) = (
                    p0.last().map(|t| {
                        blur(t).avg_pool2d([2, 2], [2, 2], [0, 0], false, true, None::<i64>)
                    }),
                    p1.last().map(|t| {
                        blur(t).avg_pool2d([2, 2], [2, 2], [0, 0], false, true, None::<i64>)
                    }),
                );
                if let (Some(a), Some(b)) = (a, b) {
                    p0.push(a);
                    p1.push(b);
                }
            }
            let coarsest = &p0[p0.len() - 1];
            let mut flow = Tensor::zeros(
                [
                    coarsest.size()[0],
                    2,
                    coarsest.size()[2],
                    coarsest.size()[3],
                ],
                (Kind::Float, prev.device()),
            );
            for level in (0..p0.len()).rev() {
                let (i0, i1) = (&p0[level], &p1[level]);
                let (h, w) = (i0.size()[2], i0.size()[3]);
                if flow.size()[2] != h || flow.size()[3] != w {
                    let (fh, fw) = (flow.size()[2], flow.size()[3]);
                    let scale = Tensor::from_slice(&[w as f32 / fw as f32, h as f32 / fh as f32])
                        .reshape([1, 2, 1, 1])
                        .to_device(flow.device());
                    flow = flow.upsample_bilinear2d([h, w], false, None, None) * scale;
                }
                for _ in 0..self.iterations {
                    let warped = warp(i1, &flow);
                    let (ix, iy) = gradients(&((i0 + &warped) * 0.5));
                    let it = &warped - i0;
                    let a11 = box_mean(&(&ix * &ix), self.window) + self.regularization;
                    let a22 = box_mean(&(&iy * &iy), self.window) + self.regularization;
                    let a12 = box_mean(&(&ix * &iy), self.window);
                    let b1 = -box_mean(&(&ix * &it), self.window);
                    let b2 = -box_mean(&(&iy * &it), self.window);
                    let det = &a11 * &a22 - &a12 * &a12;
                    let du = ((&a22 * &b1 - &a12 * &b2) / &det).clamp(-1.0, 1.0);
                    let dv = ((&a11 * &b2 - &a12 * &b1) / &det).clamp(-1.0, 1.0);
                    flow = box_mean(&(flow + Tensor::cat(&[du, dv], 1)), self.smoothing);
                }
            }
            flow
        })
    }
}

/// `[N, 3, H, W]` uint8 RGB -> `[N, 1, H, W]` luminance in [0, 1].
pub fn luminance(frames: &Tensor) -> Tensor {
    let x = frames.to_kind(Kind::Float) / 255.0;
    let w = Tensor::from_slice(&[0.299f32, 0.587, 0.114])
        .reshape([1, 3, 1, 1])
        .to_device(x.device());
    (x * w).sum_dim_intlist(1, true, Kind::Float)
}

/// Flow between consecutive frames of an episode `[T, cameras, 3, S, S]` uint8 ->
/// `[T - 1, 2 * cameras, S, S]` (dx, dy per camera), with the default estimator.
pub fn episode_flow(frames: &Tensor) -> Tensor {
    let (t, cameras) = (frames.size()[0], frames.size()[1]);
    let estimator = LucasKanade::default();
    let per_camera: Vec<Tensor> = (0..cameras)
        .map(|c| {
            let gray = luminance(&frames.select(1, c));
            if t < 2 {
                return Tensor::zeros(
                    [0, 2, gray.size()[2], gray.size()[3]],
                    (Kind::Float, gray.device()),
                );
            }
            estimator.estimate(&gray.narrow(0, 0, t - 1), &gray.narrow(0, 1, t - 1))
        })
        .collect();
    Tensor::cat(&per_camera, 1)
}

#[cfg(test)]
mod tests {
    use super::*;
    use tch::Device;

    fn texture(size: i64) -> Tensor {
        tch::manual_seed(5);
        let mut x = Tensor::rand([1, 1, size, size], (Kind::Float, Device::Cpu));
        for _ in 0..3 {
            x = blur(&x);
        }
        let (lo, hi) = (x.min().double_value(&[]), x.max().double_value(&[]));
        (x - lo) / (hi - lo)
    }

    fn interior(t: &Tensor, border: i64) -> Tensor {
        let (h, w) = (t.size()[2], t.size()[3]);
        t.narrow(2, border, h - 2 * border)
            .narrow(3, border, w - 2 * border)
    }

    /// Mean endpoint error between two flow fields, away from the border.
    fn endpoint_error(a: &Tensor, b: &Tensor) -> f64 {
        let d = interior(&(a - b), 8);
        (d.select(1, 0).square() + d.select(1, 1).square())
            .sqrt()
            .mean(Kind::Float)
            .double_value(&[])
    }

    #[test]
    fn a_known_subpixel_shift_is_recovered_within_a_tenth_of_a_pixel() {
        let prev = texture(64);
        let truth = Tensor::from_slice(&[1.5f32, -0.75])
            .reshape([1, 2, 1, 1])
            .expand([1, 2, 64, 64], false)
            .contiguous();
        let next = warp(&prev, &(-&truth));
        let flow = LucasKanade::default().estimate(&prev, &next);
        let error = endpoint_error(&flow, &truth);
        eprintln!("mean endpoint error {error:.3} px");
        assert!(
            error < 0.1,
            "mean endpoint error {error} px for a (1.5, -0.75) px shift"
        );
    }

    #[test]
    fn a_small_rotation_is_recovered_within_a_quarter_pixel() {
        let size = 64;
        let prev = texture(size);
        let angle = 3.0f64.to_radians();
        let c = (size - 1) as f64 / 2.0;
        let opts = (Kind::Float, Device::Cpu);
        let xs = Tensor::arange(size, opts)
            .view([1, size])
            .expand([size, size], false)
            - c;
        let ys = Tensor::arange(size, opts)
            .view([size, 1])
            .expand([size, size], false)
            - c;
        // Forward flow u(x) = R (x - c) + c - x; the next frame samples prev at R^-1 (y - c) + c.
        let (cos, sin) = (angle.cos(), angle.sin());
        let fwd_x = &xs * cos - &ys * sin - &xs;
        let fwd_y = &xs * sin + &ys * cos - &ys;
        let inv_x = &xs * cos + &ys * sin - &xs;
        let inv_y = -&xs * sin + &ys * cos - &ys;
        let truth = Tensor::stack(&[fwd_x, fwd_y], 0).unsqueeze(0);
        let next = warp(&prev, &Tensor::stack(&[inv_x, inv_y], 0).unsqueeze(0));
        let flow = LucasKanade::default().estimate(&prev, &next);
        let error = endpoint_error(&flow, &truth);
        eprintln!("mean endpoint error {error:.3} px");
        assert!(
            error < 0.25,
            "mean endpoint error {error} px for a 3 degree rotation (up to 1.7 px)"
        );
    }

    #[test]
    fn episode_flow_has_one_field_per_transition_and_camera() {
        let frames = (Tensor::rand([4, 2, 3, 16, 16], (Kind::Float, Device::Cpu)) * 255.0)
            .to_kind(Kind::Uint8);
        assert_eq!(episode_flow(&frames).size(), vec![3, 4, 16, 16]);
    }
}
