//! Shared foundation of etmapg: the multi-agent environments that actors step, the seeded random
//! number generator every component draws from, and the episode replay used to check the
//! environments against their references.
//!
//! Both the actor (which steps the environments) and the learner (which needs their shapes) depend
//! on this crate; it depends on neither.

pub mod config;
pub mod env;
pub mod error;
pub mod model;
pub mod plot;
pub mod policy;
pub mod replay;
pub mod rng;
pub mod trajectory;

pub use error::FieldError;
