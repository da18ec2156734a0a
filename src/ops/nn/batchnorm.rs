//! BatchNorm2d and InstanceNorm2d (PyTorch semantics; kernels in `shaders/batchnorm.wgsl`):
//! statistics over the batch (with the running-statistics update) or over each sample's map,
//! normalisation, and the backward pass through the statistics. Either may normalise a slice of
//! a tensor's samples and channels (AugMax's DuBIN: instance statistics on half the channels, and
//! separate BatchNorms for clean and augmented samples). Parameters sit in the flat parameter
//! buffer (views at offsets), the statistics and the backward pass's sums in a per-layer `stats`
//! buffer of 4 values per group (a channel, or a sample's channel).

use crate::error::Result;
use crate::gpu::{Access, Dispatch, Kernel};
use crate::ops::native::{self, Input};
use crate::ops::{CpuMemory, GpuMemory, Op, OpImpl, View, linear_groups, shaders, u32_of};
use rayon::prelude::*;

const BINDINGS: &[Access] = &[
    Access::Uniform(size_of::<Params>() as u64),
    Access::Read,
    Access::Read,
    Access::ReadWrite,
    Access::ReadWrite,
    Access::ReadWrite,
    Access::ReadWrite,
];

macro_rules! bn_kernel {
    ($name:ident, $entry:literal) => {
        pub static $name: Kernel = Kernel {
            name: "batchnorm",
            sources: &[shaders::INDEX, shaders::CHANNELS, shaders::wgsl!("nn/batchnorm.wgsl")],
            entry: $entry,
            bindings: BINDINGS,
        };
    };
}
bn_kernel!(STATS, "bn_stats");
bn_kernel!(APPLY, "bn_apply");
bn_kernel!(BACKWARD_REDUCE, "bn_backward_reduce");
bn_kernel!(BACKWARD_INPUT, "bn_backward_input");
pub static KERNELS: [&Kernel; 4] = [&STATS, &APPLY, &BACKWARD_REDUCE, &BACKWARD_INPUT];

/// PyTorch's defaults.
pub const EPS: f32 = 1e-5;
pub const MOMENTUM: f32 = 0.1;

/// A normalisation over `[n, c, hw]` and where its parameters are.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct BatchNorm {
    pub n: usize,
    pub c: usize,
    pub hw: usize,
    /// Channels per sample in memory: `c`, or more when this normalises a slice of them (the
    /// views then start at the slice's first channel of the first sample).
    pub stride: usize,
    pub gamma: View,
    pub beta: View,
    pub statistics: Statistics,
    /// 4 values per group: mean, inverse standard deviation, and the backward pass's two sums.
    pub stats: View,
}

/// What a normalisation's statistics run over.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Statistics {
    /// Each channel over the batch (BatchNorm2d), with running statistics for evaluation.
    Batch { running_mean: View, running_var: View, count: View },
    /// Each sample's channel over its map (InstanceNorm2d without running statistics: the same
    /// in training and evaluation).
    Instance,
}

#[derive(Clone, Copy, Debug)]
pub enum BnPass {
    /// Training: batch statistics into `stats`, running statistics and count updated.
    Stats { x: View },
    /// y = (x - mean) invstd gamma + beta, with the batch's statistics or (`running`) the
    /// running ones.
    Normalize { x: View, y: View, running: bool },
    /// dgamma, dbeta (each (view, accumulate), when parameter gradients are wanted) and the sums
    /// the input gradient needs.
    ReduceGrads { x: View, dy: View, running: bool, dgamma: Option<(View, View, bool)> },
    /// The input gradient (after `ReduceGrads`), written or (`accumulate`) added.
    InputGrad { x: View, dy: View, dx: View, running: bool, accumulate: bool },
}

#[derive(Clone, Debug)]
pub struct BatchNormOp {
    pub bn: BatchNorm,
    pub pass: BnPass,
}

impl BatchNormOp {
    pub fn op(bn: BatchNorm, pass: BnPass) -> Op {
        Op::BatchNorm(BatchNormOp { bn, pass })
    }
}

