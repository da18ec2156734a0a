//! Losses over several views of the same images (kernels and formulas in
//! `shaders/consistency.wgsl`): AugMix's for a regressor, the task loss on the clean view plus
//! lambda times the consistency of all views' predictions; and MaxUp's, the task loss of each
//! image's worst view.

use crate::error::{Error, Result};
use crate::gpu::{Dispatch, Kernel};
use crate::ops::nn::loss::LossKind;
use crate::ops::nn::reduce::SumAxis;
use crate::ops::{CpuMemory, Dest, GpuMemory, Op, OpImpl, View, shaders, u32_of};

/// Views per image the kernel takes at most.
pub const MAX_VIEWS: usize = 4;

pub static TERMS: Kernel = Kernel {
    name: "consistency",
    sources: &[shaders::LOSS_SEED_SCALE, shaders::wgsl!("augment/consistency.wgsl")],
    entry: "consistency_terms",
    bindings: &crate::ops::nn::loss::seeding_bindings(size_of::<Params>() as u64),
};
pub static WORST_TERMS: Kernel = Kernel { entry: "worst_view_terms", ..TERMS };
pub static KERNELS: [&Kernel; 2] = [&TERMS, &WORST_TERMS];

/// `values[0] (+)= mean_i weight * l(p_0i - y_i)` and `values[1] (+)= mean_i lambda * (1/K)
/// sum_k D(p_ki - mean_k p_ki)`, with `grad (+)=` the gradient of their sum. Predictions are
/// `views * samples` values, view-major; the first `samples` targets count.
#[derive(Clone, Debug)]
pub struct Consistency {
    pub on: ViewPredictions,
    pub lambda: f32,
    /// Two consecutive slots: the task term, then the consistency term.
    pub values: View,
    pub accumulate_value: bool,
}

/// What both losses over views read: `views * samples` predictions, view-major, of the task
/// loss `kind`; the first `samples` targets count; `weight` scales the task loss, and the
/// gradient goes to `grad` (written or added) when one is wanted.
#[derive(Clone, Copy, Debug)]
pub struct ViewPredictions {
    pub kind: LossKind,
    pub pred: View,
    pub target: View,
    pub samples: usize,
    pub views: usize,
    pub weight: f32,
    pub grad: Option<Dest>,
    /// The loss-scale state the gradient is multiplied by (see [`crate::ops::nn::loss_scale`]).
    pub grad_scale: Option<View>,
}

#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct Params {
    samples: u32,
    views: u32,
    pred_off: u32,
    target_off: u32,
    grad_off: u32,
    flags: u32,
    weight: f32,
    lambda: f32,
}

impl Consistency {
    pub fn op(self) -> Op {
        Op::Consistency(self)
    }

    /// D and its slope: the divergence between two predictions `d` apart under the task loss's
    /// likelihood (Gaussian for MSE: d^2; Laplace for L1: |d| + e^-|d| - 1).
    pub fn divergence(kind: LossKind, d: f32) -> (f32, f32) {
        match kind {
            LossKind::Mse => (d * d, 2.0 * d),
            LossKind::L1 => (d.abs() + (-d.abs()).exp() - 1.0, d.signum() * (1.0 - (-d.abs()).exp())),
        }
    }
}

impl OpImpl for Consistency {
    fn extents(&self) -> Vec<(View, usize)> {
        self.on.extents(self.values, 2)
    }

    fn run_cpu(&self, mem: &CpuMemory) {
        let on = &self.on;
        let (b, k) = (on.samples, on.views);
        let (pred, target) = on.read(mem);
        let (mut task, mut cons) = (0.0f64, 0.0f64);
        let mut grads = vec![0.0f32; b * k];
        for i in 0..b {
            let views: Vec<f32> = (0..k).map(|v| pred[v * b + i]).collect();
            let mean = views.iter().sum::<f32>() / k as f32;
            let d0 = views[0] - target[i];
            let (term, slope) = (on.kind.term(d0), on.kind.derivative(d0));
            task += (on.weight * term) as f64;
            let divergences: Vec<(f32, f32)> =
                views.iter().map(|&p| Consistency::divergence(on.kind, p - mean)).collect();
            cons += (self.lambda * divergences.iter().map(|d| d.0).sum::<f32>() / k as f32) as f64;
            let mean_slope = divergences.iter().map(|d| d.1).sum::<f32>() / k as f32;
            for (v, &(_, s)) in divergences.iter().enumerate() {
                grads[v * b + i] = self.lambda / (b * k) as f32 * (s - mean_slope);
            }
            grads[i] += on.weight * slope / b as f32;
        }
        on.store(
            mem,
            Dest { view: self.values, accumulate: self.accumulate_value },
            &[task / b as f64, cons / b as f64],
            grads,
        );
    }

    fn compile_gpu(&self, mem: &GpuMemory) -> Result<Vec<Dispatch>> {
        self.on.dispatches(mem, &TERMS, self.lambda, (self.values, 2), self.accumulate_value)
    }
}

impl ViewPredictions {
    /// What a loss writing `slots` values to `values` touches.
    fn extents(&self, values: View, slots: usize) -> Vec<(View, usize)> {
        let n = self.views * self.samples;
        let mut e = vec![(self.pred, n), (self.target, self.samples), (values, slots)];
        e.extend(self.grad.map(|Dest { view: g, .. }| (g, n)));
        e.extend(self.grad_scale.map(|s| (s, crate::ops::nn::loss_scale::State::WORDS)));
        e
    }

