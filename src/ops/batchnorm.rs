//! BatchNorm2d (PyTorch semantics; kernels in `shaders/batchnorm.wgsl`): batch statistics and
//! the running-statistics update, normalisation, and the backward pass through the batch
//! statistics. Parameters sit in the flat parameter buffer (views at offsets), the batch
//! statistics and the backward pass's sums in a per-layer `stats` buffer of 4c values.

use super::{CpuMemory, GpuMemory, Op, OpImpl, View, linear_groups, shaders, u32_of};
use crate::error::Result;
use crate::gpu::{Access, Dispatch, Kernel};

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
            sources: &[shaders::INDEX, shaders::CHANNELS, shaders::BATCHNORM],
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

/// A BatchNorm2d over `[n, c, hw]` and where its parameters are.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct BatchNorm {
    pub n: usize,
    pub c: usize,
    pub hw: usize,
    pub gamma: View,
    pub beta: View,
    pub running_mean: View,
    pub running_var: View,
    pub count: View,
    /// 4c values: batch mean, inverse standard deviation, and the backward pass's two sums.
    pub stats: View,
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
}

impl BatchNorm {
    fn len(&self) -> usize {
        self.n * self.c * self.hw
    }
    fn element(&self, ch: usize, k: usize) -> usize {
        (k / self.hw) * self.c * self.hw + ch * self.hw + k % self.hw
    }
}

/// The (mean, invstd) channel ch normalises with.
fn moments(mem: &CpuMemory, bn: &BatchNorm, ch: usize, running: bool) -> (f32, f32) {
    if running {
        let p = mem.f32(bn.running_mean.buf);
        let mean = p[bn.running_mean.offset + ch];
        let var = mem.f32(bn.running_var.buf)[bn.running_var.offset + ch];
        drop(p);
        (mean, 1.0 / (var + EPS).sqrt())
    } else {
        let s = mem.f32(bn.stats.buf);
        (s[bn.stats.offset + ch], s[bn.stats.offset + bn.c + ch])
    }
}

impl OpImpl for BatchNormOp {
    fn extents(&self) -> Vec<(View, usize)> {
        let bn = &self.bn;
        let mut e = vec![
            (bn.gamma, bn.c),
            (bn.beta, bn.c),
            (bn.running_mean, bn.c),
            (bn.running_var, bn.c),
            (bn.count, 1),
            (bn.stats, 4 * bn.c),
        ];
        match self.pass {
            BnPass::Stats { x } => e.push((x, bn.len())),
            BnPass::Normalize { x, y, .. } => e.extend([(x, bn.len()), (y, bn.len())]),
            BnPass::ReduceGrads { x, dy, dgamma, .. } => {
                e.extend([(x, bn.len()), (dy, bn.len())]);
                e.extend(dgamma.into_iter().flat_map(|(g, b, _)| [(g, bn.c), (b, bn.c)]));
            }
            BnPass::InputGrad { x, dy, dx, .. } => e.extend([(x, bn.len()), (dy, bn.len()), (dx, bn.len())]),
        }
        e
    }

