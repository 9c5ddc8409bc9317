//! One episode of training data, and the pixel and flow resizing every reader shares.

use tch::{Kind, Tensor};

/// One episode, resized to the model's square image size S.
#[derive(Debug)]
pub struct Episode {
    /// Where it came from (`file.hdf5:demo_3`), for messages.
    pub name: String,
    /// Frames, `[T, cameras, 3, S, S]` uint8, cameras in the model's order.
    pub frames: Tensor,
    /// Normalizable actions `[T, A]` float32 in raw units (robomimic: action t leads from
    /// frame t to t+1), when the source has them.
    pub actions: Option<Tensor>,
    /// The robot's proprioception `[T, P]` float32 in raw units (the bundle's keys
    /// concatenated), when it was asked for.
    pub proprio: Option<Tensor>,
    /// The bundle's training-only reconstruction targets `[T, G]` float32 in raw units (e.g.
    /// the object's pose), when they were asked for.
    pub targets: Option<Tensor>,
    /// Rewards `[T]` float32, when the source has them.
    pub rewards: Option<Tensor>,
    /// Episode-end flags `[T]` float32 (1 at the last step), when the source has them.
    pub dones: Option<Tensor>,
    /// Optical flow from frame t to t+1, `[T - 1, 2 * cameras, S, S]` float32, in pixels of the
    /// resized frames (dx, dy per camera), once computed or loaded.
    pub flow: Option<Tensor>,
}

impl Episode {
    /// Number of steps T.
    pub fn len(&self) -> usize {
        self.frames.size()[0] as usize
    }

    /// Whether the episode has no steps (never true for a loaded episode).
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
}

/// `[T, H, W, 3]` uint8 frames -> `[T, 3, size, size]` uint8 (bilinear, antialiased when
/// shrinking).
pub fn resize_frames(frames: &Tensor, size: i64) -> Tensor {
    let (h, w) = (frames.size()[1], frames.size()[2]);
    let x = frames.permute([0, 3, 1, 2]).to_kind(Kind::Float);
    let x = if h == size && w == size {
        x
    } else if h > size || w > size {
        x.internal_upsample_bilinear2d_aa([size, size], false, None, None)
    } else {
        x.upsample_bilinear2d([size, size], false, None, None)
    };
    x.round().clamp(0.0, 255.0).to_kind(Kind::Uint8)
}

/// Frames `[.., 3, S, S]` uint8 -> float in [-0.5, 0.5] (the encoder's input).
pub fn to_model_pixels(frames: &Tensor) -> Tensor {
    frames.to_kind(Kind::Float) / 255.0 - 0.5
}

/// One stored frame `[cameras, 3, S, S]` uint8 -> an observation's camera images (HxWx3).
pub fn frame_images(frame: &Tensor, cameras: &[String]) -> Vec<crate::api::CameraImage> {
    let size = frame.size()[2] as usize;
    cameras
        .iter()
        .enumerate()
        .map(|(c, name)| {
            let hwc = frame.get(c as i64).permute([1, 2, 0]).contiguous();
            let mut pixels = vec![0u8; hwc.numel()];
            hwc.copy_data(&mut pixels, hwc.numel());
            crate::api::CameraImage {
                name: name.clone(),
                height: size,
                width: size,
                pixels,
            }
        })
        .collect()
}

/// Flow `[N, 2, H, W]` in pixels of H x W -> `[N, 2, size, size]` in pixels of the new size.
pub fn resize_flow(flow: &Tensor, size: i64) -> Tensor {
    let (h, w) = (flow.size()[2], flow.size()[3]);
    if h == size && w == size {
        return flow.to_kind(Kind::Float);
    }
    let resized = flow
        .to_kind(Kind::Float)
        .upsample_bilinear2d([size, size], false, None, None);
    let scale =
        Tensor::from_slice(&[size as f32 / w as f32, size as f32 / h as f32]).reshape([1, 2, 1, 1]);
    resized * scale
}
