//! The client side of the service: TLS and token settings for reaching a server (`access`), the
//! demo loop and load generator (`loadgen`), requests made from recorded demos (`replay`), and
//! their deterministic noise (`api::noise`), and the imagination filmstrip (`imagine`). Speaks the wire contract (`crate::wire`) only; it
//! imports nothing of the server.

pub mod access;
pub mod imagine;
pub mod loadgen;
pub mod replay;
