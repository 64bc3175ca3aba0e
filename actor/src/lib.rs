//! The rollout actor of etmapg: it steps vectorised environments from `etmapg-common`, evaluates
//! the trigger heads locally, asks the policy server for actions only for triggered agents and
//! streams trajectories to the learner.
//!
//! The rollout worker arrives with the learning and distributed issues of the tracker.

pub use etmapg_common as common;
