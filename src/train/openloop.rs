//! The standard Dreamer diagnostic: observe `context` frames, then imagine the rest of the
//! window from the transition inputs alone, and compare the decoded frames with the real ones
//! (and with the copy-the-last-context-frame baseline). Also drawn as a PNG.

use super::loss::{Transition, embed, observe, transition_inputs};
use crate::config::BundleConfig;
use crate::data::sampler::Batch;
use crate::model::{Draw, WorldModel};
use std::path::Path;
use tch::{Kind, Tensor};

/// Prediction errors over the imagined steps (MSE per pixel, frames in [-0.5, 0.5]).
#[derive(Debug, Clone, Copy)]
pub struct OpenLoop {
    /// The model's imagined frames vs the real ones.
    pub model_mse: f64,
    /// The last context frame repeated vs the real ones.
    pub copy_last_mse: f64,
}

/// Runs the diagnostic on `batch`; returns the errors and, per camera, `[B, L, 3, S, S]`
/// predictions (posterior reconstructions for the context, imagination after).
pub fn open_loop(
    model: &WorldModel,
    batch: &Batch,
    context: i64,
    transition: Transition,
    config: &BundleConfig,
) -> (OpenLoop, Vec<Tensor>) {
    tch::no_grad(|| {
        let (b, l) = (batch.images[0].size()[0], batch.images[0].size()[1]);
        let context = context.clamp(1, l - 1);
        let inputs = transition_inputs(model, batch, transition, &config.normalization);
        let embedded = embed(model, batch, config.proprio.as_ref());
        let (posts, _) = observe(model, &embedded, &inputs, context, Draw::Mode);
        let mut feats: Vec<Tensor> = posts.iter().map(|s| s.feat()).collect();
        let mut state = posts.into_iter().last().expect("context >= 1");
        for t in context..l {
            state = model
                .rssm
                .img_step(&state, &inputs.select(1, t - 1), Draw::Mode);
            feats.push(state.feat());
        }
        let feat = Tensor::stack(&feats, 1).flatten(0, 1);
        let predicted: Vec<Tensor> = model
            .decoder
            .forward(&feat)
            .into_iter()
            .map(|img| {
                img.reshape([b, l, 3, img.size()[2], img.size()[3]])
                    .clamp(-0.5, 0.5)
            })
            .collect();
        let (mut model_se, mut copy_se, mut count) = (0.0, 0.0, 0.0);
        for (pred, real) in predicted.iter().zip(&batch.images) {
            let future = real.narrow(1, context, l - context);
            let last = real.select(1, context - 1).unsqueeze(1);
            model_se += (pred.narrow(1, context, l - context) - &future)
                .square()
                .sum(Kind::Float)
                .double_value(&[]);
            copy_se += (last - &future).square().sum(Kind::Float).double_value(&[]);
            count += future.numel() as f64;
        }
        (
            OpenLoop {
                model_mse: model_se / count,
                copy_last_mse: copy_se / count,
            },
            predicted,
        )
    })
}

/// Draws up to 4 samples of the first camera: for each, a row of real frames and a row of
/// predicted frames (a red bar marks where imagination starts), scaled up 4x.
pub fn save_picture(
    path: &Path,
    real: &Tensor,
    predicted: &Tensor,
    context: i64,
) -> crate::Result<()> {
    let samples = real.size()[0].min(4);
    let (l, s) = (real.size()[1], real.size()[3]);
    let zoom = 4u32;
    let cell = s as u32 * zoom;
    let width = l as u32 * cell;
    let height = samples as u32 * 2 * cell;
    let mut canvas = image::RgbImage::new(width, height);
    let to_bytes = |t: &Tensor| -> Vec<u8> {
        let x = ((t.to_device(tch::Device::Cpu) + 0.5) * 255.0)
            .clamp(0.0, 255.0)
            .to_kind(Kind::Uint8)
            .permute([1, 2, 0])
            .contiguous();
        let mut bytes = vec![0u8; x.numel()];
        x.copy_data(&mut bytes, x.numel());
        bytes
    };
    for i in 0..samples {
        for (row, source) in [real, predicted].iter().enumerate() {
            for t in 0..l {
                let bytes = to_bytes(&source.get(i).get(t));
                for y in 0..cell {
                    for x in 0..cell {
                        let (py, px) = ((y / zoom) as usize, (x / zoom) as usize);
                        let o = (py * s as usize + px) * 3;
                        let mut pixel = image::Rgb([bytes[o], bytes[o + 1], bytes[o + 2]]);
                        if row == 1 && t == context && x < 2 {
                            pixel = image::Rgb([255, 0, 0]);
                        }
                        canvas.put_pixel(
                            t as u32 * cell + x,
                            (i as u32 * 2 + row as u32) * cell + y,
                            pixel,
                        );
                    }
                }
            }
        }
    }
    canvas
        .save(path)
        .map_err(|e| crate::Error::unwritable(path, e))
}
