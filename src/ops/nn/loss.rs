//! Mean-squared-error and L1 losses, weighted, with their gradients; the value is reduced on the
//! GPU into a scalar that can accumulate over steps (read back once per epoch).

use super::reduce::SumAxis;
use crate::error::Result;
use crate::gpu::{Access, Dispatch, Kernel};
use crate::ops::native::{self, Input};
use crate::ops::{CpuMemory, Dest, GpuMemory, Op, OpImpl, View, linear_groups, shaders, u32_of};
use rayon::prelude::*;

const SOURCES: &[&str] = &[shaders::INDEX, shaders::LOSS_SEED_SCALE, shaders::wgsl!("nn/loss.wgsl")];
const BINDINGS: &[Access] = &seeding_bindings(size_of::<Params>() as u64);

/// The bindings of a kernel that computes a loss's terms and seeds its gradient: parameters of
/// `params` bytes, predictions, targets, the gradient, the terms, the loss-scale state (binding
/// 5, as `shaders/lib/loss_scale.wgsl` declares it).
pub(crate) const fn seeding_bindings(params: u64) -> [Access; 6] {
    [Access::Uniform(params), Access::Read, Access::Read, Access::ReadWrite, Access::ReadWrite, Access::Read]
}

pub static MSE_TERMS: Kernel = Kernel { name: "loss", sources: SOURCES, entry: "mse_terms", bindings: BINDINGS };
pub static L1_TERMS: Kernel = Kernel { name: "loss", sources: SOURCES, entry: "l1_terms", bindings: BINDINGS };
pub static KERNELS: [&Kernel; 2] = [&MSE_TERMS, &L1_TERMS];

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum LossKind {
    Mse,
    L1,
}

impl LossKind {
    pub(crate) fn term(self, d: f32) -> f32 {
        match self {
            LossKind::Mse => d * d,
            LossKind::L1 => d.abs(),
        }
    }
    /// d term / d prediction.
    pub(crate) fn derivative(self, d: f32) -> f32 {
        match self {
            LossKind::Mse => 2.0 * d,
            LossKind::L1 => crate::ops::sign(d),
        }
    }
}

/// `value (+)= weight * mean(term(pred - target))` and `grad (+)= d value / d pred`.
#[derive(Clone, Debug)]
pub struct Loss {
    pub kind: LossKind,
    pub pred: View,
    pub target: View,
    pub n: usize,
    pub weight: f32,
    /// Where the gradient goes and whether it adds to what is there.
    pub grad: Option<Dest>,
    /// The loss-scale state the gradient is multiplied by (see [`super::loss_scale`]).
    pub grad_scale: Option<View>,
    pub value: View,
    pub accumulate_value: bool,
    /// Also each sample's `weight * mean term` over its `n / samples` elements: (where, samples).
    pub per_sample: Option<(View, usize)>,
}

impl Loss {
    pub fn op(self) -> Op {
        Op::Loss(self)
    }

    /// Elements per sample of a per-sample loss.
    fn sample_len(samples: usize, n: usize) -> usize {
        n / samples.max(1)
    }
}

#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct Params {
    n: u32,
    pred_off: u32,
    target_off: u32,
    grad_off: u32,
    flags: u32,
    weight: f32,
    _pad: [u32; 2],
}

impl OpImpl for Loss {
    fn extents(&self) -> Vec<(View, usize)> {
        let mut e = vec![(self.pred, self.n), (self.target, self.n), (self.value, 1)];
        e.extend(self.grad.map(|Dest { view: g, .. }| (g, self.n)));
        e.extend(self.per_sample);
        e.extend(self.grad_scale.map(|s| (s, super::loss_scale::State::WORDS)));
        e
    }

    fn run_cpu(&self, mem: &CpuMemory) {
        let pred = mem.f32(self.pred.buf)[self.pred.offset..][..self.n].to_vec();
        let target = mem.f32(self.target.buf)[self.target.offset..][..self.n].to_vec();
        let diffs: Vec<f32> = pred.iter().zip(&target).map(|(p, t)| p - t).collect();
        let sum: f64 = diffs.iter().map(|&d| self.kind.term(d) as f64).sum();
        let value = self.weight * (sum / self.n as f64) as f32;
        {
            let mut out = mem.f32_mut(self.value.buf);
            let o = &mut out[self.value.offset];
            *o = if self.accumulate_value { *o + value } else { value };
        }
        if let Some((view, samples)) = self.per_sample {
            let len = Loss::sample_len(samples, self.n);
            let mut out = mem.f32_mut(view.buf);
            for (s, sample) in diffs.chunks_exact(len).take(samples).enumerate() {
                let sum: f64 = sample.iter().map(|&d| self.kind.term(d) as f64).sum();
                out[view.offset + s] = self.weight * (sum / len as f64) as f32;
            }
        }
        if let Some(Dest { view: grad, accumulate }) = self.grad {
            let scale = super::loss_scale::seed_factor(mem, self.grad_scale);
            let mut out = mem.f32_mut(grad.buf);
            for (i, &d) in diffs.iter().enumerate() {
                let g = self.weight * self.kind.derivative(d) / self.n as f32 * scale;
                let o = &mut out[grad.offset + i];
                *o = if accumulate { *o + g } else { g };
            }
        }
    }