#[repr(C)]
#[derive(Clone, Copy, Default, bytemuck::Pod, bytemuck::Zeroable)]
struct Params {
    n: u32,
    c: u32,
    hw: u32,
    flags: u32,
    eps: f32,
    momentum: f32,
    x_off: u32,
    dy_off: u32,
    out_off: u32,
    gamma_off: u32,
    beta_off: u32,
    mean_off: u32,
    var_off: u32,
    count_off: u32,
    dgamma_off: u32,
    dbeta_off: u32,
    stride: u32,
    _pad: [u32; 3],
}

impl BatchNorm {
    /// Elements normalised.
    fn len(&self) -> usize {
        self.n * self.c * self.hw
    }
    /// Where logical element `i` (of `[n, c, hw]`) sits in memory.
    fn at(&self, i: usize) -> usize {
        let (sample, rest) = (i / (self.c * self.hw), i % (self.c * self.hw));
        sample * self.stride * self.hw + rest
    }
    fn instance(&self) -> bool {
        self.statistics == Statistics::Instance
    }
    /// Whether a pass asked for the running statistics uses them (instance statistics have none).
    fn uses_running(&self, running: bool) -> bool {
        running && !self.instance()
    }
    /// Groups with statistics of their own: channels, or (instance) channels of each sample.
    pub fn groups(&self) -> usize {
        if self.instance() { self.n * self.c } else { self.c }
    }
    /// Elements per group.
    fn count(&self) -> usize {
        if self.instance() { self.hw } else { self.n * self.hw }
    }
    /// Element k of group g, in memory.
    fn element(&self, g: usize, k: usize) -> usize {
        if self.instance() {
            self.at((g / self.c) * self.c * self.hw + (g % self.c) * self.hw + k)
        } else {
            self.at((k / self.hw) * self.c * self.hw + g * self.hw + k % self.hw)
        }
    }
    /// Where each run of `hw` consecutive elements of group g starts in memory, in the order of
    /// the group's elements ([`BatchNorm::element`] of k is run k / hw, element k % hw).
    fn runs(&self, g: usize) -> impl Iterator<Item = usize> + '_ {
        let runs = if self.instance() { 1 } else { self.n };
        (0..runs).map(move |r| self.element(g, r * self.hw))
    }

    /// The group of logical element `i`.
    fn group(&self, i: usize) -> usize {
        let ch = (i / self.hw) % self.c;
        if self.instance() { (i / (self.c * self.hw)) * self.c + ch } else { ch }
    }
}

impl BatchNormOp {
    /// Group g's batch statistics into `stats`, and into the running ones for a BatchNorm.
    fn store_statistics(&self, mem: &CpuMemory, g: usize, mean: f64, var: f64) {
        let (bn, groups, count) = (&self.bn, self.bn.groups(), self.bn.count());
        {
            let mut s = mem.f32_mut(bn.stats.buf);
            s[bn.stats.offset + g] = mean as f32;
            s[bn.stats.offset + groups + g] = 1.0 / (var as f32 + EPS).sqrt();
        }
        if let Statistics::Batch { running_mean, running_var, .. } = bn.statistics {
            let unbiased = var * count as f64 / (count.max(2) - 1) as f64;
            let m = MOMENTUM as f64;
            let mut p = mem.f32_mut(running_mean.buf);
            let rm = &mut p[running_mean.offset + g];
            *rm = ((1.0 - m) * *rm as f64 + m * mean) as f32;
            drop(p);
            let mut p = mem.f32_mut(running_var.buf);
            let rv = &mut p[running_var.offset + g];
            *rv = ((1.0 - m) * *rv as f64 + m * unbiased) as f32;
        }
    }

