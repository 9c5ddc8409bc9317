//! lps: Latent Policy Steering as a service.
//!
//! A base policy samples B candidate action plans; lps imagines each inside a learned
//! DreamerV3-style world model, values every imagined state with a robust value function, and
//! returns the best plan. This crate holds the steering contract in plain types (`api`), the
//! wire contract (`wire`), the model (`model`, tch), bundles on disk (`bundle`), batched plan
//! scoring (`steer`, the tch `api::Backend`), training (`train`) and its data (`data`), the gRPC
//! service (`serve`, no tch), the client side (`client`), and the benchmark (`bench`).

pub mod api;
pub mod bench;
pub mod bundle;
pub mod client;
pub mod config;
pub mod data;
pub mod error;
pub mod flow;
pub mod heap;
pub mod model;
pub mod serve;
pub mod steer;
pub mod train;
pub mod wire;

pub use error::{Error, Result};
