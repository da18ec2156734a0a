//! autojoin: robust steering-angle models trained with AutoJoin, entirely on the GPU.
//!
//! Start with [`docs/architecture.md`](../../../docs/architecture.md) (the link works in the
//! `target/doc/` that `cargo doc` writes): the layers of the rooms below, each importing only
//! those beneath it (`tests/integration/architecture.rs` checks the order), one training step's data flow,
//! and where each kind of code goes. In short: [`gpu`] (device, buffers, pipelines, dispatch)
//! knows nothing of networks; [`ops`] pair WGSL kernels with CPU references and run op lists on
//! either [`ops::Backend`]; [`graph`] is the layer graph and its autograd; [`models`] the models
//! and sessions; [`perturb`] (a leaf), [`data`] and [`input`] (the input stage of every step) feed
//! them; [`train`] (one recipe per method) writes a [`run`] folder that [`eval`] reads;
//! [`compare`] trains and evaluates several methods alike and tables them.
//!
//! The command line (`autojoin`) is a thin skin over these calls; `docs/library.md` maps each
//! command to the function it calls.

pub mod bench;
pub mod compare;
pub mod data;
pub mod device;
pub mod error;
pub mod eval;
pub mod export;
pub mod frame;
pub mod fsutil;
pub mod gallery;
pub mod gpu;
pub mod graph;
pub mod host;
pub mod import;
pub mod input;
pub mod metrics;
pub mod models;
pub mod named;
pub mod onnx;
pub mod ops;
pub mod perturb;
pub mod plot;
pub mod run;
pub mod tensorboard;
pub mod testhooks;
pub mod train;

pub use error::{Error, Result};