    /// Each group's sums of dy and dy·x̂ into `stats`, and per channel into dgamma and dbeta.
    fn store_gradient_sums(&self, mem: &CpuMemory, sums: &[(f64, f64)], dgamma: Option<(View, View, bool)>) {
        let (bn, groups) = (&self.bn, self.bn.groups());
        let mut channels = vec![(0.0f64, 0.0f64); bn.c];
        {
            let mut st = mem.f32_mut(bn.stats.buf);
            for (g, &(s, sx)) in sums.iter().enumerate() {
                st[bn.stats.offset + 2 * groups + g] = s as f32;
                st[bn.stats.offset + 3 * groups + g] = sx as f32;
                let channel = &mut channels[g % bn.c];
                (channel.0, channel.1) = (channel.0 + s, channel.1 + sx);
            }
        }
        if let Some((dg, db, acc)) = dgamma {
            let mut out = mem.f32_mut(dg.buf);
            for (ch, (s, sx)) in channels.into_iter().enumerate() {
                let add = |o: &mut f32, v: f64| *o = if acc { *o + v as f32 } else { v as f32 };
                add(&mut out[dg.offset + ch], sx);
                add(&mut out[db.offset + ch], s);
            }
        }
    }
}

/// The (mean, invstd) group g normalises with: the running statistics of a BatchNorm in
/// evaluation, else the ones its statistics pass stored.
fn moments(mem: &CpuMemory, bn: &BatchNorm, g: usize, running: bool) -> (f32, f32) {
    if let (true, Statistics::Batch { running_mean, running_var, .. }) = (running, bn.statistics) {
        let mean = mem.f32(running_mean.buf)[running_mean.offset + g];
        let var = mem.f32(running_var.buf)[running_var.offset + g];
        (mean, 1.0 / (var + EPS).sqrt())
    } else {
        let s = mem.f32(bn.stats.buf);
        (s[bn.stats.offset + g], s[bn.stats.offset + bn.groups() + g])
    }
}

impl OpImpl for BatchNormOp {
    fn extents(&self) -> Vec<(View, usize)> {
        let bn = &self.bn;
        let mut e = vec![(bn.gamma, bn.c), (bn.beta, bn.c), (bn.stats, 4 * bn.groups())];
        if let Statistics::Batch { running_mean, running_var, count } = bn.statistics {
            e.extend([(running_mean, bn.c), (running_var, bn.c), (count, 1)]);
        }
        // A slice's views reach to the last sample's last channel of the slice.
        let reach = bn.at(bn.len() - 1) + 1;
        match self.pass {
            BnPass::Stats { x } => e.push((x, reach)),
            BnPass::Normalize { x, y, .. } => e.extend([(x, reach), (y, reach)]),
            BnPass::ReduceGrads { x, dy, dgamma, .. } => {
                e.extend([(x, reach), (dy, reach)]);
                e.extend(dgamma.into_iter().flat_map(|(g, b, _)| [(g, bn.c), (b, bn.c)]));
            }
            BnPass::InputGrad { x, dy, dx, .. } => e.extend([(x, reach), (dy, reach), (dx, reach)]),
        }
        e
    }

    fn run_cpu(&self, mem: &CpuMemory) {
        let bn = &self.bn;
        let (groups, count) = (bn.groups(), bn.count());
        let read = |v: View, i: usize| mem.f32(v.buf)[v.offset + i];
        match self.pass {
            BnPass::Stats { x } => {
                for g in 0..groups {
                    let xs: Vec<f64> = (0..count).map(|k| read(x, bn.element(g, k)) as f64).collect();
                    let mean = xs.iter().sum::<f64>() / count as f64;
                    let var = xs.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / count as f64;
                    self.store_statistics(mem, g, mean, var);
                }
                if let Statistics::Batch { count, .. } = bn.statistics {
                    mem.f32_mut(count.buf)[count.offset] += 1.0;
                }
            }
            BnPass::Normalize { x, y, running } => {
                for i in 0..bn.len() {
                    let ch = (i / bn.hw) % bn.c;
                    let (mean, invstd) = moments(mem, bn, bn.group(i), bn.uses_running(running));
                    let v = (read(x, bn.at(i)) - mean) * invstd * read(bn.gamma, ch) + read(bn.beta, ch);
                    mem.f32_mut(y.buf)[y.offset + bn.at(i)] = v;
                }
            }
            BnPass::ReduceGrads { x, dy, running, dgamma } => {
                let sums: Vec<(f64, f64)> = (0..groups)
                    .map(|g| {
                        let (mean, invstd) = moments(mem, bn, g, bn.uses_running(running));
                        let (mut s, mut sx) = (0.0f64, 0.0f64);
                        for k in 0..count {
                            let e = bn.element(g, k);
                            let d = read(dy, e) as f64;
                            s += d;
                            sx += d * ((read(x, e) - mean) * invstd) as f64;
                        }
                        (s, sx)
                    })
                    .collect();
                self.store_gradient_sums(mem, &sums, dgamma);
            }
            BnPass::InputGrad { x, dy, dx, running, accumulate } => {
                let running = bn.uses_running(running);
                for i in 0..bn.len() {
                    let (ch, g, e) = ((i / bn.hw) % bn.c, bn.group(i), bn.at(i));
                    let (mean, invstd) = moments(mem, bn, g, running);
                    let scale = read(bn.gamma, ch) * invstd;
                    let mut d = scale * read(dy, e);
                    if !running {
                        let st = |k: usize| read(bn.stats, k * groups + g);
                        let n = count as f32;
                        let xhat = (read(x, e) - mean) * invstd;
                        d = scale * (read(dy, e) - st(2) / n - xhat * st(3) / n);
                    }
                    let mut out = mem.f32_mut(dx.buf);
                    let o = &mut out[dx.offset + e];
                    *o = if accumulate { *o + d } else { d };
                }
            }
        }
    }

