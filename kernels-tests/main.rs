//! GPU kernels against their CPU references. Needs an adapter (lavapipe is enough).

mod harness;
mod loss;

mod activation;
mod advbn;
mod attack;
mod augmix;
mod conv;
mod elementwise;
mod epilogue;
mod errors;
mod fuse;
mod gather;
mod half;
mod matmul;
mod maxup;
mod model;
mod perturb;
mod reduce;
mod resnet;
mod unseen;
