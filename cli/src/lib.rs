//! The binaries of etmapg and what they run. `src/main.rs` is `etmapg`, which only parses flags
//! and calls these modules: `train` (the embedded trainer: the learner's services and one actor
//! in one process), `client` (submit, status, watch, list, cancel), `sweep` and `remote_sweep`
//! (hyperparameter searches, here or on a learner), `report` and `plot` (figures from run
//! directories), `eval` (a checkpoint evaluated again), `render` (an evaluation episode as an
//! animated SVG), `bench` and `bench_grpc` (speed).
//! `src/bin/learner.rs` and `src/bin/actor.rs` are the two processes of a distributed run, thin
//! over `etmapg_learner::server` and `etmapg_actor::Actor`.

pub mod bench;
pub mod bench_grpc;
pub mod bench_update;
pub mod client;
pub mod eval;
pub mod flops;
pub mod params;
pub mod plot;
pub mod remote_sweep;
pub mod render;
pub mod report;
pub mod sweep;
pub mod train;
