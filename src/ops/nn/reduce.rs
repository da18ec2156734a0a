//! Sums over all axes of a `[outer, mid, inner]` view but the middle one (see `reduce.wgsl`).

use super::activation::Derivative;
use crate::error::Result;
use crate::gpu::{Access, Dispatch, Kernel, linear_grid};
use crate::ops::native;
use crate::ops::{CpuMemory, GpuMemory, Op, OpImpl, View, shaders, u32_of};
use rayon::prelude::*;

const SUM_AXIS_FIELDS: Kernel = Kernel {
    name: "reduce",
    sources: &[shaders::INDEX, shaders::ACTIVATE, shaders::wgsl!("nn/reduce.wgsl")],
    entry: "sum_axis",
    bindings: &[Access::Uniform(size_of::<Params>() as u64), Access::Read, Access::ReadWrite, Access::Read],
};
pub static SUM_AXIS: Kernel = SUM_AXIS_FIELDS;
pub static SUM_AXIS_SERIAL: Kernel = Kernel { entry: "sum_axis_serial", ..SUM_AXIS_FIELDS };
pub static KERNELS: [&Kernel; 2] = [&SUM_AXIS, &SUM_AXIS_SERIAL];

/// Threads per workgroup (a power of two, at most the shader's MAX_WG).
const WG: u32 = 256;
/// Terms one workgroup sums before the reduction is split over several workgroups.
const TERMS_PER_GROUP: usize = 64 * WG as usize;
/// Up to this many terms per output, one invocation sums an output alone.
const SERIAL_TERMS: usize = 1024;

/// `out[j] = scale * sum_{o,i} x[o, j, i]`, plus `out[j]` if `accumulate`.
#[derive(Clone, Debug)]
pub struct SumAxis {
    pub x: View,
    pub out: View,
    pub outer: usize,
    pub mid: usize,
    pub inner: usize,
    pub scale: f32,
    pub accumulate: bool,
    /// x read through a fused activation's derivative (a bias gradient).
    pub derivative: Option<Derivative>,
}

impl SumAxis {
    /// Sum of all `n` elements (times `scale`) into one value.
    pub fn total(x: View, out: View, n: usize, scale: f32) -> Op {
        Op::SumAxis(SumAxis { x, out, outer: 1, mid: 1, inner: n, scale, accumulate: false, derivative: None })
    }
    /// Sums of each row of a `[rows, cols]` matrix.
    pub fn rows(x: View, out: View, rows: usize, cols: usize) -> Op {
        Op::SumAxis(SumAxis {
            x,
            out,
            outer: 1,
            mid: rows,
            inner: cols,
            scale: 1.0,
            accumulate: false,
            derivative: None,
        })
    }
    /// Sums of each column of a `[rows, cols]` matrix.
    pub fn columns(x: View, out: View, rows: usize, cols: usize, accumulate: bool) -> Op {
        Op::SumAxis(SumAxis { x, out, outer: rows, mid: cols, inner: 1, scale: 1.0, accumulate, derivative: None })
    }
}

#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct Params {
    outer: u32,
    mid: u32,
    inner: u32,
    splits: u32,
    x_off: u32,
    out_off: u32,
    accumulate: u32,
    scale: f32,
    act_shift: i32,
    _pad: [u32; 3],
}

impl OpImpl for SumAxis {
    fn extents(&self) -> Vec<(View, usize)> {
        let len = self.outer * self.mid * self.inner;
        let mut e = vec![(self.x, len), (self.out, self.mid)];
        e.extend(self.derivative.map(|d| (d.y, len)));
        e
    }

    fn run_cpu(&self, mem: &CpuMemory) {
        let data = Derivative::applied(self.derivative, mem, self.x, self.outer * self.mid * self.inner);
        let x = &data[..];
        let mut sums = vec![0.0f64; self.mid];
        for o in 0..self.outer {
            for (j, sum) in sums.iter_mut().enumerate() {
                let row = &x[(o * self.mid + j) * self.inner..][..self.inner];
                *sum += row.iter().map(|&v| v as f64).sum::<f64>();
            }
        }
        drop(data);
        let mut out = mem.f32_mut(self.out.buf);
        for (j, sum) in sums.into_iter().enumerate() {
            let v = self.scale * sum as f32;
            let o = &mut out[self.out.offset + j];
            *o = if self.accumulate { *o + v } else { v };
        }
    }