    /// Terms summed in fixed chunks (f64), the chunks' sums added in order; the gradient
    /// written chunk by chunk beside them.
    fn run_native(&self, mem: &CpuMemory) {
        let n = self.n;
        let out_buf = self.grad.map_or(self.value.buf, |Dest { view: g, .. }| g.buf);
        let (pred, target) = (Input::read(mem, self.pred, n, out_buf), Input::read(mem, self.target, n, out_buf));
        let (pred, target, kind) = (&*pred, &*target, self.kind);
        let chunk_sum = |range: std::ops::Range<usize>| -> f64 {
            pred[range.clone()].iter().zip(&target[range]).map(|(p, t)| kind.term(p - t) as f64).sum()
        };
        let sums: Vec<f64> = (0..n.div_ceil(native::CHUNK))
            .into_par_iter()
            .map(|c| chunk_sum(c * native::CHUNK..n.min((c + 1) * native::CHUNK)))
            .collect();
        let samples = self.per_sample.map(|(_, samples)| {
            let len = Loss::sample_len(samples, n);
            (0..samples).into_par_iter().map(|s| chunk_sum(s * len..(s + 1) * len)).collect::<Vec<f64>>()
        });
        if let Some(Dest { view: grad, accumulate }) = self.grad {
            let factor = self.weight / n as f32 * super::loss_scale::seed_factor(mem, self.grad_scale);
            native::for_chunks(&mut mem.f32_mut(grad.buf)[grad.offset..][..n], |start, out| {
                for ((o, p), t) in out.iter_mut().zip(&pred[start..]).zip(&target[start..]) {
                    let g = kind.derivative(p - t) * factor;
                    *o = if accumulate { *o + g } else { g };
                }
            });
        }
        if let (Some((view, samples)), Some(sums)) = (self.per_sample, samples) {
            let len = Loss::sample_len(samples, n);
            let mut out = mem.f32_mut(view.buf);
            for (o, sum) in out[view.offset..][..samples].iter_mut().zip(sums) {
                *o = self.weight * (sum / len as f64) as f32;
            }
        }
        let value = self.weight * (sums.iter().sum::<f64>() / n as f64) as f32;
        let mut out = mem.f32_mut(self.value.buf);
        let o = &mut out[self.value.offset];
        *o = if self.accumulate_value { *o + value } else { value };
    }

    fn compile_gpu(&self, mem: &GpuMemory) -> Result<Vec<Dispatch>> {
        let (grad_off, flags, grad_buf) = match self.grad {
            Some(Dest { view: g, accumulate: acc }) => (g.offset, 1 | (acc as u32) << 1, mem.buffer(g.buf)),
            None => (0, 0, mem.dummy()),
        };
        let params = Params {
            n: u32_of(self.n, "loss size")?,
            pred_off: u32_of(self.pred.offset, "offset")?,
            target_off: u32_of(self.target.offset, "offset")?,
            grad_off: u32_of(grad_off, "offset")?,
            flags,
            weight: self.weight,
            _pad: [0; 2],
        };
        let kernel = match self.kind {
            LossKind::Mse => &MSE_TERMS,
            LossKind::L1 => &L1_TERMS,
        };
        let terms = mem.scratch(self.n as u64 * 4, "loss terms")?;
        let uniform = mem.gpu.uniform(&params, kernel.entry);
        let (scale, overrides) = super::loss_scale::seed_binding(mem, self.grad_scale)?;
        let buffers = [&uniform, mem.buffer(self.pred.buf), mem.buffer(self.target.buf), grad_buf, &terms, scale];
        let mut dispatches = vec![mem.gpu.dispatch(kernel, &overrides, &buffers, linear_groups(self.n)?)?];
        // Only the offsets of these views matter: the buffers are passed directly.
        let sum = SumAxis {
            x: View::at(self.value.buf, 0),
            out: self.value,
            outer: 1,
            mid: 1,
            inner: self.n,
            scale: self.weight / self.n as f32,
            accumulate: self.accumulate_value,
            derivative: None,
        };
        dispatches.extend(sum.dispatches(mem, &terms, mem.buffer(self.value.buf))?);
        if let Some((view, samples)) = self.per_sample {
            let len = Loss::sample_len(samples, self.n);
            let rows = SumAxis {
                x: View::at(view.buf, 0),
                out: view,
                outer: 1,
                mid: samples,
                inner: len,
                scale: self.weight / len as f32,
                accumulate: false,
                derivative: None,
            };
            dispatches.extend(rows.dispatches(mem, &terms, mem.buffer(view.buf))?);
        }
        Ok(dispatches)
    }
}
