//! The core of etmapg, with no async runtime and no gRPC: the multi-agent environments (`env`),
//! the two-head model (`model`), the config (`config`), the rollout and its worker that steps the
//! environments and applies the trigger rule (`trajectory`, `worker`, `policy`), the seeded random
//! number generator every component draws from (`rng`), the episode replay that checks the
//! environments against their references.
//!
//! The wire contract and the transports build on this crate in `etmapg_proto`; the actor and the
//! learner build on both.

pub mod comm;
pub mod config;
pub mod env;
pub mod error;
pub mod model;
pub mod policy;
pub mod process;
pub mod replay;
pub mod rng;
pub mod simd;
pub mod trajectory;
pub mod worker;

pub use error::FieldError;
