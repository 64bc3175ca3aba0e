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
pub mod process;
pub mod replay;
pub mod rng;
pub mod simd;
pub mod trajectory;
pub mod transport;
pub mod wire;
pub mod worker;

pub use error::FieldError;

/// The wire contract, generated from `proto/etmapg.proto`.
#[allow(clippy::all, clippy::pedantic, missing_docs)]
pub mod proto {
    tonic::include_proto!("etmapg.v1");

    /// The encoded file descriptor set, for gRPC server reflection.
    pub const FILE_DESCRIPTOR_SET: &[u8] = tonic::include_file_descriptor_set!("etmapg_descriptor");
}
