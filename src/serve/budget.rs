//! Admission by bytes: every request is charged, before any pixel is decoded, the memory its
//! declared sizes will hold (decoded images, their message bytes, its plans), and refused with
//! RESOURCE_EXHAUSTED when the budget has no room. The charge is a permit that lives as long as
//! the request's handler, so it comes back the moment the request finishes, is cancelled or
//! expires (a dropped handler drops it), and the engine frees a dead request's queued job at
//! the same moment (`engine::Engine::submit`).
//!
//! The charge is reckoned from headers only: a PNG or JPEG header states its size and colour
//! type in a few bytes, so a 50 KB file that declares 4096 x 4096 pixels is charged its 48 MiB
//! decoded (plus the decoder's own buffer) before anything is allocated for it.

use super::metric_names::{MEMORY_BUDGET, MEMORY_CHARGED};
use super::proto;
use std::sync::Arc;
use tokio::sync::{OwnedSemaphorePermit, Semaphore};

/// The unit of the budget's semaphore (tokio counts permits in `u32` per acquire).
const UNIT: u64 = 1024;

/// Fixed cost charged to every request on top of its declared sizes (message framing, the
/// decoded structs, the reply).
pub const REQUEST_OVERHEAD_BYTES: u64 = 64 * 1024;

/// The default budget: an eighth of the memory this process may use (the machine's, or its
/// container's cgroup limit when lower), at most 1 GiB, at least 64 MiB.
pub fn default_budget_bytes() -> u64 {
    let machine = machine_memory_bytes().unwrap_or(8 << 30);
    let total = cgroup_limit_bytes().map_or(machine, |limit| limit.min(machine));
    (total / 8).clamp(64 << 20, 1 << 30)
}

/// `MemTotal` of /proc/meminfo (Linux), or `None` where it cannot be read.
fn machine_memory_bytes() -> Option<u64> {
    let text = std::fs::read_to_string("/proc/meminfo").ok()?;
    let line = text.lines().find(|l| l.starts_with("MemTotal:"))?;
    let kib: u64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kib * 1024)
}

/// The memory limit of this process's cgroup (v2 `memory.max`, else v1
/// `memory.limit_in_bytes`), or `None` when unlimited or unreadable: a container's limit, which
/// /proc/meminfo does not show.
fn cgroup_limit_bytes() -> Option<u64> {
    [
        "/sys/fs/cgroup/memory.max",
        "/sys/fs/cgroup/memory/memory.limit_in_bytes",
    ]
    .iter()
    .find_map(|path| parse_limit(&std::fs::read_to_string(path).ok()?))
}

/// A cgroup limit file's value; `max` (v2) and v1's huge "no limit" value are `None`.
fn parse_limit(text: &str) -> Option<u64> {
    let bytes: u64 = text.trim().parse().ok()?;
    (bytes < 1 << 60).then_some(bytes)
}

/// What a request declares it will hold once decoded.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Declared {
    /// Bytes to charge.
    pub bytes: u64,
    /// Pixels over every image of the request (current frame and history).
    pub pixels: u64,
}

/// Reads the declared sizes of a request's images and plans without decoding any pixel. An
/// image whose header cannot be read is charged its encoded bytes only; decoding then fails
/// with the error that names it.
pub fn declared(
    observation: Option<&proto::Observation>,
    plans: Option<&proto::Tensor>,
) -> Declared {
    let mut total = Declared {
        bytes: REQUEST_OVERHEAD_BYTES,
        pixels: 0,
    };
    if let Some(plans) = plans {
        // The message's bytes and the decoded f32 values.
        total.bytes += 2 * plans.data.len() as u64;
    }
    let Some(observation) = observation else {
        return total;
    };
    let images = observation.images.iter().chain(
        observation
            .history
            .iter()
            .flat_map(|step| step.images.iter()),
    );
    for image in images {
        let one = image_bytes(image);
        total.bytes += one.bytes;
        total.pixels += one.pixels;
    }
    total
}

