//! The input stage's image ops (`src/ops/augment/`).

mod augmax;
mod augmix;
mod consistency;
mod fuse;
mod gather;
mod light;
mod maxup;
mod perturb;
mod unseen;
