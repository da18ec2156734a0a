//! AdvBN's feature shift (kernels in `shaders/advbn.wgsl`): per-channel means of a feature map,
//! the shifted features f~ = max(b (f - mu) + a mu, floor) for per-channel multipliers (a, b)
//! shared by the batch, and one step of sign ascent on (a, b) from the loss's gradient with
//! respect to f~.

use crate::error::{Error, Result};
use crate::gpu::{Access, Dispatch, Kernel};
use crate::ops::{CpuMemory, GpuMemory, Op, OpImpl, View, linear_groups, shaders, sign, u32_of};

const BINDINGS: &[Access] =
    &[Access::Uniform(32), Access::Read, Access::Read, Access::ReadWrite, Access::ReadWrite, Access::ReadWrite];

macro_rules! advbn_kernel {
    ($name:ident, $entry:literal) => {
        pub static $name: Kernel = Kernel {
            name: "advbn",
            sources: &[shaders::INDEX, shaders::CHANNELS, shaders::wgsl!("adversarial/advbn.wgsl")],
            entry: $entry,
            bindings: BINDINGS,
        };
    };
}
advbn_kernel!(MEAN, "advbn_mean");
advbn_kernel!(SHIFT, "advbn_shift");
advbn_kernel!(ASCEND, "advbn_ascend");
pub static KERNELS: [&Kernel; 3] = [&MEAN, &SHIFT, &ASCEND];

/// Values per channel in the multiplier state: a, b, and the last step's dL/da, dL/db.
pub const STATE_PER_CHANNEL: usize = 4;

/// The features, their channel means and the multipliers, and how the shift is bounded.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FeatureShift {
    pub n: usize,
    pub c: usize,
    pub hw: usize,
    /// Features `[n, c, hw]`.
    pub f: View,
    /// `c` channel means.
    pub mu: View,
    /// `[a c][b c][dL/da c][dL/db c]`.
    pub state: View,
    /// The activation's least value: shifted features are clamped to it.
    pub floor: f32,
    /// Sign-ascent step and the range a and b are clipped to.
    pub step: f32,
    pub lo: f32,
    pub hi: f32,
}

#[derive(Clone, Copy, Debug)]
pub enum ShiftPass {
    /// The channel means of `f` into `mu`.
    Mean,
    /// The shifted features into `out`.
    Apply { out: View },
    /// One step on (a, b) from `grad`, dL/df~.
    Ascend { grad: View },
}

#[derive(Clone, Debug)]
pub struct ShiftOp {
    pub shift: FeatureShift,
    pub pass: ShiftPass,
}

impl FeatureShift {
    pub fn op(self, pass: ShiftPass) -> Op {
        Op::FeatureShift(ShiftOp { shift: self, pass })
    }
    fn len(&self) -> usize {
        self.n * self.c * self.hw
    }
    /// b (x - mu) + a mu for channel `ch`, before the clamp.
    fn shifted(&self, state: &[f32], mu: &[f32], ch: usize, x: f32) -> f32 {
        state[self.c + ch] * (x - mu[ch]) + state[ch] * mu[ch]
    }
}

impl OpImpl for ShiftOp {
    fn extents(&self) -> Vec<(View, usize)> {
        let s = &self.shift;
        let mut e = vec![(s.f, s.len()), (s.mu, s.c), (s.state, STATE_PER_CHANNEL * s.c)];
        match self.pass {
            ShiftPass::Mean => {}
            ShiftPass::Apply { out } => e.push((out, s.len())),
            ShiftPass::Ascend { grad } => e.push((grad, s.len())),
        }
        e
    }

