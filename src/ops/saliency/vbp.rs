//! VisualBackProp's three steps (kernels in `shaders/saliency/vbp.wgsl`): average a layer's
//! feature maps over channels, spread a deeper averaged map over a shallower one and multiply,
//! scale each image's final map to [0, 1].

use crate::error::Result;
use crate::gpu::{Access, Dispatch, Kernel, linear_grid};
use crate::ops::{CpuMemory, GpuMemory, Op, OpImpl, View, linear_groups, shaders, u32_of};

const BINDINGS: &[Access] =
    &[Access::Uniform(size_of::<Params>() as u64), Access::Read, Access::Read, Access::ReadWrite];
const CHANNEL_MEAN_FIELDS: Kernel = Kernel {
    name: "vbp",
    sources: &[shaders::INDEX, shaders::wgsl!("saliency/vbp.wgsl")],
    entry: "channel_mean",
    bindings: BINDINGS,
};
pub static CHANNEL_MEAN: Kernel = CHANNEL_MEAN_FIELDS;
pub static SPREAD: Kernel = Kernel { entry: "spread", ..CHANNEL_MEAN_FIELDS };
pub static NORMALIZE: Kernel = Kernel { entry: "normalize", ..CHANNEL_MEAN_FIELDS };
pub static KERNELS: [&Kernel; 3] = [&CHANNEL_MEAN, &SPREAD, &NORMALIZE];

/// `out[n, y, x] = mean over c of max(x[n, c, y, x], 0)`.
#[derive(Clone, Debug)]
pub struct ChannelMean {
    pub x: View,
    pub out: View,
    pub batch: usize,
    pub channels: usize,
    /// Height times width.
    pub plane: usize,
}

/// How the layers between two feature maps shrink the shallower one into the deeper one, per
/// axis (rows, columns): VisualBackProp undoes it with a transposed convolution of all-1
/// weights.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Window {
    pub kernel: [usize; 2],
    pub stride: [usize; 2],
    pub padding: [usize; 2],
}

/// `out[n, y, x] = shallow[n, y, x] * sum of deep[n, i, j]` over the deeper positions whose
/// window (`i * stride - padding`, `kernel` long, per axis) covers (y, x); without `shallow`,
/// the sum alone (the last step, onto the input frame).
#[derive(Clone, Debug)]
pub struct Spread {
    pub deep: View,
    pub deep_size: [usize; 2],
    pub shallow: Option<View>,
    pub out: View,
    pub out_size: [usize; 2],
    pub window: Window,
    pub batch: usize,
}

/// Each of `batch` maps of `plane` values in `map` scaled to [0, 1] in place: (v - min) /
/// (max - min), all 0 where max = min.
#[derive(Clone, Debug)]
pub struct Normalize {
    pub map: View,
    pub batch: usize,
    pub plane: usize,
}

impl ChannelMean {
    pub fn op(self) -> Op {
        Op::ChannelMean(self)
    }
}

impl Spread {
    pub fn op(self) -> Op {
        Op::Spread(self)
    }

    /// The deeper positions whose window holds position `at` of the shallower map, on one axis.
    fn covering(at: usize, axis: usize, window: &Window, deep_len: usize) -> std::ops::Range<usize> {
        let (k, s, p) = (window.kernel[axis], window.stride[axis], window.padding[axis]);
        let shifted = at + p;
        let first = (shifted + s).saturating_sub(k) / s;
        let last = (shifted / s).min(deep_len.saturating_sub(1));
        first..(last + 1).max(first)
    }
}

impl Normalize {
    pub fn op(self) -> Op {
        Op::Normalize(self)
    }
}

#[repr(C)]
#[derive(Clone, Copy, Default, bytemuck::Pod, bytemuck::Zeroable)]
struct Params {
    batch: u32,
    channels: u32,
    in_h: u32,
    in_w: u32,
    out_h: u32,
    out_w: u32,
    kernel_h: u32,
    kernel_w: u32,
    stride_h: u32,
    stride_w: u32,
    pad_h: u32,
    pad_w: u32,
    in_off: u32,
    out_off: u32,
    shallow_off: u32,
    has_shallow: u32,
}

const WG: [(&str, f64); 1] = [("WG", crate::ops::LINEAR_WG as f64)];

impl OpImpl for ChannelMean {
    fn extents(&self) -> Vec<(View, usize)> {
        vec![(self.x, self.batch * self.channels * self.plane), (self.out, self.batch * self.plane)]
    }

    fn run_cpu(&self, mem: &CpuMemory) {
        let x = mem.f32(self.x.buf)[self.x.offset..][..self.batch * self.channels * self.plane].to_vec();
        let mut out = mem.f32_mut(self.out.buf);
        for n in 0..self.batch {
            for at in 0..self.plane {
                let sum: f32 = (0..self.channels).map(|c| x[(n * self.channels + c) * self.plane + at].max(0.0)).sum();
                out[self.out.offset + n * self.plane + at] = sum / self.channels as f32;
            }
        }
    }

