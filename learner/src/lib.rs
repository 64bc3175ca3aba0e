//! The learner process of etmapg: the policy server that samples actions for triggered agents,
//! the PPO / A2C updates with the trigger penalty, the experiment queue and the gRPC services.
//!
//! It builds on `etmapg-common`; the learning and distributed pieces arrive with the learning and
//! distributed issues of the tracker.

pub use etmapg_common as common;
