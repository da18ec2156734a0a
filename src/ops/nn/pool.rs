//! Pooling over `[planes, h, w]` (planes = n * c; kernels in `shaders/pool.wgsl`): MaxPool2d
//! (square window, stride, padding; PyTorch's -inf padding and first-maximum ties) keeping the
//! argmax of every output for the backward pass, and global average pooling.

use crate::error::Result;
use crate::gpu::{Access, Dispatch, Kernel};
use crate::ops::native::Input;
use crate::ops::{CpuMemory, GpuMemory, Op, OpImpl, View, linear_groups, shaders, u32_of};

const BINDINGS: &[Access] =
    &[Access::Uniform(size_of::<Params>() as u64), Access::Read, Access::ReadWrite, Access::ReadWrite];

macro_rules! pool_kernel {
    ($name:ident, $entry:literal) => {
        pub static $name: Kernel = Kernel {
            name: "pool",
            sources: &[shaders::INDEX, shaders::wgsl!("nn/pool.wgsl")],
            entry: $entry,
            bindings: BINDINGS,
        };
    };
}
pool_kernel!(MAX_FORWARD, "maxpool_forward");
pool_kernel!(MAX_BACKWARD, "maxpool_backward");
pool_kernel!(AVG_FORWARD, "avgpool_forward");
pool_kernel!(AVG_BACKWARD, "avgpool_backward");
pub static KERNELS: [&Kernel; 4] = [&MAX_FORWARD, &MAX_BACKWARD, &AVG_FORWARD, &AVG_BACKWARD];

/// A pooling window over `planes` planes of `h` x `w`; global average pooling has `k` = 0.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct PoolGeom {
    pub planes: usize,
    pub h: usize,
    pub w: usize,
    pub k: usize,
    pub stride: usize,
    pub pad: usize,
}

impl PoolGeom {
    pub fn max(planes: usize, h: usize, w: usize, k: usize, stride: usize, pad: usize) -> PoolGeom {
        PoolGeom { planes, h, w, k, stride, pad }
    }
    pub fn global(planes: usize, h: usize, w: usize) -> PoolGeom {
        PoolGeom { planes, h, w, k: 0, stride: 1, pad: 0 }
    }
    /// Output rows and columns (1 x 1 for the global average).
    pub fn out(&self) -> (usize, usize) {
        if self.k == 0 {
            return (1, 1);
        }
        let o = |n: usize| (n + 2 * self.pad - self.k) / self.stride + 1;
        (o(self.h), o(self.w))
    }
    fn out_len(&self) -> usize {
        let (oh, ow) = self.out();
        self.planes * oh * ow
    }
    fn in_len(&self) -> usize {
        self.planes * self.h * self.w
    }
}

#[derive(Clone, Copy, Debug)]
pub enum PoolPass {
    /// Max pooling: y and the argmax (u32 per output, an index within the plane).
    MaxForward {
        x: View,
        y: View,
        argmax: View,
    },
    /// dx (written or added) from dy through the saved argmax.
    MaxBackward {
        dy: View,
        argmax: View,
        dx: View,
        accumulate: bool,
    },
    AvgForward {
        x: View,
        y: View,
    },
    AvgBackward {
        dy: View,
        dx: View,
        accumulate: bool,
    },
}

#[derive(Clone, Debug)]
pub struct PoolOp {
    pub geom: PoolGeom,
    pub pass: PoolPass,
}

impl PoolOp {
    pub fn op(geom: PoolGeom, pass: PoolPass) -> Op {
        Op::Pool(PoolOp { geom, pass })
    }
}

#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct Params {
    planes: u32,
    h: u32,
    w: u32,
    oh: u32,
    ow: u32,
    k: u32,
    stride: u32,
    pad: u32,
    x_off: u32,
    out_off: u32,
    accumulate: u32,
    _pad: u32,
}

impl PoolGeom {
    /// The largest tap of output (oy, ox)'s window in one plane and its index there (the first
    /// of equal maxima; padding never wins), or (f32::MIN, 0) for a window wholly outside.
    fn window_max(&self, plane: &[f32], oy: usize, ox: usize) -> (f32, usize) {
        let mut best: Option<(f32, usize)> = None;
        for ky in 0..self.k {
            for kx in 0..self.k {
                let (yy, xx) = (
                    (oy * self.stride + ky) as isize - self.pad as isize,
                    (ox * self.stride + kx) as isize - self.pad as isize,
                );
                if yy < 0 || xx < 0 || yy >= self.h as isize || xx >= self.w as isize {
                    continue;
                }
                let i = yy as usize * self.w + xx as usize;
                if best.is_none_or(|(b, _)| plane[i] > b) {
                    best = Some((plane[i], i));
                }
            }
        }
        best.unwrap_or((f32::MIN, 0))
    }
}

/// `out = v` or (`accumulate`) `out += v`.
fn store(out: &mut f32, v: f32, accumulate: bool) {
    *out = if accumulate { *out + v } else { v };
}

