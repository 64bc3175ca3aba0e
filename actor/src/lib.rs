//! The rollout actor of etmapg: it registers with the learner, steps vectorised environments
//! (`etmapg_common::worker::RolloutWorker`), evaluates every agent's trigger locally with the
//! trigger-path weights it pulled, asks the policy server for actions only for the agents whose
//! trigger fired, and uploads the rollouts the learner trains on.

pub mod client;
pub mod error;

pub use client::{Actor, ActorControl, ActorOptions, ActorStats, LocalAct};
pub use error::ActorError;
pub use etmapg_common::worker::RolloutWorker;