    fn run_cpu(&self, mem: &CpuMemory) {
        let s = &self.shift;
        let (c, hw) = (s.c, s.hw);
        let channel = |i: usize| (i / hw) % c;
        let f = mem.f32(s.f.buf)[s.f.offset..][..s.len()].to_vec();
        match self.pass {
            ShiftPass::Mean => {
                let mut sums = vec![0.0f64; c];
                for (i, &x) in f.iter().enumerate() {
                    sums[channel(i)] += x as f64;
                }
                let mut mu = mem.f32_mut(s.mu.buf);
                for (ch, sum) in sums.iter().enumerate() {
                    mu[s.mu.offset + ch] = (sum / (s.n * hw) as f64) as f32;
                }
            }
            ShiftPass::Apply { out } => {
                let mu = mem.f32(s.mu.buf)[s.mu.offset..][..c].to_vec();
                let state = mem.f32(s.state.buf)[s.state.offset..][..2 * c].to_vec();
                let mut o = mem.f32_mut(out.buf);
                for (i, &x) in f.iter().enumerate() {
                    o[out.offset + i] = s.shifted(&state, &mu, channel(i), x).max(s.floor);
                }
            }
            ShiftPass::Ascend { grad } => {
                let mu = mem.f32(s.mu.buf)[s.mu.offset..][..c].to_vec();
                let g = mem.f32(grad.buf)[grad.offset..][..s.len()].to_vec();
                let mut state = mem.f32_mut(s.state.buf);
                let st = &mut state[s.state.offset..][..STATE_PER_CHANNEL * c];
                let mut sums = vec![(0.0f64, 0.0f64); c];
                for (i, (&x, &g)) in f.iter().zip(&g).enumerate() {
                    let ch = channel(i);
                    if s.shifted(st, &mu, ch, x) >= s.floor {
                        sums[ch].0 += (g * mu[ch]) as f64;
                        sums[ch].1 += (g * (x - mu[ch])) as f64;
                    }
                }
                for (ch, &(da, db)) in sums.iter().enumerate() {
                    let (da, db) = (da as f32, db as f32);
                    st[2 * c + ch] = da;
                    st[3 * c + ch] = db;
                    st[ch] = (st[ch] + s.step * sign(da)).clamp(s.lo, s.hi);
                    st[c + ch] = (st[c + ch] + s.step * sign(db)).clamp(s.lo, s.hi);
                }
            }
        }
    }

    fn compile_gpu(&self, mem: &GpuMemory) -> Result<Vec<Dispatch>> {
        let s = &self.shift;
        let (out_view, grad_view) = match self.pass {
            ShiftPass::Mean => (None, None),
            ShiftPass::Apply { out } => (Some(out), None),
            ShiftPass::Ascend { grad } => (None, Some(grad)),
        };
        let views = [Some(s.f), Some(s.mu), Some(s.state), out_view, grad_view];
        if views.iter().flatten().any(|v| v.offset != 0) {
            return Err(Error::invalid("AdvBN's feature-shift buffers must start at offset 0"));
        }
        let words = [
            u32_of(s.n, "batch")?,
            u32_of(s.c, "channels")?,
            u32_of(s.hw, "pixels")?,
            0,
            s.floor.to_bits(),
            s.step.to_bits(),
            s.lo.to_bits(),
            s.hi.to_bits(),
        ];
        let uniform = mem.gpu.uniform(&words, "advbn");
        let (kernel, groups) = match self.pass {
            ShiftPass::Mean => (&MEAN, [u32_of(s.c, "channels")?, 1, 1]),
            ShiftPass::Apply { .. } => (&SHIFT, linear_groups(s.len())?),
            ShiftPass::Ascend { .. } => (&ASCEND, [u32_of(s.c, "channels")?, 1, 1]),
        };
        let grad = grad_view.map_or(mem.dummy_input(), |g| mem.buffer(g.buf));
        let out = out_view.map_or(mem.dummy(), |o| mem.buffer(o.buf));
        let buffers = [&uniform, mem.buffer(s.f.buf), grad, mem.buffer(s.mu.buf), mem.buffer(s.state.buf), out];
        Ok(vec![mem.gpu.dispatch(kernel, &[], &buffers, groups)?])
    }
}