    /// The reference's arithmetic in the reference's order within each group, the groups in
    /// parallel: bit-identical to it.
    fn run_native(&self, mem: &CpuMemory) {
        let bn = &self.bn;
        let (groups, count, hw) = (bn.groups(), bn.count(), bn.hw);
        let reach = bn.at(bn.len() - 1) + 1;
        let channel_values = |v: View| mem.f32(v.buf)[v.offset..v.offset + bn.c].to_vec();
        let group_moments = |running: bool| -> Vec<(f32, f32)> {
            let running = bn.uses_running(running);
            (0..groups).map(|g| moments(mem, bn, g, running)).collect()
        };
        match self.pass {
            BnPass::Stats { x } => {
                let xs = Input::read(mem, x, reach, bn.stats.buf);
                let xs = &*xs;
                let stats: Vec<(f64, f64)> = (0..groups)
                    .into_par_iter()
                    .map(|g| {
                        let values = || bn.runs(g).flat_map(|r| xs[r..r + hw].iter().map(|&v| v as f64));
                        let mean = values().sum::<f64>() / count as f64;
                        (mean, values().map(|v| (v - mean).powi(2)).sum::<f64>() / count as f64)
                    })
                    .collect();
                for (g, (mean, var)) in stats.into_iter().enumerate() {
                    self.store_statistics(mem, g, mean, var);
                }
                if let Statistics::Batch { count, .. } = bn.statistics {
                    mem.f32_mut(count.buf)[count.offset] += 1.0;
                }
            }
            BnPass::Normalize { x, y, running } => {
                let (moments, gamma, beta) =
                    (group_moments(running), channel_values(bn.gamma), channel_values(bn.beta));
                let xs = Input::read(mem, x, reach, y.buf);
                let xs = &*xs;
                let mut out = mem.f32_mut(y.buf);
                let out = native::SharedOut(out[y.offset..y.offset + reach].as_mut_ptr());
                (0..groups).into_par_iter().for_each(|g| {
                    let ((mean, invstd), ch) = (moments[g], g % bn.c);
                    for r in bn.runs(g) {
                        for (j, &x) in xs[r..r + hw].iter().enumerate() {
                            // SAFETY: groups own disjoint elements, all inside y's reach.
                            unsafe { *out.at(r + j) = (x - mean) * invstd * gamma[ch] + beta[ch] };
                        }
                    }
                });
            }
            BnPass::ReduceGrads { x, dy, running, dgamma } => {
                let moments = group_moments(running);
                let (xs, dys) = (Input::read(mem, x, reach, bn.stats.buf), Input::read(mem, dy, reach, bn.stats.buf));
                let (xs, dys) = (&*xs, &*dys);
                let sums: Vec<(f64, f64)> = (0..groups)
                    .into_par_iter()
                    .map(|g| {
                        let (mean, invstd) = moments[g];
                        let (mut s, mut sx) = (0.0f64, 0.0f64);
                        for r in bn.runs(g) {
                            for j in r..r + hw {
                                let d = dys[j] as f64;
                                s += d;
                                sx += d * ((xs[j] - mean) * invstd) as f64;
                            }
                        }
                        (s, sx)
                    })
                    .collect();
                self.store_gradient_sums(mem, &sums, dgamma);
            }
            BnPass::InputGrad { x, dy, dx, running, accumulate } => {
                let uses_running = bn.uses_running(running);
                let (moments, gamma) = (group_moments(running), channel_values(bn.gamma));
                let stats = mem.f32(bn.stats.buf)[bn.stats.offset..bn.stats.offset + 4 * groups].to_vec();
                let (xs, dys) = (Input::read(mem, x, reach, dx.buf), Input::read(mem, dy, reach, dx.buf));
                let (xs, dys, stats) = (&*xs, &*dys, &stats);
                let mut out = mem.f32_mut(dx.buf);
                let out = native::SharedOut(out[dx.offset..dx.offset + reach].as_mut_ptr());
                (0..groups).into_par_iter().for_each(|g| {
                    let ((mean, invstd), ch) = (moments[g], g % bn.c);
                    let scale = gamma[ch] * invstd;
                    let n = count as f32;
                    for r in bn.runs(g) {
                        for (j, (&x, &dy)) in xs[r..r + hw].iter().zip(&dys[r..r + hw]).enumerate() {
                            let mut d = scale * dy;
                            if !uses_running {
                                let xhat = (x - mean) * invstd;
                                d = scale * (dy - stats[2 * groups + g] / n - xhat * stats[3 * groups + g] / n);
                            }
                            // SAFETY: groups own disjoint elements, all inside dx's reach.
                            unsafe {
                                let o = out.at(r + j);
                                *o = if accumulate { *o + d } else { d };
                            }
                        }
                    }
                });
            }
        }
    }

