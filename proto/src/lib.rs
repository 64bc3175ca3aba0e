//! The wire contract of etmapg, generated from `etmapg.proto`: the services the learner serves
//! (`ActorService`, `ExperimentService`) and their messages, at the root of this crate; the
//! conversions between them and the core types of `etmapg_common` ([`wire`]); and the ways a
//! client reaches a server ([`transport`]: TCP, an in-process pipe, the token check).
//!
//! The core (`etmapg_common`: environments, model, rollouts) knows nothing of gRPC; everything
//! that crosses a process boundary goes through this crate.

pub mod transport;
pub mod wire;

#[allow(clippy::all, clippy::pedantic, missing_docs)]
mod generated {
    tonic::include_proto!("etmapg.v1");
}
pub use generated::*;

impl ExperimentState {
    /// The state's name as people read it (`etmapg status`, logs, `experiment.json`).
    pub fn name(self) -> &'static str {
        match self {
            ExperimentState::Unspecified => "unknown",
            ExperimentState::Queued => "queued",
            ExperimentState::Running => "running",
            ExperimentState::Done => "done",
            ExperimentState::Failed => "failed",
            ExperimentState::Cancelled => "cancelled",
        }
    }
}

/// The encoded file descriptor set, for gRPC server reflection.
pub const FILE_DESCRIPTOR_SET: &[u8] = tonic::include_file_descriptor_set!("etmapg_descriptor");
