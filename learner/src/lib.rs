//! The learner side of etmapg: the policy server that samples actions for triggered agents, the
//! PPO / A2C updates with the trigger penalty (`algo`), and the learner that turns rollouts into
//! new, versioned weights.

pub mod active_run;
pub mod algo;
pub mod checkpoint;
pub mod driver;
pub mod error;
pub mod hub;
pub mod learner;
pub mod listener;
pub mod metrics;
pub mod optim;
pub mod plot;
pub mod policy_server;
pub mod run;
pub mod run_output;
pub mod server;
pub mod service;
pub mod value_norm;

pub use learner::{Learner, UpdateStats};
pub use policy_server::PolicyServer;