    /// Fixed groups of `outer` rows (or of a row's elements, where there is one row) summed in
    /// parallel, each in f64, the groups' sums added in order.
    fn run_native(&self, mem: &CpuMemory) {
        let len = self.outer * self.mid * self.inner;
        let x = Derivative::input(self.derivative, mem, self.x, len, self.out.buf);
        let x = &*x;
        let (mid, inner) = (self.mid, self.inner);
        let sums: Vec<f64> = if self.outer > 1 {
            let rows = (native::CHUNK / (mid * inner).max(1)).max(1);
            let groups: Vec<Vec<f64>> = (0..self.outer.div_ceil(rows))
                .into_par_iter()
                .map(|group| {
                    let mut sums = vec![0.0f64; mid];
                    for o in group * rows..((group + 1) * rows).min(self.outer) {
                        for (j, sum) in sums.iter_mut().enumerate() {
                            *sum += x[(o * mid + j) * inner..][..inner].iter().map(|&v| v as f64).sum::<f64>();
                        }
                    }
                    sums
                })
                .collect();
            (0..mid).map(|j| groups.iter().map(|g| g[j]).sum()).collect()
        } else {
            (0..mid)
                .map(|j| {
                    let row = &x[j * inner..][..inner];
                    let parts: Vec<f64> =
                        row.par_chunks(native::CHUNK).map(|c| c.iter().map(|&v| v as f64).sum::<f64>()).collect();
                    parts.into_iter().sum()
                })
                .collect()
        };
        let mut out = mem.f32_mut(self.out.buf);
        for (o, sum) in out[self.out.offset..self.out.offset + mid].iter_mut().zip(sums) {
            let v = self.scale * sum as f32;
            *o = if self.accumulate { *o + v } else { v };
        }
    }

    fn compile_gpu(&self, mem: &GpuMemory) -> Result<Vec<Dispatch>> {
        self.dispatches(mem, mem.buffer(self.x.buf), mem.buffer(self.out.buf))
    }
}

impl SumAxis {
    /// The dispatches of this reduction with `x` and `out` in the given buffers (ops that reduce
    /// their own scratch buffers call this directly).
    pub(crate) fn dispatches(&self, mem: &GpuMemory, x: &wgpu::Buffer, out: &wgpu::Buffer) -> Result<Vec<Dispatch>> {
        let terms = self.outer * self.inner;
        let (code, act_shift) = Derivative::gpu_terms(self.derivative, self.x)?;
        let act_y = self.derivative.map_or(mem.dummy_input(), |d| mem.buffer(d.y.buf));
        let splits = terms.div_ceil(TERMS_PER_GROUP).max(1);
        let mut params = Params {
            outer: u32_of(self.outer, "outer")?,
            mid: u32_of(self.mid, "mid")?,
            inner: u32_of(self.inner, "inner")?,
            splits: u32_of(splits, "splits")?,
            x_off: u32_of(self.x.offset, "offset")?,
            out_off: u32_of(self.out.offset, "offset")?,
            accumulate: self.accumulate as u32,
            scale: self.scale,
            act_shift,
            _pad: [0; 3],
        };
        let overrides = [("WG", WG as f64), ("X_DERIVATIVE", code as f64)];
        // Stage 2 sums partials, which already went through the derivative.
        let plain = [("WG", WG as f64), ("X_DERIVATIVE", 0.0)];
        let groups = |count: usize| linear_grid(count as u64);
        if terms <= SERIAL_TERMS {
            let uniform = mem.gpu.uniform(&params, "sum_axis_serial");
            let d = mem.gpu.dispatch(
                &SUM_AXIS_SERIAL,
                &overrides,
                &[&uniform, x, out, act_y],
                groups(self.mid.div_ceil(WG as usize))?,
            )?;
            return Ok(vec![d]);
        }
        if splits == 1 {
            let uniform = mem.gpu.uniform(&params, "sum_axis");
            let d = mem.gpu.dispatch(&SUM_AXIS, &overrides, &[&uniform, x, out, act_y], groups(self.mid)?)?;
            return Ok(vec![d]);
        }
        // Stage 1: `splits` partial sums per output; stage 2: sum the partials of each output.
        let partials = mem.scratch((self.mid * splits * 4) as u64, "sum_axis partials")?;
        let (final_scale, accumulate) = (params.scale, params.accumulate);
        params.scale = 1.0;
        params.accumulate = 0;
        params.out_off = 0;
        let stage1 = mem.gpu.uniform(&params, "sum_axis stage 1");
        let stage2 = mem.gpu.uniform(
            &Params {
                outer: 1,
                mid: params.mid,
                inner: params.splits,
                splits: 1,
                x_off: 0,
                out_off: u32_of(self.out.offset, "offset")?,
                accumulate,
                scale: final_scale,
                act_shift: 0,
                _pad: [0; 3],
            },
            "sum_axis stage 2",
        );
        let first =
            mem.gpu.dispatch(&SUM_AXIS, &overrides, &[&stage1, x, &partials, act_y], groups(self.mid * splits)?)?;
        let second =
            mem.gpu.dispatch(&SUM_AXIS, &plain, &[&stage2, &partials, out, mem.dummy_input()], groups(self.mid)?)?;
        Ok(vec![first, second])
    }
}
