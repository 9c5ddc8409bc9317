//! `lps imagine`: what a served bundle imagines for a recorded state, as one filmstrip. A demo
//! state of a robomimic dataset, its demonstrated chunk among perturbed copies (the demo loop's
//! construction, [`super::replay`]), sent to the `Imagine` RPC; the picture puts, for each
//! camera, the frames the demonstrator's camera really saw over the chunk above the frames the
//! world model imagines for each plan, plans in rows, steps in columns.

use super::loadgen::{connect, model_info};
use super::replay::DemoObservations;
use crate::api::CameraImage;
use crate::wire::proto;
use std::path::PathBuf;

/// What to imagine and where to draw it.
#[derive(Debug, Clone)]
pub struct ImagineOptions {
    /// `http://host:port` of the server.
    pub addr: String,
    /// TLS and token.
    pub access: super::access::ClientAccess,
    /// The robomimic dataset the state comes from.
    pub observations: PathBuf,
    /// The demo loop step whose state is imagined (demo `step % demos`).
    pub step: usize,
    /// Plans (the demonstrated chunk and `plans - 1` perturbed copies), at most 16.
    pub plans: usize,
    /// The filmstrip PNG to write.
    pub out: PathBuf,
    /// Screen pixels per model pixel in the filmstrip.
    pub zoom: usize,
}

/// One plan of the answer.
#[derive(Debug, Clone)]
pub struct ImaginedPlan {
    /// Its score.
    pub score: f32,
    /// Whether it is the demonstrated chunk.
    pub demonstrated: bool,
    /// Mean squared error per pixel (in [0, 1] units) of its imagined frames against the frames
    /// the demonstrator's cameras saw: the world model's prediction error for the demonstrated
    /// chunk, and how far a perturbed plan's imagination departs from the demonstration.
    pub mse_to_real: f64,
}

/// What `lps imagine` measured.
#[derive(Debug, Clone)]
pub struct ImagineReport {
    /// `demo_N t=K` of the state.
    pub label: String,
    /// Every plan, in request order.
    pub plans: Vec<ImaginedPlan>,
}

/// Asks the server to imagine the plans of one demo state and writes the filmstrip.
pub async fn imagine(options: &ImagineOptions) -> crate::Result<ImagineReport> {
    use crate::Error;
    // What the answer got wrong is the server's doing.
    let server =
        |reason: String| Error::remote(format!("steering server {}", options.addr), reason);
    let mut client = connect(&options.addr, &options.access).await?;
    let info = model_info(&mut client, &options.access).await?;
    let demos = DemoObservations::load(&options.observations, &info)?;
    if demos.is_empty() {
        let file = options.observations.display().to_string();
        return Err(Error::data(file, "data", "no demos"));
    }
    let horizon = info.horizon as usize;
    let built = demos.request(options.step, options.plans, horizon);
    let real = demos.future_frames(options.step, horizon);
    let mut call = tonic::Request::new(proto::ImagineRequest {
        observation: built.request.observation,
        plans: built.request.plans,
    });
    options.access.authorize(&mut call)?;
    let reply = client
        .imagine(call)
        .await
        .map_err(|s| server(format!("Imagine: {}: {}", s.code(), s.message())))?
        .into_inner();
    let size = info.image_size as usize;
    // imagined[camera][plan][step]: RGB bytes.
    let mut imagined = vec![vec![vec![Vec::new(); horizon]; options.plans]; info.cameras.len()];
    for frame in &reply.frames {
        let camera = info
            .cameras
            .iter()
            .position(|c| *c == frame.camera)
            .ok_or_else(|| {
                server(format!(
                    "the answer has a frame of unknown camera {}",
                    frame.camera
                ))
            })?;
        let (plan, step) = (frame.plan as usize, frame.step as usize);
        if plan >= options.plans || step >= horizon {
            return Err(server(format!(
                "the answer has a frame of plan {plan} step {step}"
            )));
        }
        let picture = image::load_from_memory(&frame.png)
            .map_err(|e| server(format!("frame of plan {plan} step {step}: {e}")))?
            .to_rgb8();
        if picture.width() as usize != size || picture.height() as usize != size {
            return Err(server(format!(
                "frame of plan {plan} step {step} is {}x{}, the model's size is {size}",
                picture.width(),
                picture.height()
            )));
        }
        imagined[camera][plan][step] = picture.into_raw();
    }
    let real_of = |camera: &str, step: usize| -> crate::Result<&CameraImage> {
        real[step]
            .iter()
            .find(|image| image.name == camera)
            .ok_or_else(|| {
                let file = options.observations.display().to_string();
                Error::data(file, camera, "no frame of this camera")
            })
    };
    let mse_to_real = |plan: usize| -> crate::Result<f64> {
        let (mut sum, mut count) = (0.0, 0usize);
        for (camera, per_plan) in info.cameras.iter().zip(&imagined) {
            for (step, frame) in per_plan[plan].iter().enumerate() {
                let truth = real_of(camera, step)?;
                if frame.len() != truth.pixels.len() {
                    return Err(server(format!(
                        "no imagined {camera} frame for plan {plan} step {step}"
                    )));
                }
                sum += frame
                    .iter()
                    .zip(&truth.pixels)
                    .map(|(a, b)| ((*a as f64 - *b as f64) / 255.0).powi(2))
                    .sum::<f64>();
                count += frame.len();
            }
        }
        Ok(sum / count.max(1) as f64)
    };
    let plans = (0..options.plans)
        .map(|plan| {
            Ok(ImaginedPlan {
                score: reply.scores.get(plan).copied().unwrap_or(f32::NAN),
                demonstrated: plan == built.demonstrated,
                mse_to_real: mse_to_real(plan)?,
            })
        })
        .collect::<crate::Result<Vec<_>>>()?;
    let mut rows = Vec::new();
    for (c, camera) in info.cameras.iter().enumerate() {
        let truth: Vec<&[u8]> = (0..horizon)
            .map(|step| real_of(camera, step).map(|image| image.pixels.as_slice()))
            .collect::<Result<_, _>>()?;
        rows.push(Row {
            frames: truth,
            marker: REAL,
        });
        for (plan, frames) in imagined[c].iter().enumerate() {
            rows.push(Row {
                frames: frames.iter().map(Vec::as_slice).collect(),
                marker: if plan == built.demonstrated {
                    DEMONSTRATED
                } else {
                    PERTURBED
                },
            });
        }
    }
    filmstrip(&rows, size, options.zoom.max(1))
        .save(&options.out)
        .map_err(|e| Error::unwritable(&options.out, e))?;
    Ok(ImagineReport {
        label: built.label,
        plans,
    })
}