fn image_bytes(message: &proto::CameraImage) -> Declared {
    match &message.image {
        None => Declared::default(),
        // An image past the side limit is refused by decoding before any pixel buffer
        // exists, with the error that names its size: it costs only its message bytes.
        Some(proto::camera_image::Image::Raw(raw)) if !within_sides(raw.width, raw.height) => {
            Declared {
                bytes: raw.pixels.len() as u64,
                pixels: 0,
            }
        }
        Some(proto::camera_image::Image::Raw(raw)) => {
            let pixels = u64::from(raw.height) * u64::from(raw.width);
            // The message's pixels and the decoded copy.
            Declared {
                bytes: raw.pixels.len() as u64 + 3 * pixels,
                pixels,
            }
        }
        Some(proto::camera_image::Image::Encoded(bytes)) => {
            let header = image::ImageReader::new(std::io::Cursor::new(bytes.as_slice()))
                .with_guessed_format()
                .ok()
                .and_then(|r| r.into_decoder().ok());
            let Some(decoder) = header else {
                return Declared {
                    bytes: bytes.len() as u64,
                    pixels: 0,
                };
            };
            use image::ImageDecoder;
            let (w, h) = decoder.dimensions();
            if !within_sides(w, h) {
                return Declared {
                    bytes: bytes.len() as u64,
                    pixels: 0,
                };
            }
            let pixels = u64::from(w) * u64::from(h);
            // The encoded bytes, the decoder's buffer in the declared colour type, and the
            // RGB8 image kept for the model.
            let decoded = u64::from(decoder.color_type().bytes_per_pixel());
            Declared {
                bytes: bytes.len() as u64 + pixels * (decoded + 3),
                pixels,
            }
        }
    }
}

fn within_sides(width: u32, height: u32) -> bool {
    crate::api::rules::sides_within_bounds(width.into(), height.into())
}

/// What a decoded job's input still holds: its images' RGB bytes and its plans' f32 values,
/// plus [`REQUEST_OVERHEAD_BYTES`].
pub fn retained_bytes(input: &crate::api::Checked) -> u64 {
    REQUEST_OVERHEAD_BYTES
        + (input.observation().images())
            .map(|i| i.pixels.len() as u64)
            .sum::<u64>()
        + 4 * input.plans().values.len() as u64
}

/// What an `Imagine` answer holds beyond its request, from the plans' declared shape: every
/// imagined frame decoded (`[B, H, S, S, 3]` bytes per camera) and, at most as large, its PNG
/// (0 when the shape is absent or malformed: the request is then refused by its rules).
pub fn imagined_bytes(plans: Option<&proto::Tensor>, cameras: usize, image_size: usize) -> u64 {
    match plans.map(|t| t.shape.as_slice()) {
        Some([b, h, _]) if *b > 0 && *h > 0 => (*b as u64)
            .saturating_mul(*h as u64)
            .saturating_mul((cameras * image_size * image_size * 3 * 2) as u64),
        _ => 0,
    }
}

/// Why a request was not charged.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum BudgetError {
    /// The budget has no room now; retrying later may succeed.
    #[error(
        "server memory budget exhausted: the request needs {need_mib:.1} MiB, {free_mib:.1} of {total_mib:.1} MiB are free; retry later"
    )]
    Full {
        /// The request's charge.
        need_mib: f64,
        /// Free now.
        free_mib: f64,
        /// The whole budget.
        total_mib: f64,
    },
    /// The request alone is larger than the whole budget: it can never be admitted.
    #[error(
        "request too large for the server's memory budget: it needs {need_mib:.1} MiB of {total_mib:.1} MiB (send smaller images or fewer plans)"
    )]
    TooLarge {
        /// The request's charge.
        need_mib: f64,
        /// The whole budget.
        total_mib: f64,
    },
}