    fn compile_gpu(&self, mem: &GpuMemory) -> Result<Vec<Dispatch>> {
        let params = Params {
            batch: u32_of(self.batch, "batch")?,
            channels: u32_of(self.channels, "channels")?,
            in_h: 1,
            in_w: u32_of(self.plane, "plane")?,
            in_off: u32_of(self.x.offset, "offset")?,
            out_off: u32_of(self.out.offset, "offset")?,
            ..Params::default()
        };
        let uniform = mem.gpu.uniform(&params, "channel_mean");
        let buffers = [&uniform, mem.buffer(self.x.buf), mem.dummy_input(), mem.buffer(self.out.buf)];
        Ok(vec![mem.gpu.dispatch(&CHANNEL_MEAN, &WG, &buffers, linear_groups(self.batch * self.plane)?)?])
    }
}

impl OpImpl for Spread {
    fn extents(&self) -> Vec<(View, usize)> {
        let out = self.batch * self.out_size[0] * self.out_size[1];
        let mut e = vec![(self.deep, self.batch * self.deep_size[0] * self.deep_size[1]), (self.out, out)];
        e.extend(self.shallow.map(|s| (s, out)));
        e
    }

    fn run_cpu(&self, mem: &CpuMemory) {
        let ([dh, dw], [oh, ow]) = (self.deep_size, self.out_size);
        let deep = mem.f32(self.deep.buf)[self.deep.offset..][..self.batch * dh * dw].to_vec();
        let shallow = self.shallow.map(|s| mem.f32(s.buf)[s.offset..][..self.batch * oh * ow].to_vec());
        let mut out = mem.f32_mut(self.out.buf);
        for n in 0..self.batch {
            for y in 0..oh {
                for x in 0..ow {
                    let rows = Spread::covering(y, 0, &self.window, dh);
                    let sum: f32 = rows
                        .flat_map(|r| Spread::covering(x, 1, &self.window, dw).map(move |c| (r, c)))
                        .map(|(r, c)| deep[(n * dh + r) * dw + c])
                        .sum();
                    let i = (n * oh + y) * ow + x;
                    out[self.out.offset + i] = shallow.as_ref().map_or(sum, |s| sum * s[i]);
                }
            }
        }
    }

    fn compile_gpu(&self, mem: &GpuMemory) -> Result<Vec<Dispatch>> {
        let w = &self.window;
        let params = Params {
            batch: u32_of(self.batch, "batch")?,
            channels: 1,
            in_h: u32_of(self.deep_size[0], "height")?,
            in_w: u32_of(self.deep_size[1], "width")?,
            out_h: u32_of(self.out_size[0], "height")?,
            out_w: u32_of(self.out_size[1], "width")?,
            kernel_h: u32_of(w.kernel[0], "kernel")?,
            kernel_w: u32_of(w.kernel[1], "kernel")?,
            stride_h: u32_of(w.stride[0], "stride")?,
            stride_w: u32_of(w.stride[1], "stride")?,
            pad_h: u32_of(w.padding[0], "padding")?,
            pad_w: u32_of(w.padding[1], "padding")?,
            in_off: u32_of(self.deep.offset, "offset")?,
            out_off: u32_of(self.out.offset, "offset")?,
            shallow_off: u32_of(self.shallow.map_or(0, |s| s.offset), "offset")?,
            has_shallow: self.shallow.is_some() as u32,
        };
        let uniform = mem.gpu.uniform(&params, "spread");
        let shallow = self.shallow.map_or(mem.dummy_input(), |s| mem.buffer(s.buf));
        let buffers = [&uniform, mem.buffer(self.deep.buf), shallow, mem.buffer(self.out.buf)];
        let groups = linear_groups(self.batch * self.out_size[0] * self.out_size[1])?;
        Ok(vec![mem.gpu.dispatch(&SPREAD, &WG, &buffers, groups)?])
    }
}

impl OpImpl for Normalize {
    fn extents(&self) -> Vec<(View, usize)> {
        vec![(self.map, self.batch * self.plane)]
    }

    fn run_cpu(&self, mem: &CpuMemory) {
        let mut out = mem.f32_mut(self.map.buf);
        for n in 0..self.batch {
            let map = &mut out[self.map.offset + n * self.plane..][..self.plane];
            let low = map.iter().copied().fold(f32::INFINITY, f32::min);
            let high = map.iter().copied().fold(f32::NEG_INFINITY, f32::max);
            let range = high - low;
            map.iter_mut().for_each(|v| *v = if range > 0.0 { (*v - low) / range } else { 0.0 });
        }
    }

    fn compile_gpu(&self, mem: &GpuMemory) -> Result<Vec<Dispatch>> {
        let params = Params {
            batch: u32_of(self.batch, "batch")?,
            out_h: 1,
            out_w: u32_of(self.plane, "plane")?,
            out_off: u32_of(self.map.offset, "offset")?,
            ..Params::default()
        };
        let uniform = mem.gpu.uniform(&params, "normalize");
        let buffers = [&uniform, mem.dummy_input(), mem.dummy_input(), mem.buffer(self.map.buf)];
        Ok(vec![mem.gpu.dispatch(&NORMALIZE, &[], &buffers, linear_grid(self.batch as u64)?)?])
    }
}