    /// The predictions and the targets (CPU reference).
    fn read(&self, mem: &CpuMemory) -> (Vec<f32>, Vec<f32>) {
        let pred = mem.f32(self.pred.buf)[self.pred.offset..][..self.samples * self.views].to_vec();
        let target = mem.f32(self.target.buf)[self.target.offset..][..self.samples].to_vec();
        (pred, target)
    }

    /// The CPU reference's results: `values[slot]` written or (accumulate) added, and the
    /// gradient where one is wanted.
    fn store(
        &self,
        mem: &CpuMemory,
        Dest { view: values, accumulate: accumulate_value }: Dest,
        means: &[f64],
        grads: Vec<f32>,
    ) {
        {
            let mut out = mem.f32_mut(values.buf);
            for (slot, &mean) in means.iter().enumerate() {
                let o = &mut out[values.offset + slot];
                *o = if accumulate_value { *o + mean as f32 } else { mean as f32 };
            }
        }
        if let Some(Dest { view: grad, accumulate }) = self.grad {
            let scale = crate::ops::nn::loss_scale::seed_factor(mem, self.grad_scale);
            let mut out = mem.f32_mut(grad.buf);
            for (i, g) in grads.into_iter().enumerate() {
                let g = g * scale;
                let o = &mut out[grad.offset + i];
                *o = if accumulate { *o + g } else { g };
            }
        }
    }

    /// `kernel` writes `slots` terms per image (slot-major); each slot's mean over the images
    /// goes to (or, `accumulate`, adds to) `values[slot]`.
    fn dispatches(
        &self,
        mem: &GpuMemory,
        kernel: &'static Kernel,
        lambda: f32,
        (values, slots): (View, usize),
        accumulate: bool,
    ) -> Result<Vec<Dispatch>> {
        if !(1..=MAX_VIEWS).contains(&self.views) {
            return Err(Error::invalid(format!("a loss over views takes 1 to {MAX_VIEWS}, not {}", self.views)));
        }
        let (grad_off, flags, grad_buf) = match self.grad {
            Some(Dest { view: g, accumulate: acc }) => (g.offset, 1 | (acc as u32) << 1, mem.buffer(g.buf)),
            None => (0, 0, mem.dummy()),
        };
        let params = Params {
            samples: u32_of(self.samples, "batch")?,
            views: self.views as u32,
            pred_off: u32_of(self.pred.offset, "offset")?,
            target_off: u32_of(self.target.offset, "offset")?,
            grad_off: u32_of(grad_off, "offset")?,
            flags: flags | ((self.kind == LossKind::L1) as u32) << 2,
            weight: self.weight,
            lambda,
        };
        let terms = mem.scratch((slots * self.samples) as u64 * 4, "view-loss terms")?;
        let uniform = mem.gpu.uniform(&params, kernel.entry);
        let (scale, overrides) = crate::ops::nn::loss_scale::seed_binding(mem, self.grad_scale)?;
        let buffers = [&uniform, mem.buffer(self.pred.buf), mem.buffer(self.target.buf), grad_buf, &terms, scale];
        let groups = crate::gpu::linear_grid((self.samples as u64).div_ceil(64))?;
        let mut dispatches = vec![mem.gpu.dispatch(kernel, &overrides, &buffers, groups)?];
        // Only the offsets of these views matter: the buffers are passed directly.
        let sum = SumAxis {
            x: View::at(values.buf, 0),
            out: values,
            outer: 1,
            mid: slots,
            inner: self.samples,
            scale: 1.0 / self.samples as f32,
            accumulate,
            derivative: None,
        };
        dispatches.extend(sum.dispatches(mem, &terms, mem.buffer(values.buf))?);
        Ok(dispatches)
    }
}

/// `value (+)= mean_i weight * max_k l(p_ki - y_i)` and `grad (+)=` its gradient: weight *
/// l'(p_ki - y_i) / samples at each image's worst view k (the first on a tie), zero at the others.
/// Predictions are `views * samples` values, view-major; the first `samples` targets count.
#[derive(Clone, Debug)]
pub struct WorstView {
    pub on: ViewPredictions,
    pub value: View,
    pub accumulate_value: bool,
}

impl WorstView {
    pub fn op(self) -> Op {
        Op::WorstView(self)
    }
}

impl OpImpl for WorstView {
    fn extents(&self) -> Vec<(View, usize)> {
        self.on.extents(self.value, 1)
    }

    fn run_cpu(&self, mem: &CpuMemory) {
        let on = &self.on;
        let (b, k) = (on.samples, on.views);
        let (pred, target) = on.read(mem);
        let mut sum = 0.0f64;
        let mut grads = vec![0.0f32; b * k];
        for i in 0..b {
            let d = |v: usize| pred[v * b + i] - target[i];
            let worst = (1..k).fold(0, |w, v| if on.kind.term(d(v)) > on.kind.term(d(w)) { v } else { w });
            sum += (on.weight * on.kind.term(d(worst))) as f64;
            grads[worst * b + i] = on.weight * on.kind.derivative(d(worst)) / b as f32;
        }
        on.store(mem, Dest { view: self.value, accumulate: self.accumulate_value }, &[sum / b as f64], grads);
    }

    fn compile_gpu(&self, mem: &GpuMemory) -> Result<Vec<Dispatch>> {
        self.on.dispatches(mem, &WORST_TERMS, 0.0, (self.value, 1), self.accumulate_value)
    }
}
