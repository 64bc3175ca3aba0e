//! The `etmapg` command line: the user's entry point to the environments, and later to training
//! and the experiment service. The binary (`src/main.rs`) only parses flags and calls these
//! functions.

pub mod bench;
pub mod bench_grpc;
pub mod client;
pub mod eval;
pub mod params;
pub mod plot;
pub mod remote_sweep;
pub mod report;
pub mod sweep;
pub mod train;