/// The left marker of the real frames' row.
pub const REAL: [u8; 3] = [40, 90, 220];
/// ... of the demonstrated chunk's imagination.
pub const DEMONSTRATED: [u8; 3] = [40, 180, 60];
/// ... of a perturbed plan's imagination.
pub const PERTURBED: [u8; 3] = [150, 150, 150];

/// One row of a filmstrip: square RGB frames left to right, and the colour of its left marker.
pub struct Row<'a> {
    /// `size x size x 3` bytes each.
    pub frames: Vec<&'a [u8]>,
    /// The marker's colour.
    pub marker: [u8; 3],
}

/// Rows of `size`-pixel frames, each pixel drawn `zoom x zoom`, a marker column on the left
/// and a 2-pixel gap between frames and rows.
pub fn filmstrip(rows: &[Row<'_>], size: usize, zoom: usize) -> image::RgbImage {
    let (cell, gap, marker) = (size * zoom, 2, 6);
    let columns = rows.iter().map(|r| r.frames.len()).max().unwrap_or(0);
    let width = marker + gap + columns * (cell + gap);
    let height = rows.len() * (cell + gap);
    let mut canvas = image::RgbImage::from_pixel(width as u32, height as u32, image::Rgb([255; 3]));
    for (r, row) in rows.iter().enumerate() {
        let top = r * (cell + gap);
        for y in 0..cell {
            for x in 0..marker {
                canvas.put_pixel(x as u32, (top + y) as u32, image::Rgb(row.marker));
            }
        }
        for (c, frame) in row.frames.iter().enumerate() {
            let left = marker + gap + c * (cell + gap);
            for y in 0..cell {
                for x in 0..cell {
                    let at = ((y / zoom) * size + x / zoom) * 3;
                    if let Some(rgb) = frame.get(at..at + 3) {
                        canvas.put_pixel(
                            (left + x) as u32,
                            (top + y) as u32,
                            image::Rgb([rgb[0], rgb[1], rgb[2]]),
                        );
                    }
                }
            }
        }
    }
    canvas
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_filmstrip_places_every_frame_and_marker() {
        let red = [255u8, 0, 0].repeat(4);
        let blue = [0u8, 0, 255].repeat(4);
        let rows = [
            Row {
                frames: vec![&red, &blue],
                marker: REAL,
            },
            Row {
                frames: vec![&blue],
                marker: DEMONSTRATED,
            },
        ];
        let picture = filmstrip(&rows, 2, 3);
        // marker 6 + gap 2 + 2 frames of 6 px with their gaps; 2 rows of 6 px + gaps.
        assert_eq!((picture.width(), picture.height()), (6 + 2 + 2 * 8, 2 * 8));
        assert_eq!(picture.get_pixel(0, 0).0, REAL);
        assert_eq!(picture.get_pixel(0, 8).0, DEMONSTRATED);
        assert_eq!(picture.get_pixel(8, 0).0, [255, 0, 0]);
        assert_eq!(picture.get_pixel(8 + 8, 5).0, [0, 0, 255]);
        assert_eq!(picture.get_pixel(8, 8).0, [0, 0, 255]);
        // Row 1 has one frame: the second column stays background.
        assert_eq!(picture.get_pixel(8 + 8, 8).0, [255, 255, 255]);
    }
}
