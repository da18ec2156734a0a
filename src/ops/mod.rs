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
pub use memory::{BufId, CpuMemory, DType, Dest, GpuMemory, HostData, View, round_to_f16};

use crate::error::{Error, Result};
use crate::gpu::{Dispatch, Kernel};

/// Every op, registered once: its role folder's module, then each variant it provides and the
/// op type behind it. The list makes the [`Op`] enum, its dispatch to [`OpImpl`], and
/// [`all_kernels`] from each module's `KERNELS`.
macro_rules! ops {
    ($($role:ident::$module:ident { $($variant:ident($op:ident)),+ }),* $(,)?) => {
        /// One unit of work. Every variant is implemented on both backends.
        #[derive(Clone, Debug)]
        pub enum Op {
            $($($variant($role::$module::$op)),+),*
        }

        impl Op {
            fn imp(&self) -> &dyn OpImpl {
                match self {
                    $($(Op::$variant(op) => op),+),*
                }
            }
        }

        /// Every kernel the crate launches, for validation and for warming the pipeline cache.
        pub fn all_kernels() -> Vec<&'static Kernel> {
            [$(&$role::$module::KERNELS[..]),*].concat()
        }
    };
}

ops! {
    nn::elementwise { Elementwise(Elementwise) },
    nn::activation { Activation(Activation) },
    nn::matmul { Matmul(Matmul) },
    nn::reduce { SumAxis(SumAxis) },
    nn::conv { Conv(ConvOp) },
    nn::loss { Loss(Loss) },
    nn::adam { Adam(Adam) },
    nn::loss_scale { LossScale(LossScale) },
    augment::perturb { Perturb(Perturb), Schedule(ScheduleSpecs), CompactImages(CompactImages) },
    augment::gather { Gather(Gather) },
    adversarial::attack { Attack(Attack) },
    augment::maxup { SelectWorst(SelectWorst) },
    augment::augmix { MixWeights(MixWeights), Mix(Mix) },
    augment::consistency { Consistency(Consistency), WorstView(WorstView) },
    augment::augmax { AugMaxStart(AugMaxStart), AugMaxAscend(AugMaxAscend) },
    augment::fuse { FusePlan(FusePlan), FuseImages(FuseImages) },
    augment::unseen { Corrupt(Corrupt) },
    nn::batchnorm { BatchNorm(BatchNormOp) },
    nn::pool { Pool(PoolOp) },
    adversarial::advbn { FeatureShift(ShiftOp) },
    saliency::vbp { ChannelMean(ChannelMean), Spread(Spread), Normalize(Normalize) },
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