    fn compile_gpu(&self, mem: &GpuMemory) -> Result<Vec<Dispatch>> {
        let bn = &self.bn;
        let off = |v: View, what: &str| u32_of(v.offset, what);
        let mut p = Params {
            n: u32_of(bn.n, "batch")?,
            c: u32_of(bn.c, "channels")?,
            hw: u32_of(bn.hw, "pixels")?,
            stride: u32_of(bn.stride, "channels")?,
            eps: EPS,
            momentum: MOMENTUM,
            gamma_off: off(bn.gamma, "offset")?,
            beta_off: off(bn.beta, "offset")?,
            ..Params::default()
        };
        let mut shared = vec![bn.beta];
        match bn.statistics {
            Statistics::Batch { running_mean, running_var, count } => {
                (p.mean_off, p.var_off) = (off(running_mean, "offset")?, off(running_var, "offset")?);
                p.count_off = off(count, "offset")?;
                shared.extend([running_mean, running_var, count]);
            }
            Statistics::Instance => p.flags |= 16,
        }
        if bn.stats.offset != 0 {
            return Err(crate::Error::invalid("batch-norm statistics must start at offset 0"));
        }
        if shared.iter().any(|v| v.buf != bn.gamma.buf) {
            return Err(crate::Error::invalid("batch-norm parameters must share the parameter buffer"));
        }
        let running = |r: bool| bn.uses_running(r) as u32;
        let dummy = mem.dummy();
        let (kernel, grid, x, dy, out, grads) = match self.pass {
            BnPass::Stats { x } => {
                p.x_off = off(x, "offset")?;
                // A workgroup per group: channels across, samples down for instance statistics.
                let samples = if bn.instance() { p.n } else { 1 };
                (&STATS, [p.c, samples, 1], x, None, None, None)
            }
            BnPass::Normalize { x, y, running: r } => {
                p.flags |= running(r);
                (p.x_off, p.out_off) = (off(x, "offset")?, off(y, "offset")?);
                (&APPLY, linear_groups(bn.len())?, x, None, Some(y), None)
            }
            BnPass::ReduceGrads { x, dy, running: r, dgamma } => {
                p.flags |= running(r);
                (p.x_off, p.dy_off) = (off(x, "offset")?, off(dy, "offset")?);
                if let Some((g, b, acc)) = dgamma {
                    p.flags |= 8 | (acc as u32) << 2;
                    (p.dgamma_off, p.dbeta_off) = (off(g, "offset")?, off(b, "offset")?);
                    if g.buf != b.buf {
                        return Err(crate::Error::invalid("dgamma and dbeta must share the gradient buffer"));
                    }
                }
                (&BACKWARD_REDUCE, [p.c, 1, 1], x, Some(dy), None, dgamma.map(|d| d.0))
            }
            BnPass::InputGrad { x, dy, dx, running: r, accumulate } => {
                p.flags |= running(r) | (accumulate as u32) << 1;
                (p.x_off, p.dy_off, p.out_off) = (off(x, "offset")?, off(dy, "offset")?, off(dx, "offset")?);
                (&BACKWARD_INPUT, linear_groups(bn.len())?, x, Some(dy), Some(dx), None)
            }
        };
        let uniform = mem.gpu.uniform(&p, "batchnorm params");
        let buf = |v: Option<View>| v.map_or(dummy, |v| mem.buffer(v.buf));
        let buffers = [
            &uniform,
            mem.buffer(x.buf),
            dy.map_or(mem.dummy_input(), |v| mem.buffer(v.buf)),
            mem.buffer(bn.gamma.buf),
            mem.buffer(bn.stats.buf),
            buf(out),
            buf(grads),
        ];
        Ok(vec![mem.gpu.dispatch(kernel, &[], &buffers, grid)?])
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::ops::{Backend, DType};

    /// Three training steps on the same batch: PyTorch's running statistics by hand. Channel 0
    /// holds 1, 2, 3, 6 (mean 3, unbiased variance 14/3), channel 1 holds 0, 0, 0, 4 (mean 1,
    /// unbiased variance 4): after three steps running = 0.9^3 init + (1 - 0.9^3) batch.
    #[test]
    fn running_statistics_follow_pytorch() {
        let mut b = Backend::cpu();
        // x [n 2, c 2, hw 2].
        let x = b.alloc(8, DType::F32, "x").unwrap();
        b.write_f32(x, 0, &[1.0, 2.0, 0.0, 0.0, 3.0, 6.0, 0.0, 4.0]).unwrap();
        let params = b.alloc(9, DType::F32, "params").unwrap();
        b.write_f32(params, 0, &[1.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 1.0, 0.0]).unwrap();
        let stats = b.alloc(8, DType::F32, "stats").unwrap();
        let at = |o| View::at(params, o);
        let bn = BatchNorm {
            n: 2,
            c: 2,
            hw: 2,
            stride: 2,
            gamma: at(0),
            beta: at(2),
            statistics: Statistics::Batch { running_mean: at(4), running_var: at(6), count: at(8) },
            stats: View::whole(stats),
        };
        for _ in 0..3 {
            b.execute(&[BatchNormOp::op(bn, BnPass::Stats { x: View::whole(x) })]).unwrap();
        }
        let p = b.read_f32(params).unwrap();
        let kept: f32 = 0.9f32.powi(3);
        let want = [(1.0 - kept) * 3.0, 1.0 - kept, kept + (1.0 - kept) * 14.0 / 3.0, kept + (1.0 - kept) * 4.0];
        for (got, want) in p[4..8].iter().zip(want) {
            assert!((got - want).abs() < 1e-5, "running statistics {:?}, want {want:?}", &p[4..8]);
        }
        assert_eq!(p[8], 3.0, "num_batches_tracked");
        // The batch statistics: biased variance 3.5 and 3.
        let s = b.read_f32(stats).unwrap();
        assert!((s[0] - 3.0).abs() < 1e-6 && (s[2] - 1.0 / (3.5f32 + EPS).sqrt()).abs() < 1e-6, "{s:?}");
        assert!((s[3] - 1.0 / (3.0f32 + EPS).sqrt()).abs() < 1e-6, "{s:?}");
    }
}