/// The budget shared by every request of a server.
#[derive(Debug, Clone)]
pub struct MemoryBudget {
    free: Arc<Semaphore>,
    units: u32,
}

/// A request's charge; dropping it gives the bytes back (and updates
/// `lps_memory_charged_bytes`).
#[derive(Debug)]
pub struct Charge {
    permit: Option<OwnedSemaphorePermit>,
    budget: MemoryBudget,
}

impl Charge {
    /// Gives back everything above `bytes` (at least one KiB stays charged): after decoding
    /// and shrinking, a job holds far less than its peak.
    pub fn shrink_to(&mut self, bytes: u64) {
        let keep = bytes.div_ceil(UNIT).max(1) as usize;
        if let Some(permit) = self.permit.as_mut() {
            let held = permit.num_permits();
            if held > keep {
                drop(permit.split(held - keep));
                self.budget.export();
            }
        }
    }
}

impl Drop for Charge {
    fn drop(&mut self) {
        drop(self.permit.take());
        self.budget.export();
    }
}

fn mib(units: u64) -> f64 {
    (units * UNIT) as f64 / (1u64 << 20) as f64
}

impl MemoryBudget {
    /// A budget of `bytes` (rounded down to KiB; at least one KiB).
    pub fn new(bytes: u64) -> Self {
        let units = (bytes / UNIT).clamp(1, u64::from(u32::MAX)) as u32;
        Self {
            free: Arc::new(Semaphore::new(units as usize)),
            units,
        }
    }

    /// The whole budget in bytes.
    pub fn total_bytes(&self) -> u64 {
        u64::from(self.units) * UNIT
    }

    /// Bytes charged to requests now.
    pub fn charged_bytes(&self) -> u64 {
        (u64::from(self.units) - self.free.available_permits() as u64) * UNIT
    }

    /// Charges `bytes` at once, or says why not (never waits).
    pub fn try_charge(&self, bytes: u64) -> Result<Charge, BudgetError> {
        let need = bytes.div_ceil(UNIT).max(1);
        if need > u64::from(self.units) {
            return Err(BudgetError::TooLarge {
                need_mib: mib(need),
                total_mib: mib(u64::from(self.units)),
            });
        }
        let permit = Arc::clone(&self.free)
            .try_acquire_many_owned(need as u32)
            .map_err(|_| BudgetError::Full {
                need_mib: mib(need),
                free_mib: mib(self.free.available_permits() as u64),
                total_mib: mib(u64::from(self.units)),
            })?;
        self.export();
        Ok(Charge {
            permit: Some(permit),
            budget: self.clone(),
        })
    }

