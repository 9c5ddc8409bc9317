//! Tiny PNG line plots with the `image` crate (no text: no font is shipped): loss curves of
//! training runs and the value preview. Each series is scaled to its own min..max, so curves
//! of different magnitudes share one picture; the caller documents the colours.

use std::path::Path;

/// Draws a straight line between consecutive points (pixel coordinates).
pub fn line(canvas: &mut image::RgbImage, points: &[(f32, f32)], color: [u8; 3]) {
    for pair in points.windows(2) {
        let ((x0, y0), (x1, y1)) = (pair[0], pair[1]);
        let steps = ((x1 - x0).abs().max((y1 - y0).abs()) as usize).max(1);
        for s in 0..=steps {
            let f = s as f32 / steps as f32;
            let (x, y) = (x0 + f * (x1 - x0), y0 + f * (y1 - y0));
            if x >= 0.0 && y >= 0.0 && (x as u32) < canvas.width() && (y as u32) < canvas.height() {
                canvas.put_pixel(x as u32, y as u32, image::Rgb(color));
            }
        }
    }
}

/// Saves `series` (values, colour) as a 640x320 PNG, each series scaled to its own range.
pub fn save_curves(path: &Path, series: &[(Vec<f64>, [u8; 3])]) -> crate::Result<()> {
    let (w, h) = (640u32, 320u32);
    let mut canvas = image::RgbImage::from_pixel(w, h, image::Rgb([255, 255, 255]));
    for (values, color) in series {
        if values.len() < 2 {
            continue;
        }
        let (lo, hi) = values
            .iter()
            .fold((f64::MAX, f64::MIN), |(a, b), v| (a.min(*v), b.max(*v)));
        let span = (hi - lo).max(1e-12);
        let points: Vec<(f32, f32)> = values
            .iter()
            .enumerate()
            .map(|(i, v)| {
                (
                    10.0 + i as f32 * (w as f32 - 20.0) / (values.len() - 1) as f32,
                    10.0 + ((hi - v) / span) as f32 * (h as f32 - 20.0),
                )
            })
            .collect();
        line(&mut canvas, &points, *color);
    }
    canvas
        .save(path)
        .map_err(|e| crate::Error::unwritable(path, e))
}

/// The values of `key` in a JSONL log, in order.
pub fn series_from_log(path: &Path, key: &str) -> Vec<f64> {
    std::fs::read_to_string(path)
        .unwrap_or_default()
        .lines()
        .filter_map(|l| serde_json::from_str::<serde_json::Value>(l).ok())
        .filter_map(|v| v[key].as_f64())
        .collect()
}
