//! L-infinity attacks on images in [0, 1]: PGD's random start and the signed-gradient step
//! shared by FGSM and PGD (kernels in `shaders/attack.wgsl`).

use crate::error::Result;
use crate::gpu::{Access, Dispatch, Kernel};
use crate::ops::{CpuMemory, GpuMemory, Op, OpImpl, View, linear_groups, shaders, sign, u32_of};
use crate::perturb::rng;

const SOURCES: &[&str] = &[shaders::INDEX, shaders::RNG, shaders::wgsl!("adversarial/attack.wgsl")];
const BINDINGS: &[Access] =
    &[Access::Uniform(size_of::<Params>() as u64), Access::Read, Access::Read, Access::ReadWrite];

pub static START: Kernel = Kernel { name: "attack", sources: SOURCES, entry: "attack_start", bindings: BINDINGS };
pub static STEP: Kernel = Kernel { name: "attack", sources: SOURCES, entry: "attack_step", bindings: BINDINGS };
pub static KERNELS: [&Kernel; 2] = [&START, &STEP];

#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Form {
    /// x = clip01(x0 + U(-epsilon, epsilon)), uniform from the counter RNG keyed by `key`.
    Start { key: u32 },
    /// x = clip01(clamp(x + alpha sign(grad), x0 - epsilon, x0 + epsilon)).
    Step { grad: View, alpha: f32 },
}

/// One attack pass over `n` values of the adversarial image `x` around the clean `x0`.
#[derive(Clone, Debug)]
pub struct Attack {
    pub form: Form,
    pub x: View,
    pub x0: View,
    pub n: usize,
    pub epsilon: f32,
}

impl Attack {
    pub fn op(self) -> Op {
        Op::Attack(self)
    }
}

#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct Params {
    n: u32,
    x_off: u32,
    x0_off: u32,
    grad_off: u32,
    alpha: f32,
    epsilon: f32,
    key: u32,
    _pad: u32,
}

impl Attack {
    /// The pass on the CPU, in parallel chunks or (`parallel` false) in one loop.
    fn run_on(&self, mem: &CpuMemory, parallel: bool) {
        let n = self.n;
        let x0 = crate::ops::native::Input::read(mem, self.x0, n, self.x.buf);
        let grad = match self.form {
            Form::Step { grad, .. } => Some(crate::ops::native::Input::read(mem, grad, n, self.x.buf)),
            Form::Start { .. } => None,
        };
        let (x0, grad) = (&*x0, grad.as_deref());
        let (eps, form) = (self.epsilon, self.form);
        let pass = |start: usize, x: &mut [f32]| {
            for (j, x) in x.iter_mut().enumerate() {
                let i = start + j;
                *x = match form {
                    Form::Start { key } => {
                        let u = rng::uniform(rng::rng_key(key, 0, i as u32));
                        (x0[i] + eps * (2.0 * u - 1.0)).clamp(0.0, 1.0)
                    }
                    Form::Step { alpha, .. } => {
                        let g = grad.map_or(0.0, |g| g[i]);
                        (*x + alpha * sign(g)).clamp(x0[i] - eps, x0[i] + eps).clamp(0.0, 1.0)
                    }
                };
            }
        };
        let mut x = mem.f32_mut(self.x.buf);
        let x = &mut x[self.x.offset..self.x.offset + n];
        if parallel {
            crate::ops::native::for_chunks(x, pass);
        } else {
            pass(0, x);
        }
    }
}

impl OpImpl for Attack {
    fn extents(&self) -> Vec<(View, usize)> {
        let mut e = vec![(self.x, self.n), (self.x0, self.n)];
        if let Form::Step { grad, .. } = self.form {
            e.push((grad, self.n));
        }
        e
    }

    fn run_cpu(&self, mem: &CpuMemory) {
        self.run_on(mem, false)
    }

    /// The reference's arithmetic per element, in parallel chunks: bit-identical.
    fn run_native(&self, mem: &CpuMemory) {
        self.run_on(mem, true)
    }

    fn compile_gpu(&self, mem: &GpuMemory) -> Result<Vec<Dispatch>> {
        let (kernel, grad, alpha, key) = match self.form {
            Form::Start { key } => (&START, None, 0.0, key),
            Form::Step { grad, alpha } => (&STEP, Some(grad), alpha, 0),
        };
        let params = Params {
            n: u32_of(self.n, "n")?,
            x_off: u32_of(self.x.offset, "offset")?,
            x0_off: u32_of(self.x0.offset, "offset")?,
            grad_off: u32_of(grad.map_or(0, |g| g.offset), "offset")?,
            alpha,
            epsilon: self.epsilon,
            key,
            _pad: 0,
        };
        let uniform = mem.gpu.uniform(&params, kernel.entry);
        let grad = grad.map_or(mem.dummy(), |g| mem.buffer(g.buf));
        let buffers = [&uniform, mem.buffer(self.x0.buf), grad, mem.buffer(self.x.buf)];
        Ok(vec![mem.gpu.dispatch(kernel, &[], &buffers, linear_groups(self.n)?)?])
    }
}
