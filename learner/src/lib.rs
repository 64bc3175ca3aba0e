//! The learner side of etmapg, in the order a rollout travels through it:
//!
//! - `server` starts a learner on a socket (`server::run`) and `service` answers its gRPC calls;
//!   every refusal is a `error::LearnerError`, turned into a status in one place.
//! - `hub` holds the experiments (queued, running, ended) and their watchers, and `store` keeps
//!   each one's `experiment.json` on disk; `active_run` a run in progress: its actor sessions, the rollouts waiting
//!   in batches, the `policy_server` that samples actions for triggered agents (for remote actors
//!   on a thread of its own that batches their requests, `inference`), and the weights actors
//!   pull.
//! - `driver` runs the scheduler loop and one run: it waits for a full batch, has the [`Learner`]
//!   update on it (the PPO / A2C updates with the trigger penalty are in `algo`, the optimiser
//!   in `optim`, value normalisation in `value_norm`), publishes the new weights, and logs,
//!   checkpoints (`checkpoint`) and evaluates (`run`) through `run_output`.
//! - `metrics` declares the row of `metrics.csv` once; `plot` draws the SVG charts;
//!   `telemetry` serves the live learner to Prometheus.

pub mod active_run;
pub mod algo;
pub mod checkpoint;
pub mod driver;
pub mod error;
pub mod hub;
pub mod inference;
mod learner;
pub mod listener;
pub mod metrics;
pub mod optim;
pub mod plot;
pub mod policy_server;
pub mod run;
pub mod run_output;
pub mod server;
pub mod service;
mod store;
pub mod telemetry;
pub mod value_norm;

pub use learner::{Learner, UpdateStats};
pub use policy_server::PolicyServer;
