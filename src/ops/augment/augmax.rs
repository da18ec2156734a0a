//! AugMax's inner maximisation (kernels in `shaders/augmax_*.wgsl`): each image's starting
//! (m, q) and one step of sign gradient ascent on them from the network's input gradient.
//! Weights go out as `[m, softmax(q)]` for [`super::augmix::Mix`].

use super::augmix::MIX_WEIGHTS;
use crate::error::{Error, Result};
use crate::gpu::{Access, Dispatch, Kernel};
use crate::ops::{CpuMemory, GpuMemory, Op, OpImpl, View, linear_groups, shaders, sign, u32_of};
use crate::perturb::{AUGMIX_WIDTH, SCHEDULE_WORDS, Schedule, augmax_start};

/// State per image: `[m, q0, q1, q2]`, then the last step's `[dL/dm, dL/dq0, dL/dq1, dL/dq2]`.
pub const AUGMAX_STATE: usize = 8;

const R: Access = Access::Read;
const RW: Access = Access::ReadWrite;
pub static START: Kernel = Kernel {
    name: "augmax_start",
    sources: &[shaders::RNG, shaders::SCHEDULE, shaders::AUGMAX, shaders::wgsl!("augment/augmax_start.wgsl")],
    entry: "augmax_start",
    bindings: &[Access::Uniform(16), R, RW, RW],
};
pub static ASCEND: Kernel = Kernel {
    name: "augmax_ascend",
    sources: &[shaders::AUGMAX, shaders::wgsl!("augment/augmax_ascend.wgsl")],
    entry: "augmax_ascend",
    bindings: &[Access::Uniform(16), R, R, R, R, R, RW, RW],
};
pub static KERNELS: [&Kernel; 2] = [&START, &ASCEND];

/// `[m, softmax(q)]`.
pub fn weights_of(m: f32, q: [f32; AUGMIX_WIDTH]) -> [f32; MIX_WEIGHTS] {
    let top = q.iter().copied().fold(f32::MIN, f32::max);
    let e = q.map(|v| (v - top).exp());
    let sum: f32 = e.iter().sum();
    [m, e[0] / sum, e[1] / sum, e[2] / sum]
}

fn check_whole(views: &[View]) -> Result<()> {
    if views.iter().any(|v| v.offset != 0) {
        return Err(Error::invalid("AugMax's buffers must start at offset 0"));
    }
    Ok(())
}

/// Each image's starting (m, q) from the schedule words (see [`augmax_start`]).
#[derive(Clone, Debug)]
pub struct AugMaxStart {
    pub schedule: View,
    pub state: View,
    pub weights: View,
    pub batch: usize,
}

impl AugMaxStart {
    pub fn op(self) -> Op {
        Op::AugMaxStart(self)
    }
}

impl OpImpl for AugMaxStart {
    fn extents(&self) -> Vec<(View, usize)> {
        vec![
            (self.schedule, SCHEDULE_WORDS),
            (self.state, self.batch * AUGMAX_STATE),
            (self.weights, self.batch * MIX_WEIGHTS),
        ]
    }

    fn run_cpu(&self, mem: &CpuMemory) {
        let words: [u32; SCHEDULE_WORDS] =
            mem.u32(self.schedule.buf)[self.schedule.offset..][..SCHEDULE_WORDS].try_into().expect("extent checked");
        let (schedule, epoch, step, batch) = Schedule::from_words(&words);
        let mut state = mem.f32_mut(self.state.buf);
        let mut weights = mem.f32_mut(self.weights.buf);
        for i in 0..self.batch {
            let (m, q) = augmax_start(schedule.seed, epoch, step * batch + i as u32);
            let s = &mut state[self.state.offset + i * AUGMAX_STATE..][..AUGMAX_STATE];
            s.copy_from_slice(&[m, q[0], q[1], q[2], 0.0, 0.0, 0.0, 0.0]);
            weights[self.weights.offset + i * MIX_WEIGHTS..][..MIX_WEIGHTS].copy_from_slice(&weights_of(m, q));
        }
    }

