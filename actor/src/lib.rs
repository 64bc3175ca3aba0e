//! The rollout actor of etmapg: it registers with the learner, steps vectorised environments
//! (`etmapg_common::worker::RolloutWorker`), evaluates every agent's trigger locally with the
//! trigger-path weights it pulled, asks the policy server for actions only for the agents whose
//! trigger fired, and uploads the rollouts the learner trains on.
//!
//! - `client`: the [`Actor`] and its sessions: register, pull weights, collect, upload, back off.
//! - `weights`: the trigger-path weights it pulled, and waiting for the version a rollout needs.
//! - `policy`: the policy server as the worker calls it, over the Act stream or in-process.
//! - `control`: [`ActorControl`], stopping it from outside; `error`: [`ActorError`].

pub mod client;
mod control;
pub mod error;
mod policy;
mod weights;

pub use client::{Actor, ActorOptions, ActorStats, LocalStore};
pub use control::ActorControl;
pub use error::ActorError;
pub use etmapg_common::worker::RolloutWorker;
pub use policy::LocalAct;
