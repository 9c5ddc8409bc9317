//! The steering contract in plain Rust, free of tch: requests and responses, the input rules,
//! the model summary and the [`Backend`] trait. The service (`serve`), the data tools and the
//! clients depend on this module; only `steer` (the tch scorer, which implements [`Backend`])
//! and training touch tensors.

pub mod budget;
pub mod confidence;
pub mod model;
pub mod request;
pub mod rules;
pub mod synthetic;

pub use confidence::{Confidence, confidence};
pub use model::{
    Backend, DeviceChoice, DtypeChoice, Imagination, LoadOptions, ModelSummary, Precision, Shrink,
};
pub use request::{
    Asks, BudgetMs, CameraImage, Checked, HistoryStep, ImaginedFrames, Observation, Plans,
    ScoreJob, ScoreOutput, Work, WorkFraction,
};
pub use synthetic::{argmax, noise, noise_image, synthetic_inputs};
