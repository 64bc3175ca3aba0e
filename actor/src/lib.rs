//! The rollout actor of etmapg: it steps vectorised environments, evaluates every agent's trigger
//! locally with the trigger-path weights it pulled, asks the policy server for actions only for
//! the agents whose trigger fired, and records the rollout the learner trains on.

pub mod worker;

pub use worker::RolloutWorker;
