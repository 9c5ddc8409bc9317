//! The `Imagine` answer's pictures: every imagined frame encoded as PNG.

use super::proto;
use tonic::Status;

/// Every imagined frame as PNG, plan-major, then step, then camera.
pub fn encode_frames(
    imagined: &[crate::api::ImaginedFrames],
    plans: usize,
    horizon: usize,
) -> Result<Vec<proto::ImaginedFrame>, Status> {
    use image::ImageEncoder;
    let mut frames = Vec::with_capacity(plans * horizon * imagined.len());
    for plan in 0..plans {
        for step in 0..horizon {
            for camera in imagined {
                let mut png = Vec::new();
                let size = camera.size as u32;
                image::codecs::png::PngEncoder::new(&mut png)
                    .write_image(
                        camera.frame(plan, step, horizon),
                        size,
                        size,
                        image::ExtendedColorType::Rgb8,
                    )
                    .map_err(|e| Status::internal(format!("PNG encoding failed: {e}")))?;
                frames.push(proto::ImaginedFrame {
                    plan: plan as u32,
                    step: step as u32,
                    camera: camera.camera.clone(),
                    png,
                });
            }
        }
    }
    Ok(frames)
}
