//! AugMix's and AugMax's image mixing (kernels in `shaders/augmix_*.wgsl`): the per-image
//! mixing weights AugMix draws from the step's schedule words, and the convex combination of
//! the clean image with its three chains that both methods feed forward.

use crate::error::{Error, Result};
use crate::gpu::{Access, Dispatch, Kernel};
use crate::ops::{CpuMemory, GpuMemory, Op, OpImpl, View, linear_groups, shaders, u32_of};
use crate::perturb::{AUGMIX_WIDTH, SCHEDULE_WORDS, Schedule, augmix_weights};

/// Weights per image: `[m, w0, w1, w2]`.
pub const MIX_WEIGHTS: usize = 1 + AUGMIX_WIDTH;

const R: Access = Access::Read;
const RW: Access = Access::ReadWrite;
pub static WEIGHTS: Kernel = Kernel {
    name: "augmix_weights",
    sources: &[shaders::RNG, shaders::SCHEDULE, shaders::wgsl!("augment/augmix_weights.wgsl")],
    entry: "augmix_weights",
    bindings: &[Access::Uniform(16), R, RW],
};
pub static MIX: Kernel = Kernel {
    name: "augmix_mix",
    sources: &[shaders::INDEX, shaders::wgsl!("augment/augmix_mix.wgsl")],
    entry: "augmix_mix",
    bindings: &[Access::Uniform(16), R, R, R, R, R, RW],
};
pub static KERNELS: [&Kernel; 2] = [&WEIGHTS, &MIX];

/// AugMix's weights of mixed image `image` for each image of the step, drawn from the schedule
/// words (see [`augmix_weights`]) into `weights` (`MIX_WEIGHTS` per image).
#[derive(Clone, Debug)]
pub struct MixWeights {
    pub schedule: View,
    pub weights: View,
    pub batch: usize,
    pub image: u32,
}

impl MixWeights {
    pub fn op(self) -> Op {
        Op::MixWeights(self)
    }
}

impl OpImpl for MixWeights {
    fn extents(&self) -> Vec<(View, usize)> {
        vec![(self.schedule, SCHEDULE_WORDS), (self.weights, self.batch * MIX_WEIGHTS)]
    }

    fn run_cpu(&self, mem: &CpuMemory) {
        let words: [u32; SCHEDULE_WORDS] =
            mem.u32(self.schedule.buf)[self.schedule.offset..][..SCHEDULE_WORDS].try_into().expect("extent checked");
        let (schedule, epoch, step, batch) = Schedule::from_words(&words);
        let mut out = mem.f32_mut(self.weights.buf);
        for i in 0..self.batch {
            let w = augmix_weights(schedule.seed, epoch, step * batch + i as u32, self.image);
            out[self.weights.offset + i * MIX_WEIGHTS..][..MIX_WEIGHTS].copy_from_slice(&w);
        }
    }

    fn compile_gpu(&self, mem: &GpuMemory) -> Result<Vec<Dispatch>> {
        if self.schedule.offset != 0 || self.weights.offset != 0 {
            return Err(Error::invalid("AugMix weight buffers must start at offset 0"));
        }
        let params = [u32_of(self.batch, "batch")?, self.image, 0, 0];
        let uniform = mem.gpu.uniform(&params, "augmix weights");
        let buffers = [&uniform, mem.buffer(self.schedule.buf), mem.buffer(self.weights.buf)];
        let wg = [("WG", crate::ops::LINEAR_WG as f64)];
        Ok(vec![mem.gpu.dispatch(&WEIGHTS, &wg, &buffers, linear_groups(self.batch)?)?])
    }
}

/// `out = (1 - m) x + m (w0 c0 + w1 c1 + w2 c2)` per image, with its `[m, w0, w1, w2]` from
/// `weights`, over `batch` images of `len` values (`x` and `out` may sit at offsets; the
/// chains and weights are whole buffers).
#[derive(Clone, Debug)]
pub struct Mix {
    pub batch: usize,
    pub len: usize,
    pub weights: View,
    pub x: View,
    pub chains: [View; AUGMIX_WIDTH],
    pub out: View,
}

impl Mix {
    pub fn op(self) -> Op {
        Op::Mix(self)
    }

    /// The mixed value of one element (the CPU reference's formula, also for tests).
    pub fn mixed(w: &[f32], x: f32, chains: [f32; AUGMIX_WIDTH]) -> f32 {
        let c = w[1] * chains[0] + w[2] * chains[1] + w[3] * chains[2];
        (1.0 - w[0]) * x + w[0] * c
    }
}

impl OpImpl for Mix {
    fn extents(&self) -> Vec<(View, usize)> {
        let n = self.batch * self.len;
        let mut e = vec![(self.weights, self.batch * MIX_WEIGHTS), (self.x, n), (self.out, n)];
        e.extend(self.chains.iter().map(|&c| (c, n)));
        e
    }

    fn run_cpu(&self, mem: &CpuMemory) {
        let n = self.batch * self.len;
        let weights = mem.f32(self.weights.buf)[self.weights.offset..][..self.batch * MIX_WEIGHTS].to_vec();
        let x = mem.f32(self.x.buf)[self.x.offset..][..n].to_vec();
        let chains: Vec<Vec<f32>> = self.chains.iter().map(|c| mem.f32(c.buf)[c.offset..][..n].to_vec()).collect();
        let mut out = mem.f32_mut(self.out.buf);
        for i in 0..n {
            let w = &weights[(i / self.len) * MIX_WEIGHTS..][..MIX_WEIGHTS];
            out[self.out.offset + i] = Mix::mixed(w, x[i], [chains[0][i], chains[1][i], chains[2][i]]);
        }
    }

    fn compile_gpu(&self, mem: &GpuMemory) -> Result<Vec<Dispatch>> {
        if self.weights.offset != 0 || self.chains.iter().any(|c| c.offset != 0) {
            return Err(Error::invalid("AugMix chain and weight buffers must start at offset 0"));
        }
        if self.chains.iter().any(|c| c.buf == self.out.buf) || self.x.buf == self.out.buf {
            return Err(Error::invalid("AugMix writes its mixed image to a buffer it does not read"));
        }
        let params = [
            u32_of(self.batch, "batch")?,
            u32_of(self.len, "image size")?,
            u32_of(self.x.offset, "offset")?,
            u32_of(self.out.offset, "offset")?,
        ];
        let uniform = mem.gpu.uniform(&params, "augmix mix");
        let mut buffers = vec![&uniform, mem.buffer(self.weights.buf), mem.buffer(self.x.buf)];
        buffers.extend(self.chains.iter().map(|c| mem.buffer(c.buf)));
        buffers.push(mem.buffer(self.out.buf));
        let wg = [("WG", crate::ops::LINEAR_WG as f64)];
        Ok(vec![mem.gpu.dispatch(&MIX, &wg, &buffers, linear_groups(self.batch * self.len)?)?])
    }
}