    fn compile_gpu(&self, mem: &GpuMemory) -> Result<Vec<Dispatch>> {
        check_whole(&[self.schedule, self.state, self.weights])?;
        let uniform = mem.gpu.uniform(&[u32_of(self.batch, "batch")?, 0, 0, 0], "augmax start");
        let buffers =
            [&uniform, mem.buffer(self.schedule.buf), mem.buffer(self.state.buf), mem.buffer(self.weights.buf)];
        let wg = [("WG", crate::ops::LINEAR_WG as f64)];
        Ok(vec![mem.gpu.dispatch(&START, &wg, &buffers, linear_groups(self.batch)?)?])
    }
}

/// One step of sign ascent on each image's (m, q) from `grad`, the loss's gradient with respect
/// to the mixed image of `x` and `chains` (formulas in `shaders/augmax_ascend.wgsl`).
#[derive(Clone, Debug)]
pub struct AugMaxAscend {
    pub batch: usize,
    pub len: usize,
    pub grad: View,
    pub x: View,
    pub chains: [View; AUGMIX_WIDTH],
    pub state: View,
    pub weights: View,
    pub alpha: f32,
}

impl AugMaxAscend {
    pub fn op(self) -> Op {
        Op::AugMaxAscend(self)
    }
}

impl OpImpl for AugMaxAscend {
    fn extents(&self) -> Vec<(View, usize)> {
        let n = self.batch * self.len;
        let mut e = vec![
            (self.grad, n),
            (self.x, n),
            (self.state, self.batch * AUGMAX_STATE),
            (self.weights, self.batch * MIX_WEIGHTS),
        ];
        e.extend(self.chains.iter().map(|&c| (c, n)));
        e
    }

    fn run_cpu(&self, mem: &CpuMemory) {
        let n = self.len;
        let read = |v: View, i: usize| mem.f32(v.buf)[v.offset + i * n..][..n].to_vec();
        for i in 0..self.batch {
            let g = read(self.grad, i);
            let dot = |v: &[f32]| g.iter().zip(v).map(|(&a, &b)| a as f64 * b as f64).sum::<f64>() as f32;
            let gx = dot(&read(self.x, i));
            let gc = self.chains.map(|c| dot(&read(c, i)));
            let (m, q) = {
                let s = mem.f32(self.state.buf);
                let s = &s[self.state.offset + i * AUGMAX_STATE..];
                (s[0], [s[1], s[2], s[3]])
            };
            let w = weights_of(m, q);
            let mixed: f32 = (0..AUGMIX_WIDTH).map(|j| w[1 + j] * gc[j]).sum();
            let dm = mixed - gx;
            let dq: [f32; AUGMIX_WIDTH] = std::array::from_fn(|j| m * w[1 + j] * (gc[j] - mixed));
            let m_next = (m + self.alpha * sign(dm)).clamp(0.0, 1.0);
            let q_next = std::array::from_fn(|j| q[j] + self.alpha * sign(dq[j]));
            mem.f32_mut(self.state.buf)[self.state.offset + i * AUGMAX_STATE..][..AUGMAX_STATE]
                .copy_from_slice(&[m_next, q_next[0], q_next[1], q_next[2], dm, dq[0], dq[1], dq[2]]);
            mem.f32_mut(self.weights.buf)[self.weights.offset + i * MIX_WEIGHTS..][..MIX_WEIGHTS]
                .copy_from_slice(&weights_of(m_next, q_next));
        }
    }

    fn compile_gpu(&self, mem: &GpuMemory) -> Result<Vec<Dispatch>> {
        let mut whole = vec![self.grad, self.x, self.state, self.weights];
        whole.extend(self.chains);
        check_whole(&whole)?;
        let params = [u32_of(self.batch, "batch")?, u32_of(self.len, "image size")?, self.alpha.to_bits(), 0];
        let uniform = mem.gpu.uniform(&params, "augmax ascend");
        let mut buffers = vec![&uniform, mem.buffer(self.grad.buf), mem.buffer(self.x.buf)];
        buffers.extend(self.chains.iter().map(|c| mem.buffer(c.buf)));
        buffers.extend([mem.buffer(self.state.buf), mem.buffer(self.weights.buf)]);
        let groups = crate::gpu::linear_grid(self.batch as u64)?;
        Ok(vec![mem.gpu.dispatch(&ASCEND, &[], &buffers, groups)?])
    }
}
