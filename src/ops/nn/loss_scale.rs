//! Dynamic loss scaling for half-precision gradients (kernels and the rule in
//! `shaders/loss_scale.wgsl`, after `torch.cuda.amp.GradScaler`): the losses' gradient seeds
//! are multiplied by a scale kept on the GPU, Adam divides it out and skips a step whose
//! parameter gradients overflowed, and the scale halves after an overflow and doubles after
//! [`GROWTH_INTERVAL`] clean steps. The state is four u32 words, see [`State`].

use crate::error::Result;
use crate::gpu::{Access, Dispatch, Kernel};
use crate::ops::{CpuMemory, GpuMemory, Op, OpImpl, View, linear_groups, shaders, u32_of};

const BINDINGS: &[Access] = &[Access::Uniform(size_of::<Params>() as u64), Access::Read, Access::ReadWrite];
pub static FIND_OVERFLOW: Kernel = Kernel {
    name: "loss_scale",
    sources: &[shaders::INDEX, shaders::wgsl!("nn/loss_scale.wgsl")],
    entry: "find_overflow",
    bindings: BINDINGS,
};
pub static UPDATE_SCALE: Kernel = Kernel { entry: "update_scale", ..FIND_OVERFLOW };
pub static KERNELS: [&Kernel; 2] = [&FIND_OVERFLOW, &UPDATE_SCALE];

/// GradScaler's defaults: the first scale and the clean steps before it doubles.
pub const INITIAL_SCALE: f32 = 65536.0;
pub const GROWTH_INTERVAL: u32 = 2000;
const MAX_SCALE: f32 = 16_777_216.0;

/// The state's words: the scale's f32 bits, steps since the last overflow or growth, the
/// overflow flag of the step in flight, steps skipped so far.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct State {
    pub scale: f32,
    pub clean_steps: u32,
    pub overflowed: bool,
    pub skipped: u32,
}

impl State {
    pub const WORDS: usize = 4;

    pub fn initial() -> State {
        State { scale: INITIAL_SCALE, clean_steps: 0, overflowed: false, skipped: 0 }
    }

    pub fn words(self) -> [u32; 4] {
        [self.scale.to_bits(), self.clean_steps, self.overflowed as u32, self.skipped]
    }

    pub fn from_words(w: &[u32]) -> State {
        State { scale: f32::from_bits(w[0]), clean_steps: w[1], overflowed: w[2] != 0, skipped: w[3] }
    }

    /// The state after a step: the rule of `update_scale`.
    fn updated(self, interval: u32) -> State {
        let (scale, clean_steps, skipped) = if self.overflowed {
            ((0.5 * self.scale).max(1.0), 0, self.skipped + 1)
        } else if self.clean_steps + 1 >= interval {
            ((2.0 * self.scale).min(MAX_SCALE), 0, self.skipped)
        } else {
            (self.scale, self.clean_steps + 1, self.skipped)
        };
        State { scale, clean_steps, overflowed: false, skipped }
    }
}

/// The factor a gradient seed is multiplied by: the scale in `state`, or 1 without one (CPU
/// reference).
pub(crate) fn seed_factor(mem: &CpuMemory, state: Option<View>) -> f32 {
    state.map_or(1.0, |s| State::from_words(&mem.u32(s.buf)[s.offset..]).scale)
}

/// The binding and specialisation of a kernel that scales its seeds by `state` (or not).
pub(crate) fn seed_binding(mem: &GpuMemory, state: Option<View>) -> Result<(&wgpu::Buffer, Vec<(&'static str, f64)>)> {
    match state {
        Some(s) if s.offset != 0 => Err(crate::Error::invalid("the loss-scale state must start its buffer")),
        Some(s) => Ok((mem.buffer(s.buf), vec![("LOSS_SCALED", 1.0)])),
        None => Ok((mem.dummy_input(), Vec::new())),
    }
}

/// After a backward pass: flag the step in `state` if any of the `n` parameter gradients is
/// not finite (`Overflow`); after the update: the scale's rule, clearing the flag (`Update`).
#[derive(Clone, Debug)]
pub enum LossScale {
    FindOverflow { grads: View, n: usize, state: View },
    Update { state: View, interval: u32 },
}

impl LossScale {
    pub fn op(self) -> Op {
        Op::LossScale(self)
    }
    fn state(&self) -> View {
        match *self {
            LossScale::FindOverflow { state, .. } | LossScale::Update { state, .. } => state,
        }
    }
}

#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct Params {
    n: u32,
    grad_off: u32,
    interval: u32,
    _pad: u32,
}

impl OpImpl for LossScale {
    fn extents(&self) -> Vec<(View, usize)> {
        let mut e = vec![(self.state(), State::WORDS)];
        if let LossScale::FindOverflow { grads, n, .. } = *self {
            e.push((grads, n));
        }
        e
    }

    fn run_cpu(&self, mem: &CpuMemory) {
        let s = self.state();
        let state = State::from_words(&mem.u32(s.buf)[s.offset..]);
        let next = match *self {
            LossScale::FindOverflow { grads, n, .. } => {
                let overflowed = mem.f32(grads.buf)[grads.offset..][..n].iter().any(|g| !g.is_finite());
                State { overflowed: state.overflowed || overflowed, ..state }
            }
            LossScale::Update { interval, .. } => state.updated(interval),
        };
        mem.u32_mut(s.buf)[s.offset..s.offset + State::WORDS].copy_from_slice(&next.words());
    }

    fn compile_gpu(&self, mem: &GpuMemory) -> Result<Vec<Dispatch>> {
        let state = self.state();
        if state.offset != 0 {
            return Err(crate::Error::invalid("the loss-scale state must start its buffer"));
        }
        let (kernel, params, grads, groups) = match *self {
            LossScale::FindOverflow { grads, n, .. } => (
                &FIND_OVERFLOW,
                Params {
                    n: u32_of(n, "parameter count")?,
                    grad_off: u32_of(grads.offset, "offset")?,
                    interval: 0,
                    _pad: 0,
                },
                mem.buffer(grads.buf),
                linear_groups(n)?,
            ),
            LossScale::Update { interval, .. } => {
                (&UPDATE_SCALE, Params { n: 0, grad_off: 0, interval, _pad: 0 }, mem.dummy_input(), [1, 1, 1])
            }
        };
        let uniform = mem.gpu.uniform(&params, kernel.entry);
        Ok(vec![mem.gpu.dispatch(kernel, &[], &[&uniform, grads, mem.buffer(state.buf)], groups)?])
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The rule by hand: an overflow halves the scale (not below 1) and counts a skip; the
    /// interval's clean step doubles it (not above 2^24); the flag is cleared either way.
    #[test]
    fn the_scale_halves_on_overflow_and_doubles_after_the_interval() {
        let s = State { scale: 8.0, clean_steps: 2, overflowed: true, skipped: 1 };
        assert_eq!(s.updated(4), State { scale: 4.0, clean_steps: 0, overflowed: false, skipped: 2 });
        let low = State { scale: 1.0, ..s };
        assert_eq!(low.updated(4).scale, 1.0);
        let clean = State { overflowed: false, ..s };
        assert_eq!(clean.updated(4), State { scale: 8.0, clean_steps: 3, overflowed: false, skipped: 1 });
        assert_eq!(clean.updated(3), State { scale: 16.0, clean_steps: 0, overflowed: false, skipped: 1 });
        let top = State { scale: MAX_SCALE, ..clean };
        assert_eq!(top.updated(3).scale, MAX_SCALE);
        assert_eq!(State::from_words(&s.words()), s);
    }
}
