//! lps: Latent Policy Steering as a service.
//!
//! A base policy samples B candidate action plans; lps imagines each inside a learned
//! DreamerV3-style world model, values every imagined state with a robust value function, and
//! returns the best plan. This crate holds the model (`model`, tch only), bundles on disk
//! (`bundle`), batched plan scoring (`steer`), the gRPC service (`serve`, no tch), and the
//! benchmark (`bench`).

pub mod access;
pub mod api;
pub mod bench;
pub mod bundle;
pub mod config;
pub mod data;
pub mod error;
pub mod flow;
pub mod loadgen;
pub mod model;
pub mod replay;
pub mod serve;
pub mod steer;
pub mod train;

pub use error::{Error, Result};
