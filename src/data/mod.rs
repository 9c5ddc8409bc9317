//! Training data: episodes of camera frames (and, on the target robot, actions, rewards and
//! done flags) from robomimic HDF5 files and from folders of numbered frames, resized to the
//! model's image size on load; optical flow attached from the dataset, the cache or `flow`.

pub mod decisions;
pub mod episode;
pub mod frames;
pub mod robomimic;
pub mod sampler;
pub mod samples;
pub mod source;

pub use crate::error::DataError;
pub use episode::{Episode, frame_images, resize_flow, resize_frames, to_model_pixels};
