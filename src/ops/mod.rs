//! Ops: each pairs a WGSL kernel with a plain-Rust CPU reference, side by side in its module.
//!
//! Code above this layer describes work as a list of [`Op`] values over buffers named by
//! [`BufId`]. A [`Backend`] owns the buffers and runs such a list: the CPU backend interprets it
//! with the reference loops on every run; the GPU backend compiles it once into dispatches
//! ([`Program`]) and replays them, so shapes, pipelines and bind groups are fixed up front.

pub mod adversarial;
pub mod augment;
mod backend;
mod memory;
pub mod native;
pub mod needs;
pub mod nn;
pub mod saliency;
pub mod shaders;
#[cfg(test)]
mod writers;

pub use backend::{Backend, Program, numeric_gradient};
pub use memory::{BufId, CpuMemory, DType, GpuMemory, HostData, View, round_to_f16};

use crate::error::{Error, Result};
use crate::gpu::{Dispatch, Kernel};
use adversarial::{advbn, attack};
use augment::{augmax, augmix, consistency, fuse, gather, maxup, perturb, unseen};
use nn::{activation, adam, batchnorm, conv, elementwise, loss, loss_scale, matmul, pool, reduce};
use saliency::vbp;

/// One unit of work. Every variant is implemented on both backends.
#[derive(Clone, Debug)]
pub enum Op {
    Elementwise(elementwise::Elementwise),
    Activation(activation::Activation),
    Matmul(matmul::Matmul),
    SumAxis(reduce::SumAxis),
    Conv(conv::ConvOp),
    Loss(loss::Loss),
    Adam(adam::Adam),
    LossScale(loss_scale::LossScale),
    Perturb(perturb::Perturb),
    Schedule(perturb::ScheduleSpecs),
    CompactImages(perturb::CompactImages),
    Gather(gather::Gather),
    Attack(attack::Attack),
    SelectWorst(maxup::SelectWorst),
    MixWeights(augmix::MixWeights),
    Mix(augmix::Mix),
    Consistency(consistency::Consistency),
    WorstView(consistency::WorstView),
    AugMaxStart(augmax::AugMaxStart),
    AugMaxAscend(augmax::AugMaxAscend),
    FusePlan(fuse::FusePlan),
    FuseImages(fuse::FuseImages),
    Corrupt(unseen::Corrupt),
    BatchNorm(batchnorm::BatchNormOp),
    Pool(pool::PoolOp),
    FeatureShift(advbn::ShiftOp),
    ChannelMean(vbp::ChannelMean),
    Spread(vbp::Spread),
    Normalize(vbp::Normalize),
}

/// What each op family provides: the extents it touches (validated before running), its CPU
/// reference and its GPU launcher.
pub trait OpImpl {
    /// Every (view, element count) the op reads or writes.
    fn extents(&self) -> Vec<(View, usize)>;
    fn run_cpu(&self, mem: &CpuMemory);
    /// The native CPU backend's version: parallel and vectorised where the op costs time, the
    /// reference loops where it does not (see [`native`]).
    fn run_native(&self, mem: &CpuMemory) {
        self.run_cpu(mem)
    }
    fn compile_gpu(&self, mem: &GpuMemory) -> Result<Vec<Dispatch>>;
}

impl Op {
    /// The op's kind and its first fields, short enough for a profile's row.
    pub fn label(&self) -> String {
        let text = format!("{self:?}");
        let kind = text.split('(').next().unwrap_or_default().to_string();
        match self {
            Op::Conv(c) => {
                let pass = format!("{:?}", c.pass);
                let pass = pass.split(' ').next().unwrap_or_default();
                format!(
                    "conv {pass} {}x{}x{}x{} -> {}x{}x{}",
                    c.geom.n, c.geom.ci, c.geom.h, c.geom.w, c.geom.co, c.geom.oh, c.geom.ow
                )
            }
            Op::Matmul(m) => format!("matmul {}x{}x{} x{}", m.m, m.n, m.k, m.batches),
            _ => kind.to_lowercase(),
        }
    }

    fn imp(&self) -> &dyn OpImpl {
        match self {
            Op::Elementwise(op) => op,
            Op::Activation(op) => op,
            Op::Matmul(op) => op,
            Op::SumAxis(op) => op,
            Op::Conv(op) => op,
            Op::Loss(op) => op,
            Op::Adam(op) => op,
            Op::LossScale(op) => op,
            Op::Perturb(op) => op,
            Op::Schedule(op) => op,
            Op::CompactImages(op) => op,
            Op::Gather(op) => op,
            Op::Attack(op) => op,
            Op::SelectWorst(op) => op,
            Op::MixWeights(op) => op,
            Op::Mix(op) => op,
            Op::Consistency(op) => op,
            Op::WorstView(op) => op,
            Op::AugMaxStart(op) => op,
            Op::AugMaxAscend(op) => op,
            Op::FusePlan(op) => op,
            Op::FuseImages(op) => op,
            Op::Corrupt(op) => op,
            Op::BatchNorm(op) => op,
            Op::Pool(op) => op,
            Op::FeatureShift(op) => op,
            Op::ChannelMean(op) => op,
            Op::Spread(op) => op,
            Op::Normalize(op) => op,
        }
    }
}

/// Every kernel the crate launches, for validation and for warming the pipeline cache.
pub fn all_kernels() -> Vec<&'static Kernel> {
    let mut kernels = Vec::new();
    kernels.extend(elementwise::KERNELS);
    kernels.extend(activation::KERNELS);
    kernels.extend(matmul::KERNELS);
    kernels.extend(reduce::KERNELS);
    kernels.extend(conv::KERNELS);
    kernels.extend(loss::KERNELS);
    kernels.extend(adam::KERNELS);
    kernels.extend(loss_scale::KERNELS);
    kernels.extend(perturb::KERNELS);
    kernels.extend(gather::KERNELS);
    kernels.extend(attack::KERNELS);
    kernels.extend(maxup::KERNELS);
    kernels.extend(augmix::KERNELS);
    kernels.extend(consistency::KERNELS);
    kernels.extend(augmax::KERNELS);
    kernels.extend(fuse::KERNELS);
    kernels.extend(unseen::KERNELS);
    kernels.extend(batchnorm::KERNELS);
    kernels.extend(pool::KERNELS);
    kernels.extend(advbn::KERNELS);
    kernels.extend(vbp::KERNELS);
    kernels
}

/// Elements per invocation group for 1-D kernels.
pub const LINEAR_WG: u32 = 256;

/// A uniform parameter buffer and the standard 1-D grid for `n` elements.
pub(crate) fn linear_groups(n: usize) -> Result<[u32; 3]> {
    crate::gpu::linear_grid((n as u64).div_ceil(LINEAR_WG as u64))
}

/// The sign as WGSL's `sign` and PyTorch's: 0 at 0.
pub(crate) fn sign(v: f32) -> f32 {
    if v > 0.0 {
        1.0
    } else if v < 0.0 {
        -1.0
    } else {
        0.0
    }
}

/// Offsets and sizes go to kernels as u32.
pub(crate) fn u32_of(v: usize, what: &str) -> Result<u32> {
    u32::try_from(v).map_err(|_| Error::invalid(format!("{what} = {v} exceeds u32")))
}
