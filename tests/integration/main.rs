//! Everything above the kernels, in one test binary so that long tests of one area overlap
//! with short ones of another: the command line as a user runs it, training and evaluation end
//! to end, `compare` and `ablate`, data sources and recordings, the reliability cases, the parsers under
//! property tests, pure logic, and the house rules of `docs/architecture.md`. Needs a GPU
//! adapter (lavapipe is enough) for all but `architecture`, `data`, `fuzz` and `pure`.
//!
//! One area: `cargo test --release --test integration train::` (or `cli::`, `fuzz::`, ...).

mod architecture;
mod board;
mod carsteps;
mod chaos;
mod cli;
mod compare;
mod crashpoints;
mod data;
mod explain;
mod export;
mod files;
mod fixtures;
mod folders;
mod fuzz;
mod limits;
mod onnx;
mod predict;
mod pure;
mod recordings;
mod reliability;
mod throttle;
mod train;
