//! autojoin: robust steering-angle models trained with AutoJoin, entirely on the GPU.
//!
//! Layers, each looking only down: [`gpu`] (device, buffers, pipelines, dispatch) knows nothing of
//! networks; [`ops`] pair WGSL kernels with CPU references and run op lists on either
//! [`ops::Backend`]; everything above composes ops.

pub mod bench;
pub mod data;
pub mod device;
pub mod error;
pub mod eval;
pub mod fsutil;
pub mod gpu;
pub mod graph;
pub mod nn;
pub mod ops;
pub mod perturb;
pub mod plot;
pub mod train;

pub use error::{Error, Result};
