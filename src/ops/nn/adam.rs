//! Adam (PyTorch semantics) over flat parameter, gradient and moment buffers: one dispatch.

use crate::error::Result;
use crate::gpu::{Access, Dispatch, Kernel};
use crate::ops::{CpuMemory, GpuMemory, Op, OpImpl, View, linear_groups, shaders, u32_of};

pub static ADAM: Kernel = Kernel {
    name: "adam",
    sources: &[shaders::INDEX, shaders::wgsl!("nn/adam.wgsl")],
    entry: "adam",
    bindings: &[
        Access::Uniform(size_of::<Params>() as u64),
        Access::Read,
        Access::Read,
        Access::ReadWrite,
        Access::ReadWrite,
        Access::ReadWrite,
        Access::Read,
    ],
};
pub static KERNELS: [&Kernel; 1] = [&ADAM];

/// Hyper-parameters fixed for a run.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct AdamConfig {
    pub lr: f32,
    pub beta1: f32,
    pub beta2: f32,
    pub eps: f32,
}

impl Default for AdamConfig {
    /// docs/method.md (Training): lr 1e-4, betas (0.9, 0.999), eps 1e-8.
    fn default() -> Self {
        AdamConfig { lr: 1e-4, beta1: 0.9, beta2: 0.999, eps: 1e-8 }
    }
}

impl AdamConfig {
    /// The per-step scalars `[lr, 1 - beta1^t, 1 - beta2^t]` for step `t` (from 1).
    pub fn step_scalars(&self, t: u64) -> [f32; 3] {
        let t = t as i32;
        [self.lr, (1.0 - (self.beta1 as f64).powi(t)) as f32, (1.0 - (self.beta2 as f64).powi(t)) as f32]
    }
}

#[derive(Clone, Debug)]
pub struct Adam {
    pub config: AdamConfig,
    pub params: View,
    pub grads: View,
    pub m: View,
    pub v: View,
    pub n: usize,
    /// Three floats written by the host each step: see [`AdamConfig::step_scalars`].
    pub scalars: View,
    /// The loss-scale state where the gradients are a scaled loss's: they are divided by the
    /// scale, and a step whose gradients overflowed leaves everything as it was and does not
    /// count for the bias corrections of later steps.
    pub loss_scale: Option<View>,
}

impl Adam {
    pub fn op(self) -> Op {
        Op::Adam(self)
    }
}

#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct Params {
    n: u32,
    param_off: u32,
    grad_off: u32,
    moment_off: u32,
    scalars_off: u32,
    beta1: f32,
    beta2: f32,
    eps: f32,
}

/// `1 - beta^(t - skipped)` from `bc = 1 - beta^t`: skipped steps do not count (as in
/// `adam.wgsl`, in f32).
fn earlier_bias_correction(bc: f32, beta: f32, skipped: u32) -> f32 {
    1.0 - (1.0 - bc) * beta.powf(-(skipped as f32))
}

impl Adam {
    /// The update on the CPU, in parallel chunks or (`parallel` false) in one loop.
    fn run_on(&self, mem: &CpuMemory, parallel: bool) {
        let c = self.config;
        let s = mem.f32(self.scalars.buf)[self.scalars.offset..][..3].to_vec();
        let (lr, mut bc1, mut bc2) = (s[0], s[1], s[2]);
        if let Some(state) = self.loss_scale {
            let state = super::loss_scale::State::from_words(&mem.u32(state.buf)[state.offset..]);
            if state.overflowed {
                return;
            }
            if state.skipped != 0 {
                bc1 = earlier_bias_correction(bc1, c.beta1, state.skipped);
                bc2 = earlier_bias_correction(bc2, c.beta2, state.skipped);
            }
        }
        let scale = super::loss_scale::seed_factor(mem, self.loss_scale);
        let grads = mem.f32(self.grads.buf);
        let grads = &grads[self.grads.offset..][..self.n];
        let (mut m, mut v, mut p) = (mem.f32_mut(self.m.buf), mem.f32_mut(self.v.buf), mem.f32_mut(self.params.buf));
        let (m, v, p) = (
            &mut m[self.m.offset..][..self.n],
            &mut v[self.v.offset..][..self.n],
            &mut p[self.params.offset..][..self.n],
        );
        let update = |g: &[f32], m: &mut [f32], v: &mut [f32], p: &mut [f32]| {
            for (((&g, mi), vi), pi) in g.iter().zip(m).zip(v).zip(p) {
                let g = g / scale;
                *mi = c.beta1 * *mi + (1.0 - c.beta1) * g;
                *vi = c.beta2 * *vi + (1.0 - c.beta2) * g * g;
                let denom = vi.sqrt() / bc2.sqrt() + c.eps;
                *pi -= (lr / bc1) * *mi / denom;
            }
        };
        if parallel {
            use rayon::prelude::*;
            let chunk = crate::ops::native::CHUNK;
            (grads.par_chunks(chunk), m.par_chunks_mut(chunk), v.par_chunks_mut(chunk), p.par_chunks_mut(chunk))
                .into_par_iter()
                .for_each(|(g, m, v, p)| update(g, m, v, p));
        } else {
            update(grads, m, v, p);
        }
    }
}

impl OpImpl for Adam {
    fn extents(&self) -> Vec<(View, usize)> {
        let mut e =
            vec![(self.params, self.n), (self.grads, self.n), (self.m, self.n), (self.v, self.n), (self.scalars, 3)];
        e.extend(self.loss_scale.map(|s| (s, super::loss_scale::State::WORDS)));
        e
    }

    fn run_cpu(&self, mem: &CpuMemory) {
        self.run_on(mem, false)
    }

    /// The same update chunk by chunk in parallel: each element's arithmetic is the
    /// reference's, so the result is bit-identical.
    fn run_native(&self, mem: &CpuMemory) {
        self.run_on(mem, true)
    }

    fn compile_gpu(&self, mem: &GpuMemory) -> Result<Vec<Dispatch>> {
        // m and v share one offset so that the kernel needs one; the layout guarantees it.
        if self.m.offset != self.v.offset {
            return Err(crate::Error::invalid("Adam moments m and v must sit at the same offset"));
        }
        let params = Params {
            n: u32_of(self.n, "parameter count")?,
            param_off: u32_of(self.params.offset, "offset")?,
            grad_off: u32_of(self.grads.offset, "offset")?,
            moment_off: u32_of(self.m.offset, "offset")?,
            scalars_off: u32_of(self.scalars.offset, "offset")?,
            beta1: self.config.beta1,
            beta2: self.config.beta2,
            eps: self.config.eps,
        };
        let uniform = mem.gpu.uniform(&params, "adam");
        let (state, overrides) = super::loss_scale::seed_binding(mem, self.loss_scale)?;
        let buffers = [
            &uniform,
            mem.buffer(self.grads.buf),
            mem.buffer(self.scalars.buf),
            mem.buffer(self.params.buf),
            mem.buffer(self.m.buf),
            mem.buffer(self.v.buf),
            state,
        ];
        Ok(vec![mem.gpu.dispatch(&ADAM, &overrides, &buffers, linear_groups(self.n)?)?])
    }
}
