//! Elementwise arithmetic: fill, scale, add, axpy.

use crate::error::Result;
use crate::gpu::{Access, Dispatch, Kernel};
use crate::ops::native::{self, Input};
use crate::ops::{CpuMemory, GpuMemory, OpImpl, View, linear_groups, shaders, u32_of};

const SOURCES: &[&str] = &[shaders::INDEX, shaders::wgsl!("nn/elementwise.wgsl")];
const BINDINGS: &[Access] =
    &[Access::Uniform(size_of::<Params>() as u64), Access::Read, Access::Read, Access::ReadWrite];

const fn kernel(entry: &'static str) -> Kernel {
    Kernel { name: "elementwise", sources: SOURCES, entry, bindings: BINDINGS }
}

pub static FILL: Kernel = kernel("fill");
pub static SCALE: Kernel = kernel("scale");
pub static ADD: Kernel = kernel("add");
pub static AXPY: Kernel = kernel("axpy");
pub static KERNELS: [&Kernel; 4] = [&FILL, &SCALE, &ADD, &AXPY];

#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Form {
    /// out = alpha
    Fill { alpha: f32 },
    /// out = alpha * x
    Scale { x: View, alpha: f32 },
    /// out = alpha * x + beta * y
    Add { x: View, y: View, alpha: f32, beta: f32 },
    /// out += alpha * x
    Axpy { x: View, alpha: f32 },
}

#[derive(Clone, Debug)]
pub struct Elementwise {
    pub form: Form,
    pub out: View,
    pub n: usize,
}

impl Elementwise {
    pub fn fill(out: View, n: usize, alpha: f32) -> crate::ops::Op {
        crate::ops::Op::Elementwise(Elementwise { form: Form::Fill { alpha }, out, n })
    }
    pub fn scale(x: View, out: View, n: usize, alpha: f32) -> crate::ops::Op {
        crate::ops::Op::Elementwise(Elementwise { form: Form::Scale { x, alpha }, out, n })
    }
    pub fn add(x: View, y: View, out: View, n: usize, alpha: f32, beta: f32) -> crate::ops::Op {
        crate::ops::Op::Elementwise(Elementwise { form: Form::Add { x, y, alpha, beta }, out, n })
    }
    pub fn axpy(x: View, out: View, n: usize, alpha: f32) -> crate::ops::Op {
        crate::ops::Op::Elementwise(Elementwise { form: Form::Axpy { x, alpha }, out, n })
    }
}

#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct Params {
    n: u32,
    out_off: u32,
    x_off: u32,
    y_off: u32,
    alpha: f32,
    beta: f32,
    _pad: [u32; 2],
}

impl OpImpl for Elementwise {
    fn extents(&self) -> Vec<(View, usize)> {
        let mut e = vec![(self.out, self.n)];
        match self.form {
            Form::Fill { .. } => {}
            Form::Scale { x, .. } | Form::Axpy { x, .. } => e.push((x, self.n)),
            Form::Add { x, y, .. } => e.extend([(x, self.n), (y, self.n)]),
        }
        e
    }

    fn run_cpu(&self, mem: &CpuMemory) {
        let n = self.n;
        let o = self.out.offset;
        match self.form {
            Form::Fill { alpha } => mem.f32_mut(self.out.buf)[o..o + n].fill(alpha),
            Form::Scale { x, alpha } => {
                let xs = mem.f32(x.buf)[x.offset..x.offset + n].to_vec();
                for (out, x) in mem.f32_mut(self.out.buf)[o..o + n].iter_mut().zip(xs) {
                    *out = alpha * x;
                }
            }
            Form::Add { x, y, alpha, beta } => {
                let xs = mem.f32(x.buf)[x.offset..x.offset + n].to_vec();
                let ys = mem.f32(y.buf)[y.offset..y.offset + n].to_vec();
                for ((out, x), y) in mem.f32_mut(self.out.buf)[o..o + n].iter_mut().zip(xs).zip(ys) {
                    *out = alpha * x + beta * y;
                }
            }
            Form::Axpy { x, alpha } => {
                let xs = mem.f32(x.buf)[x.offset..x.offset + n].to_vec();
                for (out, x) in mem.f32_mut(self.out.buf)[o..o + n].iter_mut().zip(xs) {
                    *out += alpha * x;
                }
            }
        }
    }

    fn run_native(&self, mem: &CpuMemory) {
        let (n, out) = (self.n, self.out);
        let read = |v: View| Input::read(mem, v, n, out.buf);
        match self.form {
            Form::Fill { alpha } => {
                native::for_chunks(&mut mem.f32_mut(out.buf)[out.offset..][..n], |_, o| o.fill(alpha))
            }
            Form::Scale { x, alpha } => {
                let x = read(x);
                let x = &*x;
                native::for_chunks(&mut mem.f32_mut(out.buf)[out.offset..][..n], |start, o| {
                    o.iter_mut().zip(&x[start..]).for_each(|(o, &x)| *o = alpha * x);
                });
            }
            Form::Add { x, y, alpha, beta } => {
                let (x, y) = (read(x), read(y));
                let (x, y) = (&*x, &*y);
                native::for_chunks(&mut mem.f32_mut(out.buf)[out.offset..][..n], |start, o| {
                    for ((o, &x), &y) in o.iter_mut().zip(&x[start..]).zip(&y[start..]) {
                        *o = alpha * x + beta * y;
                    }
                });
            }
            Form::Axpy { x, alpha } => {
                let x = read(x);
                let x = &*x;
                native::for_chunks(&mut mem.f32_mut(out.buf)[out.offset..][..n], |start, o| {
                    o.iter_mut().zip(&x[start..]).for_each(|(o, &x)| *o += alpha * x);
                });
            }
        }
    }

    fn compile_gpu(&self, mem: &GpuMemory) -> Result<Vec<Dispatch>> {
        let (kernel, x, y, alpha, beta) = match self.form {
            Form::Fill { alpha } => (&FILL, None, None, alpha, 0.0),
            Form::Scale { x, alpha } => (&SCALE, Some(x), None, alpha, 0.0),
            Form::Add { x, y, alpha, beta } => (&ADD, Some(x), Some(y), alpha, beta),
            Form::Axpy { x, alpha } => (&AXPY, Some(x), None, alpha, 0.0),
        };
        let params = Params {
            n: u32_of(self.n, "n")?,
            out_off: u32_of(self.out.offset, "offset")?,
            x_off: u32_of(x.map_or(0, |v| v.offset), "offset")?,
            y_off: u32_of(y.map_or(0, |v| v.offset), "offset")?,
            alpha,
            beta,
            _pad: [0; 2],
        };
        let uniform = mem.gpu.uniform(&params, kernel.entry);
        let bind = |v: Option<View>| v.map_or(mem.dummy(), |v| mem.buffer(v.buf));
        let d = mem.gpu.dispatch(
            kernel,
            &[],
            &[&uniform, bind(x), bind(y), mem.buffer(self.out.buf)],
            linear_groups(self.n)?,
        )?;
        Ok(vec![d])
    }
}