    fn run_cpu(&self, mem: &CpuMemory) {
        let bn = &self.bn;
        let count = bn.n * bn.hw;
        let read = |v: View, i: usize| mem.f32(v.buf)[v.offset + i];
        match self.pass {
            BnPass::Stats { x } => {
                for ch in 0..bn.c {
                    let xs: Vec<f64> = (0..count).map(|k| read(x, bn.element(ch, k)) as f64).collect();
                    let mean = xs.iter().sum::<f64>() / count as f64;
                    let var = xs.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / count as f64;
                    let unbiased = var * count as f64 / (count.max(2) - 1) as f64;
                    {
                        let mut s = mem.f32_mut(bn.stats.buf);
                        s[bn.stats.offset + ch] = mean as f32;
                        s[bn.stats.offset + bn.c + ch] = 1.0 / (var as f32 + EPS).sqrt();
                    }
                    let m = MOMENTUM as f64;
                    let mut p = mem.f32_mut(bn.running_mean.buf);
                    let rm = &mut p[bn.running_mean.offset + ch];
                    *rm = ((1.0 - m) * *rm as f64 + m * mean) as f32;
                    drop(p);
                    let mut p = mem.f32_mut(bn.running_var.buf);
                    let rv = &mut p[bn.running_var.offset + ch];
                    *rv = ((1.0 - m) * *rv as f64 + m * unbiased) as f32;
                }
                mem.f32_mut(bn.count.buf)[bn.count.offset] += 1.0;
            }
            BnPass::Normalize { x, y, running } => {
                for i in 0..bn.len() {
                    let ch = (i / bn.hw) % bn.c;
                    let (mean, invstd) = moments(mem, bn, ch, running);
                    let v = (read(x, i) - mean) * invstd * read(bn.gamma, ch) + read(bn.beta, ch);
                    mem.f32_mut(y.buf)[y.offset + i] = v;
                }
            }
            BnPass::ReduceGrads { x, dy, running, dgamma } => {
                for ch in 0..bn.c {
                    let (mean, invstd) = moments(mem, bn, ch, running);
                    let (mut s, mut sx) = (0.0f64, 0.0f64);
                    for k in 0..count {
                        let e = bn.element(ch, k);
                        let g = read(dy, e) as f64;
                        s += g;
                        sx += g * ((read(x, e) - mean) * invstd) as f64;
                    }
                    {
                        let mut st = mem.f32_mut(bn.stats.buf);
                        st[bn.stats.offset + 2 * bn.c + ch] = s as f32;
                        st[bn.stats.offset + 3 * bn.c + ch] = sx as f32;
                    }
                    if let Some((dg, db, acc)) = dgamma {
                        let mut out = mem.f32_mut(dg.buf);
                        let add = |o: &mut f32, v: f64| *o = if acc { *o + v as f32 } else { v as f32 };
                        add(&mut out[dg.offset + ch], sx);
                        add(&mut out[db.offset + ch], s);
                    }
                }
            }
            BnPass::InputGrad { x, dy, dx, running, accumulate } => {
                for i in 0..bn.len() {
                    let ch = (i / bn.hw) % bn.c;
                    let (mean, invstd) = moments(mem, bn, ch, running);
                    let scale = read(bn.gamma, ch) * invstd;
                    let mut g = scale * read(dy, i);
                    if !running {
                        let st = |k: usize| read(bn.stats, k * bn.c + ch);
                        let n = count as f32;
                        let xhat = (read(x, i) - mean) * invstd;
                        g = scale * (read(dy, i) - st(2) / n - xhat * st(3) / n);
                    }
                    let mut out = mem.f32_mut(dx.buf);
                    let o = &mut out[dx.offset + i];
                    *o = if accumulate { *o + g } else { g };
                }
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
            eps: EPS,
            momentum: MOMENTUM,
            gamma_off: off(bn.gamma, "offset")?,
            beta_off: off(bn.beta, "offset")?,
            mean_off: off(bn.running_mean, "offset")?,
            var_off: off(bn.running_var, "offset")?,
            count_off: off(bn.count, "offset")?,
            ..Params::default()
        };
        if bn.stats.offset != 0 {
            return Err(crate::Error::invalid("batch-norm statistics must start at offset 0"));
        }
        let dummy = mem.dummy();
        let (kernel, groups, x, dy, out, grads) = match self.pass {
            BnPass::Stats { x } => {
                p.x_off = off(x, "offset")?;
                (&STATS, [p.c, 1, 1], x, None, None, None)
            }
            BnPass::Normalize { x, y, running } => {
                p.flags = running as u32;
                (p.x_off, p.out_off) = (off(x, "offset")?, off(y, "offset")?);
                (&APPLY, linear_groups(bn.len())?, x, None, Some(y), None)
            }
            BnPass::ReduceGrads { x, dy, running, dgamma } => {
                p.flags = running as u32;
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
            BnPass::InputGrad { x, dy, dx, running, accumulate } => {
                p.flags = running as u32 | (accumulate as u32) << 1;
                (p.x_off, p.dy_off, p.out_off) = (off(x, "offset")?, off(dy, "offset")?, off(dx, "offset")?);
                (&BACKWARD_INPUT, linear_groups(bn.len())?, x, Some(dy), Some(dx), None)
            }
        };
        for v in [bn.beta, bn.running_mean, bn.running_var, bn.count] {
            if v.buf != bn.gamma.buf {
                return Err(crate::Error::invalid("batch-norm parameters must share the parameter buffer"));
            }
        }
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
        Ok(vec![mem.gpu.dispatch(kernel, &[], &buffers, groups)?])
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
            gamma: at(0),
            beta: at(2),
            running_mean: at(4),
            running_var: at(6),
            count: at(8),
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