    /// Sets the budget's two gauges to what they are now.
    pub fn export(&self) {
        metrics::gauge!(MEMORY_CHARGED).set(self.charged_bytes() as f64);
        metrics::gauge!(MEMORY_BUDGET).set(self.total_bytes() as f64);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn png(width: u32, height: u32) -> Vec<u8> {
        let mut out = Vec::new();
        image::RgbImage::new(width, height)
            .write_to(&mut std::io::Cursor::new(&mut out), image::ImageFormat::Png)
            .expect("encode a png");
        out
    }

    fn camera(image: proto::camera_image::Image) -> proto::CameraImage {
        proto::CameraImage {
            camera: "cam".into(),
            image: Some(image),
        }
    }

    #[test]
    fn a_small_png_is_charged_its_declared_pixels() {
        let bytes = png(1000, 500);
        let encoded = bytes.len() as u64;
        let observation = proto::Observation {
            images: vec![camera(proto::camera_image::Image::Encoded(bytes))],
            history: Vec::new(),
            proprio: Vec::new(),
        };
        let d = declared(Some(&observation), None);
        assert_eq!(d.pixels, 500_000);
        // RGB8 PNG: the decoder's 3 bytes per pixel and the kept 3, beside the file itself.
        assert_eq!(d.bytes, REQUEST_OVERHEAD_BYTES + encoded + 500_000 * 6);
        assert!(
            encoded < 20_000,
            "a blank png compresses to a few KB, got {encoded}"
        );
    }

    #[test]
    fn raw_images_history_and_plans_are_all_charged() {
        let raw = |h: u32, w: u32| {
            camera(proto::camera_image::Image::Raw(proto::RawImage {
                height: h,
                width: w,
                pixels: vec![0; (h * w * 3) as usize],
            }))
        };
        let observation = proto::Observation {
            images: vec![raw(10, 10)],
            history: vec![proto::HistoryStep {
                images: vec![raw(20, 10)],
                action: vec![0.0; 2],
                proprio: Vec::new(),
            }],
            proprio: Vec::new(),
        };
        let plans = proto::Tensor {
            shape: vec![4, 2, 2],
            dtype: proto::DType::DtypeFloat32 as i32,
            data: vec![0; 64],
        };
        let d = declared(Some(&observation), Some(&plans));
        assert_eq!(d.pixels, 300);
        assert_eq!(d.bytes, REQUEST_OVERHEAD_BYTES + 300 * 6 + 128);
    }

    #[test]
    fn charges_are_refused_when_full_and_given_back_on_drop() {
        let budget = MemoryBudget::new(10 << 20);
        let first = budget.try_charge(6 << 20).expect("fits");
        assert_eq!(budget.charged_bytes(), 6 << 20);
        let refused = budget
            .try_charge(6 << 20)
            .expect_err("does not fit beside the first");
        assert!(matches!(refused, BudgetError::Full { .. }), "{refused}");
        assert!(refused.to_string().contains("retry later"), "{refused}");
        drop(first);
        assert_eq!(budget.charged_bytes(), 0);
        let again = budget
            .try_charge(6 << 20)
            .expect("fits once the first is gone");
        drop(again);
        let never = budget
            .try_charge(11 << 20)
            .expect_err("larger than the budget");
        assert!(matches!(never, BudgetError::TooLarge { .. }), "{never}");
    }

    #[test]
    fn a_charge_can_give_back_what_it_no_longer_needs() {
        let budget = MemoryBudget::new(10 << 20);
        let mut charge = budget.try_charge(8 << 20).expect("fits");
        charge.shrink_to(1 << 20);
        assert_eq!(budget.charged_bytes(), 1 << 20);
        charge.shrink_to(4 << 20);
        assert_eq!(
            budget.charged_bytes(),
            1 << 20,
            "shrinking never grows a charge"
        );
        drop(charge);
        assert_eq!(budget.charged_bytes(), 0);
    }

    #[test]
    fn cgroup_limits_are_read_and_no_limit_is_none() {
        assert_eq!(parse_limit("2147483648\n"), Some(2 << 30));
        assert_eq!(parse_limit("max\n"), None);
        assert_eq!(parse_limit("9223372036854771712\n"), None);
        assert_eq!(parse_limit(""), None);
    }

    #[test]
    fn the_default_budget_is_bounded() {
        let b = default_budget_bytes();
        assert!((64 << 20..=1 << 30).contains(&b), "{b}");
    }

    #[test]
    fn an_imagine_answer_is_charged_its_frames_and_their_pngs() {
        let plans = proto::Tensor {
            shape: vec![16, 64, 7],
            dtype: proto::DType::DtypeFloat32 as i32,
            data: Vec::new(),
        };
        // 16 plans x 64 steps x 2 cameras x 64 x 64 x 3 bytes, twice (raw and PNG).
        assert_eq!(
            imagined_bytes(Some(&plans), 2, 64),
            16 * 64 * 2 * 64 * 64 * 3 * 2
        );
        let malformed = proto::Tensor {
            shape: vec![16, 64],
            ..plans
        };
        assert_eq!(imagined_bytes(Some(&malformed), 2, 64), 0);
        assert_eq!(imagined_bytes(None, 2, 64), 0);
    }
}
