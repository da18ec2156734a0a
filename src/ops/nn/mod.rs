//! The network's arithmetic: GEMMs (matmul, convolutions, linear layers) and their tilings,
//! activations, normalisation, pooling, reductions, losses, Adam and the loss scale.

pub mod activation;
pub mod adam;
pub mod batchnorm;
pub mod conv;
pub mod elementwise;
mod im2col;
pub mod linear;
pub mod loss;
pub mod loss_scale;
pub mod matmul;
pub mod pool;
pub mod reduce;
pub mod tiling;