impl PoolOp {
    /// Plane by plane: one after another on the reference, in parallel on the native backend
    /// (each plane's arithmetic in the same order, so the two agree exactly).
    fn run_planes(&self, mem: &CpuMemory, parallel: bool) {
        use rayon::prelude::*;
        let g = self.geom;
        let (oh, ow) = g.out();
        let (hw, ohw) = ((g.h * g.w).max(1), (oh * ow).max(1));
        // `f` of each plane's index and its part of the output, serially or in parallel.
        fn planes<O: Send>(parallel: bool, outs: Vec<O>, f: impl Fn(usize, O) + Sync + Send) {
            if parallel {
                outs.into_par_iter().enumerate().for_each(|(p, o)| f(p, o))
            } else {
                outs.into_iter().enumerate().for_each(|(p, o)| f(p, o))
            }
        }
        match self.pass {
            PoolPass::MaxForward { x, y, argmax } => {
                let xs = Input::read(mem, x, g.in_len(), y.buf);
                let xs = &*xs;
                let (mut ys, mut am) = (mem.f32_mut(y.buf), mem.u32_mut(argmax.buf));
                let (ys, am) = (&mut ys[y.offset..][..g.out_len()], &mut am[argmax.offset..][..g.out_len()]);
                planes(parallel, ys.chunks_mut(ohw).zip(am.chunks_mut(ohw)).collect(), |plane, (yp, ap)| {
                    let xp = &xs[plane * hw..][..hw];
                    for (o, (yv, av)) in yp.iter_mut().zip(ap.iter_mut()).enumerate() {
                        let (v, i) = g.window_max(xp, o / ow, o % ow);
                        (*yv, *av) = (v, i as u32);
                    }
                });
            }
            PoolPass::MaxBackward { dy, argmax, dx, accumulate } => {
                let dys = Input::read(mem, dy, g.out_len(), dx.buf);
                let am = mem.u32(argmax.buf);
                let (dys, am) = (&*dys, &am[argmax.offset..][..g.out_len()]);
                let mut out = mem.f32_mut(dx.buf);
                planes(parallel, out[dx.offset..][..g.in_len()].chunks_mut(hw).collect(), |plane, dxp| {
                    let mut grad = vec![0.0f32; hw];
                    for o in plane * ohw..(plane + 1) * ohw {
                        grad[am[o] as usize] += dys[o];
                    }
                    dxp.iter_mut().zip(grad).for_each(|(d, v)| store(d, v, accumulate));
                });
            }
            PoolPass::AvgForward { x, y } => {
                let xs = Input::read(mem, x, g.in_len(), y.buf);
                let xs = &*xs;
                let mut out = mem.f32_mut(y.buf);
                planes(parallel, out[y.offset..][..g.planes].iter_mut().collect(), |plane, yv: &mut f32| {
                    *yv = xs[plane * hw..][..hw].iter().sum::<f32>() / hw as f32;
                });
            }
            PoolPass::AvgBackward { dy, dx, accumulate } => {
                let dys = Input::read(mem, dy, g.planes, dx.buf);
                let dys = &*dys;
                let mut out = mem.f32_mut(dx.buf);
                planes(parallel, out[dx.offset..][..g.in_len()].chunks_mut(hw).collect(), |plane, dxp| {
                    dxp.iter_mut().for_each(|d| store(d, dys[plane] / hw as f32, accumulate));
                });
            }
        }
    }
}

impl OpImpl for PoolOp {
    fn extents(&self) -> Vec<(View, usize)> {
        let (i, o) = (self.geom.in_len(), self.geom.out_len());
        match self.pass {
            PoolPass::MaxForward { x, y, argmax } => vec![(x, i), (y, o), (argmax, o)],
            PoolPass::MaxBackward { dy, argmax, dx, .. } => vec![(dy, o), (argmax, o), (dx, i)],
            PoolPass::AvgForward { x, y } => vec![(x, i), (y, o)],
            PoolPass::AvgBackward { dy, dx, .. } => vec![(dy, o), (dx, i)],
        }
    }

    fn run_cpu(&self, mem: &CpuMemory) {
        self.run_planes(mem, false)
    }

    fn run_native(&self, mem: &CpuMemory) {
        self.run_planes(mem, true)
    }

    fn compile_gpu(&self, mem: &GpuMemory) -> Result<Vec<Dispatch>> {
        let g = self.geom;
        let (oh, ow) = g.out();
        let (kernel, x, argmax, out, accumulate, n) = match self.pass {
            PoolPass::MaxForward { x, y, argmax } => (&MAX_FORWARD, x, Some(argmax), y, false, g.out_len()),
            PoolPass::MaxBackward { dy, argmax, dx, accumulate } => {
                (&MAX_BACKWARD, dy, Some(argmax), dx, accumulate, g.in_len())
            }
            PoolPass::AvgForward { x, y } => (&AVG_FORWARD, x, None, y, false, g.planes),
            PoolPass::AvgBackward { dy, dx, accumulate } => (&AVG_BACKWARD, dy, None, dx, accumulate, g.in_len()),
        };
        if argmax.is_some_and(|a| a.offset != 0) {
            return Err(crate::Error::invalid("max-pool indices must start at offset 0"));
        }
        let p = Params {
            planes: u32_of(g.planes, "planes")?,
            h: u32_of(g.h, "height")?,
            w: u32_of(g.w, "width")?,
            oh: u32_of(oh, "height")?,
            ow: u32_of(ow, "width")?,
            k: u32_of(g.k, "window")?,
            stride: u32_of(g.stride, "stride")?,
            pad: u32_of(g.pad, "padding")?,
            x_off: u32_of(x.offset, "offset")?,
            out_off: u32_of(out.offset, "offset")?,
            accumulate: accumulate as u32,
            _pad: 0,
        };
        let uniform = mem.gpu.uniform(&p, "pool params");
        let buffers =
            [&uniform, mem.buffer(x.buf), argmax.map_or(mem.dummy(), |a| mem.buffer(a.buf)), mem.buffer(out.buf)];
        Ok(vec![mem.gpu.dispatch(kernel, &[], &buffers, linear_groups(n)?)?])
    }
}
