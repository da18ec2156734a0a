//! GPU kernels against their CPU references. Needs an adapter (lavapipe is enough).
//!
//! The folders mirror `src/ops/` and `shaders/`: a kernel's WGSL, its op and its test share one
//! name (`shaders/nn/matmul.wgsl`, `src/ops/nn/matmul.rs`, `kernels-tests/nn/matmul.rs`).
//! `backend.rs` checks the op/backend core, `model.rs` whole networks.

mod harness;

mod adversarial;
mod augment;
mod backend;
mod model;
mod nn;
mod saliency;
