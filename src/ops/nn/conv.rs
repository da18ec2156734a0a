//! Conv2d and ConvTranspose2d: forward, input gradient, weight gradient (bias gradients are
//! [`SumAxis`] reductions over batch and pixels).
//!
//! One geometry, [`ConvGeom`], describes a convolution from x `[n, ci, h, w]` to y
//! `[n, co, oh, ow]` with weight `[co, ci, kh, kw]`. A transposed convolution is the same map run
//! backwards: its forward pass is the input gradient of the equivalent convolution, its input
//! gradient is that convolution's forward pass, and PyTorch's ConvTranspose2d weight layout
//! `[in, out, kh, kw]` is exactly that convolution's `[co, ci, kh, kw]`.

use super::activation::{Derivative, Kind};
use super::reduce::SumAxis;
use super::tiling::{self, Tiling, tiling_for};
use crate::error::{Error, Result};
use crate::gpu::{Access, Dispatch, Kernel};
use crate::ops::native::{self, Input};
use crate::ops::{CpuMemory, GpuMemory, Op, OpImpl, View, shaders, u32_of};
use rayon::prelude::*;

const BINDINGS: &[Access] = &[
    Access::Uniform(size_of::<ConvParams>() as u64),
    Access::Read,
    Access::Read,
    Access::Read,
    Access::ReadWrite,
    Access::Read,
];

pub static FORWARD: Kernel = Kernel {
    name: "conv_forward",
    sources: &[shaders::GEMM, shaders::ACTIVATE, shaders::CONV, shaders::wgsl!("nn/conv_forward.wgsl")],
    entry: "conv_forward",
    bindings: BINDINGS,
};
pub static BACKWARD_INPUT: Kernel = Kernel {
    name: "conv_backward_input",
    sources: &[shaders::GEMM, shaders::ACTIVATE, shaders::CONV, shaders::wgsl!("nn/conv_backward_input.wgsl")],
    entry: "conv_backward_input",
    bindings: BINDINGS,
};
pub static BACKWARD_WEIGHT: Kernel = Kernel {
    name: "conv_backward_weight",
    sources: &[shaders::GEMM, shaders::ACTIVATE, shaders::CONV, shaders::wgsl!("nn/conv_backward_weight.wgsl")],
    entry: "conv_backward_weight",
    bindings: BINDINGS,
};
pub static KERNELS: [&Kernel; 3] = [&FORWARD, &BACKWARD_INPUT, &BACKWARD_WEIGHT];

/// Reduction terms per split of the weight gradient before it is split over more workgroups.
const WEIGHT_TERMS_PER_SPLIT: usize = 2048;
const MAX_WEIGHT_SPLITS: usize = 512;

/// The shape of a convolution from x `[n, ci, h, w]` to y `[n, co, oh, ow]`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ConvGeom {
    pub n: usize,
    pub ci: usize,
    pub h: usize,
    pub w: usize,
    pub co: usize,
    pub kh: usize,
    pub kw: usize,
    pub stride: usize,
    pub pad_top: isize,
    pub pad_left: isize,
    pub oh: usize,
    pub ow: usize,
}

impl ConvGeom {
    /// A Conv2d with per-side padding `[top, bottom, left, right]`.
    #[allow(clippy::too_many_arguments)]
    pub fn conv(
        n: usize,
        ci: usize,
        h: usize,
        w: usize,
        co: usize,
        kernel: [usize; 2],
        stride: usize,
        pad: [usize; 4],
    ) -> Result<ConvGeom> {
        let [kh, kw] = kernel;
        let [top, bottom, left, right] = pad;
        if stride == 0 || kh == 0 || kw == 0 || h + top + bottom < kh || w + left + right < kw {
            return Err(Error::invalid(format!(
                "conv of a {h}x{w} input with a {kh}x{kw} kernel, stride {stride}, padding {pad:?} has no output"
            )));
        }
        let oh = (h + top + bottom - kh) / stride + 1;
        let ow = (w + left + right - kw) / stride + 1;
        Ok(ConvGeom { n, ci, h, w, co, kh, kw, stride, pad_top: top as isize, pad_left: left as isize, oh, ow })
    }

    /// The convolution whose input gradient is a ConvTranspose2d from `[n, ci, h, w]` with
    /// `co` output channels, symmetric `padding` per axis and `output_padding`, as PyTorch
    /// defines them. The transposed layer's output is this geometry's x: `[n, co, h', w']`.
    #[allow(clippy::too_many_arguments)]
    pub fn transposed(
        n: usize,
        ci: usize,
        h: usize,
        w: usize,
        co: usize,
        kernel: [usize; 2],
        stride: usize,
        padding: [usize; 2],
        output_padding: [usize; 2],
    ) -> Result<ConvGeom> {
        let [kh, kw] = kernel;
        let out = |size: usize, k: usize, p: usize, op: usize| -> Option<usize> {
            ((size - 1) * stride + k + op).checked_sub(2 * p).filter(|&v| v > 0)
        };
        if stride == 0 || h == 0 || w == 0 || output_padding.iter().any(|&op| op >= stride.max(1)) {
            return Err(Error::invalid(format!(
                "transposed conv: stride {stride} and output padding {output_padding:?} (must be below the stride)"
            )));
        }
        let (Some(th), Some(tw)) =
            (out(h, kh, padding[0], output_padding[0]), out(w, kw, padding[1], output_padding[1]))
        else {
            return Err(Error::invalid(format!("transposed conv of {h}x{w} with padding {padding:?} has no output")));
        };
        Ok(ConvGeom {
            n,
            ci: co,
            h: th,
            w: tw,
            co: ci,
            kh,
            kw,
            stride,
            pad_top: padding[0] as isize,
            pad_left: padding[1] as isize,
            oh: h,
            ow: w,
        })
    }

    pub fn x_len(&self) -> usize {
        self.n * self.ci * self.h * self.w
    }
    pub fn y_len(&self) -> usize {
        self.n * self.co * self.oh * self.ow
    }
    pub fn weight_len(&self) -> usize {
        self.co * self.ci * self.kh * self.kw
    }
    /// Multiply-adds of the forward pass (the input and weight gradients cost the same).
    pub fn macs(&self) -> usize {
        self.y_len() * self.ci * self.kh * self.kw
    }

    /// Whether every tap of every output lands inside x (no padding in effect), so kernels
    /// may skip bounds tests.
    pub fn taps_inside(&self) -> bool {
        self.pad_top == 0
            && self.pad_left == 0
            && (self.oh - 1) * self.stride + self.kh <= self.h
            && (self.ow - 1) * self.stride + self.kw <= self.w
    }

    /// Input position of output `o` and tap `k` along one axis, if inside the input.
    fn source(&self, o: usize, k: usize, pad: isize, size: usize) -> Option<usize> {
        let v = (o * self.stride + k) as isize - pad;
        (v >= 0 && (v as usize) < size).then_some(v as usize)
    }

    /// Call `f(x_index, y_index, w_index)` for every multiply of the convolution (CPU reference).
    fn for_each_tap(&self, mut f: impl FnMut(usize, usize, usize)) {
        for b in 0..self.n {
            for o in 0..self.co {
                for oy in 0..self.oh {
                    for ox in 0..self.ow {
                        let y_index = ((b * self.co + o) * self.oh + oy) * self.ow + ox;
                        for i in 0..self.ci {
                            for ky in 0..self.kh {
                                let Some(iy) = self.source(oy, ky, self.pad_top, self.h) else {
                                    continue;
                                };
                                for kx in 0..self.kw {
                                    let Some(ix) = self.source(ox, kx, self.pad_left, self.w) else {
                                        continue;
                                    };
                                    let x_index = ((b * self.ci + i) * self.h + iy) * self.w + ix;
                                    let w_index = ((o * self.ci + i) * self.kh + ky) * self.kw + kx;
                                    f(x_index, y_index, w_index);
                                }
                            }
                        }
                    }
                }
            }
        }
    }

    fn params(&self) -> Result<ConvParams> {
        let i = |v: isize| i32::try_from(v).map_err(|_| Error::invalid("conv padding exceeds i32"));
        Ok(ConvParams {
            n: u32_of(self.n, "batch")?,
            ci: u32_of(self.ci, "channels")?,
            h: u32_of(self.h, "height")?,
            w: u32_of(self.w, "width")?,
            co: u32_of(self.co, "channels")?,
            kh: u32_of(self.kh, "kernel")?,
            kw: u32_of(self.kw, "kernel")?,
            stride: u32_of(self.stride, "stride")?,
            pad_top: i(self.pad_top)?,
            pad_left: i(self.pad_left)?,
            oh: u32_of(self.oh, "height")?,
            ow: u32_of(self.ow, "width")?,
            ..ConvParams::zeroed()
        })
    }
}

#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct ConvParams {
    n: u32,
    ci: u32,
    h: u32,
    w: u32,
    co: u32,
    kh: u32,
    kw: u32,
    stride: u32,
    pad_top: i32,
    pad_left: i32,
    oh: u32,
    ow: u32,
    in0_off: u32,
    in1_off: u32,
    bias_off: u32,
    out_off: u32,
    flags: u32,
    k_split: u32,
    act_shift: i32,
    _pad: u32,
}

impl ConvParams {
    fn zeroed() -> Self {
        bytemuck::Zeroable::zeroed()
    }
}

#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Pass {
    /// y (+)= conv(x, weight) (+ `bias[co]`)
    Forward { x: View, weight: View, bias: Option<View>, y: View },
    /// dx (+)= conv_input_grad(dy, weight) (+ `bias[ci]`: a transposed conv's forward)
    BackwardInput { dy: View, weight: View, bias: Option<View>, dx: View },
    /// dweight (+)= conv_weight_grad(x, dy)
    BackwardWeight { x: View, dy: View, dweight: View },
}

#[derive(Clone, Debug)]
pub struct ConvOp {
    pub geom: ConvGeom,
    pub pass: Pass,
    pub accumulate: bool,
    /// Applied to each output element as it is stored (a layer's fused epilogue).
    pub activation: Option<Kind>,
    /// `None`: as the device's [`crate::gpu::TilingMode`] says.
    pub tiling: Option<Tiling>,
    /// One of the pass's data inputs read through an activation's derivative (a fused
    /// activation's backward pass, where its layer's gradients read dy).
    pub derivative: Option<(ConvInput, Derivative)>,
}

/// A data input of a pass: its x (Forward, BackwardWeight) or its dy (BackwardInput,
/// BackwardWeight).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ConvInput {
    X,
    Dy,
}

impl ConvOp {
    pub fn op(geom: ConvGeom, pass: Pass, accumulate: bool) -> Op {
        Op::Conv(ConvOp { geom, pass, accumulate, activation: None, tiling: None, derivative: None })
    }

    /// `pass` (adding to its output with `accumulate`) with one of its inputs, if given, read
    /// through a derivative.
    pub fn through(geom: ConvGeom, pass: Pass, accumulate: bool, derivative: Option<(ConvInput, Derivative)>) -> Op {
        if let Some((input, _)) = derivative {
            let valid = matches!(
                (pass, input),
                (Pass::Forward { .. } | Pass::BackwardWeight { .. }, ConvInput::X)
                    | (Pass::BackwardInput { .. } | Pass::BackwardWeight { .. }, ConvInput::Dy)
            );
            assert!(valid, "{pass:?} has no {input:?} input");
        }
        Op::Conv(ConvOp { geom, pass, accumulate, activation: None, tiling: None, derivative })
    }

    /// `pass` with `activation` applied to its output: a convolution's forward pass or a
    /// transposed one's (`BackwardInput`), overwriting its output.
    pub fn activated(geom: ConvGeom, pass: Pass, activation: Option<Kind>) -> Op {
        assert!(!matches!(pass, Pass::BackwardWeight { .. }), "a weight gradient has no activation");
        Op::Conv(ConvOp { geom, pass, accumulate: false, activation, tiling: None, derivative: None })
    }
}

/// Groups of images whose weight gradients the native backend sums apart (at most this many
/// partial gradients at once, whatever the batch).
const WEIGHT_GROUPS: usize = 16;

/// A native pass's epilogue over one image `[channels, pixels]`: bias per channel, activation.
fn epilogue(values: &mut [f32], bias: Option<&[f32]>, pixels: usize, activation: Option<Kind>) {
    if let Some(bias) = bias {
        for (channel, row) in values.chunks_mut(pixels.max(1)).enumerate() {
            row.iter_mut().for_each(|v| *v += bias[channel]);
        }
    }
    if let Some(kind) = activation {
        values.iter_mut().for_each(|v| *v = kind.apply(*v));
    }
}

/// Add `bias[c]` to every pixel of channel c of an `[n, channels, pixels]` tensor.
fn add_channel_bias(values: &mut [f32], bias: &[f32], pixels: usize) {
    for (i, v) in values.iter_mut().enumerate() {
        *v += bias[(i / pixels) % bias.len()];
    }
}

impl OpImpl for ConvOp {
    fn extents(&self) -> Vec<(View, usize)> {
        let g = &self.geom;
        let mut e = self.extents_of_pass();
        if let Some((input, d)) = self.derivative {
            e.push((d.y, if input == ConvInput::X { g.x_len() } else { g.y_len() }));
        }
        e
    }

    fn run_cpu(&self, mem: &CpuMemory) {
        self.run_cpu_pass(mem)
    }

    fn run_native(&self, mem: &CpuMemory) {
        self.run_native_pass(mem)
    }

    fn compile_gpu(&self, mem: &GpuMemory) -> Result<Vec<Dispatch>> {
        self.compile_gpu_pass(mem)
    }
}

impl ConvOp {
    /// The derivative `input` is read through, if it is the one.
    fn derivative_of(&self, input: ConvInput) -> Option<Derivative> {
        self.derivative.filter(|(i, _)| *i == input).map(|(_, d)| d)
    }

    fn extents_of_pass(&self) -> Vec<(View, usize)> {
        let g = &self.geom;
        match self.pass {
            Pass::Forward { x, weight, bias, y } => {
                let mut e = vec![(x, g.x_len()), (weight, g.weight_len()), (y, g.y_len())];
                e.extend(bias.map(|b| (b, g.co)));
                e
            }
            Pass::BackwardInput { dy, weight, bias, dx } => {
                let mut e = vec![(dy, g.y_len()), (weight, g.weight_len()), (dx, g.x_len())];
                e.extend(bias.map(|b| (b, g.ci)));
                e
            }
            Pass::BackwardWeight { x, dy, dweight } => {
                vec![(x, g.x_len()), (dy, g.y_len()), (dweight, g.weight_len())]
            }
        }
    }

    fn run_cpu_pass(&self, mem: &CpuMemory) {
        let g = self.geom;
        let slice = |v: View, len: usize| mem.f32(v.buf)[v.offset..v.offset + len].to_vec();
        let through =
            |input: ConvInput, v: View, len: usize| Derivative::applied(self.derivative_of(input), mem, v, len);
        // Inputs are copied out first so an output may share a buffer with nothing borrowed.
        let (out_view, len, mut result) = match self.pass {
            Pass::Forward { x, weight, bias, y } => {
                let (x, w) = (through(ConvInput::X, x, g.x_len()), slice(weight, g.weight_len()));
                let mut r = vec![0.0f32; g.y_len()];
                g.for_each_tap(|xi, yi, wi| r[yi] += w[wi] * x[xi]);
                if let Some(bias) = bias {
                    add_channel_bias(&mut r, &slice(bias, g.co), g.oh * g.ow);
                }
                (y, g.y_len(), r)
            }
            Pass::BackwardInput { dy, weight, bias, dx } => {
                let (dy, w) = (through(ConvInput::Dy, dy, g.y_len()), slice(weight, g.weight_len()));
                let mut r = vec![0.0f32; g.x_len()];
                g.for_each_tap(|xi, yi, wi| r[xi] += w[wi] * dy[yi]);
                if let Some(bias) = bias {
                    add_channel_bias(&mut r, &slice(bias, g.ci), g.h * g.w);
                }
                (dx, g.x_len(), r)
            }
            Pass::BackwardWeight { x, dy, dweight } => {
                let (x, dy) = (through(ConvInput::X, x, g.x_len()), through(ConvInput::Dy, dy, g.y_len()));
                let mut r = vec![0.0f32; g.weight_len()];
                g.for_each_tap(|xi, yi, wi| r[wi] += x[xi] * dy[yi]);
                (dweight, g.weight_len(), r)
            }
        };
        let mut out = mem.f32_mut(out_view.buf);
        let out = &mut out[out_view.offset..out_view.offset + len];
        if self.accumulate {
            result.iter_mut().zip(out.iter()).for_each(|(r, o)| *r += o);
        }
        result.iter_mut().for_each(|r| *r = Kind::apply_opt(self.activation, *r));
        out.copy_from_slice(&result);
    }

    /// The native backend's pass: per image, im2col of a tile of output pixels and one GEMM
    /// (col2im after it for the input gradient); images run in parallel. The weight gradient
    /// sums fixed groups of images into partials, added in group order.
    fn run_native_pass(&self, mem: &CpuMemory) {
        let g = self.geom;
        let (image_x, image_y) = (g.ci * g.h * g.w, g.co * g.oh * g.ow);
        match self.pass {
            Pass::Forward { x, weight, bias, y } => {
                let sides = [(x, ConvInput::X, image_x), (y, ConvInput::Dy, image_y)];
                self.native_images(mem, sides, weight, bias.map(|b| (b, g.co, g.oh * g.ow)), ConvGeom::forward_image);
            }
            Pass::BackwardInput { dy, weight, bias, dx } => {
                let sides = [(dy, ConvInput::Dy, image_y), (dx, ConvInput::X, image_x)];
                let bias = bias.map(|b| (b, g.ci, g.h * g.w));
                self.native_images(mem, sides, weight, bias, ConvGeom::input_grad_image);
            }
            Pass::BackwardWeight { x, dy, dweight } => {
                let xs = Derivative::input(self.derivative_of(ConvInput::X), mem, x, g.x_len(), dweight.buf);
                let dys = Derivative::input(self.derivative_of(ConvInput::Dy), mem, dy, g.y_len(), dweight.buf);
                let (xs, dys) = (&*xs, &*dys);
                let group = g.n.div_ceil(WEIGHT_GROUPS).max(1);
                let partials: Vec<Vec<f32>> = (0..g.n.div_ceil(group))
                    .into_par_iter()
                    .map(|chunk| {
                        let mut partial = vec![0.0f32; g.weight_len()];
                        for b in chunk * group..((chunk + 1) * group).min(g.n) {
                            let (xb, dyb) = (&xs[b * image_x..][..image_x], &dys[b * image_y..][..image_y]);
                            g.weight_grad_image(xb, dyb, &mut partial, b > chunk * group);
                        }
                        partial
                    })
                    .collect();
                let mut out = mem.f32_mut(dweight.buf);
                let out = &mut out[dweight.offset..dweight.offset + g.weight_len()];
                native::for_chunks(out, |start, chunk| {
                    for (i, o) in chunk.iter_mut().enumerate() {
                        let sum = partials.iter().fold(0.0f32, |s, p| s + p[start + i]);
                        *o = if self.accumulate { *o + sum } else { sum };
                    }
                });
            }
        }
    }

    /// A pass that maps each image of its input (`sides[0]`: view, side, elements per image) with
    /// `image` into its own part of its output (`sides[1]`), then adds the bias (view, channels,
    /// pixels per channel) and applies the activation: the forward pass and the input gradient.
    fn native_images(
        &self,
        mem: &CpuMemory,
        sides: [(View, ConvInput, usize); 2],
        weight: View,
        bias: Option<(View, usize, usize)>,
        image: fn(&ConvGeom, &[f32], &[f32], &mut [f32], bool),
    ) {
        let [(input, side, in_len), (output, _, out_len)] = sides;
        let g = self.geom;
        let inputs = Derivative::input(self.derivative_of(side), mem, input, g.n * in_len, output.buf);
        let w = Input::read(mem, weight, g.weight_len(), output.buf);
        let bias_values = bias.map(|(b, channels, _)| Input::read(mem, b, channels, output.buf));
        let (inputs, w, bias_values) = (&*inputs, &*w, bias_values.as_deref());
        let pixels = bias.map_or(1, |(_, _, pixels)| pixels);
        let mut out = mem.f32_mut(output.buf);
        let out = &mut out[output.offset..output.offset + g.n * out_len];
        out.par_chunks_mut(out_len.max(1)).enumerate().for_each(|(b, part)| {
            image(&g, &inputs[b * in_len..][..in_len], w, part, self.accumulate);
            epilogue(part, bias_values, pixels, self.activation);
        });
    }

    fn compile_gpu_pass(&self, mem: &GpuMemory) -> Result<Vec<Dispatch>> {
        let g = &self.geom;
        let mut params = g.params()?;
        // The input read through a derivative is in0 but for a weight gradient's dy (in1).
        let (in0, in1) = match self.pass {
            Pass::Forward { x, .. } => (Some((x, ConvInput::X)), None),
            Pass::BackwardInput { dy, .. } => (Some((dy, ConvInput::Dy)), None),
            Pass::BackwardWeight { x, dy, .. } => (Some((x, ConvInput::X)), Some((dy, ConvInput::Dy))),
        };
        let codes = |input: Option<(View, ConvInput)>| -> Result<(u32, i32)> {
            input.map_or(Ok((0, 0)), |(v, which)| Derivative::gpu_terms(self.derivative_of(which), v))
        };
        let ((in0_code, in0_shift), (in1_code, in1_shift)) = (codes(in0)?, codes(in1)?);
        params.act_shift = in0_shift + in1_shift; // at most one is read through a derivative
        let act_y = self.derivative.map_or(mem.dummy_input(), |(_, d)| mem.buffer(d.y.buf));
        let flag = |bias: bool| bias as u32 | (self.accumulate as u32) << 1 | Kind::code(self.activation) << 2;
        let grid = |t: Tiling, cols: usize, rows: usize, z: usize| -> Result<[u32; 3]> {
            let [x, y] = t.groups(rows, cols)?;
            Ok([x, y, u32_of(z, "conv grid")?])
        };
        // Input-gradient taps reach past the edges of dy whatever the padding.
        let padded = |checked_always: bool| (checked_always || !g.taps_inside()) as u32 as f64;
        let overrides = |t: Tiling, checked_always: bool| {
            let [x, y, tiled, short] = t.overrides();
            let codes = [("IN0_DERIVATIVE", in0_code as f64), ("IN1_DERIVATIVE", in1_code as f64)];
            [x, y, tiled, short, ("PADDED", padded(checked_always)), codes[0], codes[1]]
        };
        let kernel = match self.pass {
            Pass::Forward { .. } => "conv_forward",
            Pass::BackwardInput { .. } => "conv_backward_input",
            Pass::BackwardWeight { .. } => "conv_backward_weight",
        };
        let tiling = |rows: usize, cols: usize| -> Result<Tiling> {
            let compile = |t, scratch: &GpuMemory| ConvOp { tiling: Some(t), ..self.clone() }.compile_gpu(scratch);
            let shape = format!("{:?} accumulate={}", self.geom, self.accumulate);
            Ok(tiling::choose(mem, self.tiling, tiling_for(rows, cols), kernel, shape, &self.extents(), &compile)?.0)
        };
        let off = |v: View| u32_of(v.offset, "offset");
        match self.pass {
            Pass::Forward { x, weight, bias, y } => {
                (params.in0_off, params.in1_off, params.out_off) = (off(x)?, off(weight)?, off(y)?);
                params.bias_off = bias.map_or(Ok(0), off)?;
                params.flags = flag(bias.is_some());
                let t = tiling(g.co, g.n * g.oh * g.ow)?;
                let uniform = mem.gpu.uniform(&params, "conv_forward");
                let bias = bias.map_or(mem.dummy(), |b| mem.buffer(b.buf));
                let buffers = [&uniform, mem.buffer(x.buf), mem.buffer(weight.buf), bias, mem.buffer(y.buf), act_y];
                let groups = grid(t, g.n * g.oh * g.ow, g.co, 1)?;
                Ok(vec![mem.gpu.dispatch(&FORWARD, &overrides(t, false), &buffers, groups)?])
            }
            Pass::BackwardInput { dy, weight, bias, dx } => {
                (params.in0_off, params.in1_off, params.out_off) = (off(dy)?, off(weight)?, off(dx)?);
                params.bias_off = bias.map_or(Ok(0), off)?;
                params.flags = flag(bias.is_some());
                let t = tiling(g.ci, g.n * g.h.div_ceil(g.stride) * g.w.div_ceil(g.stride))?;
                let uniform = mem.gpu.uniform(&params, "conv_backward_input");
                let bias = bias.map_or(mem.dummy(), |b| mem.buffer(b.buf));
                let buffers = [&uniform, mem.buffer(dy.buf), mem.buffer(weight.buf), bias, mem.buffer(dx.buf), act_y];
                // The grid covers the largest phase; smaller phases skip the extra columns.
                let phase_pixels = g.h.div_ceil(g.stride) * g.w.div_ceil(g.stride);
                let groups = grid(t, g.n * phase_pixels, g.ci, g.stride * g.stride)?;
                Ok(vec![mem.gpu.dispatch(&BACKWARD_INPUT, &overrides(t, true), &buffers, groups)?])
            }
            Pass::BackwardWeight { x, dy, dweight } => {
                let terms = g.n * g.oh * g.ow;
                let splits = terms.div_ceil(WEIGHT_TERMS_PER_SPLIT).clamp(1, MAX_WEIGHT_SPLITS);
                params.k_split = u32_of(terms.div_ceil(splits), "conv split")?;
                (params.in0_off, params.in1_off) = (off(x)?, off(dy)?);
                let t = tiling(g.co, g.ci * g.kh * g.kw)?;
                let cols = g.ci * g.kh * g.kw;
                let groups = grid(t, cols, g.co, splits)?;
                let inputs = [mem.buffer(x.buf), mem.buffer(dy.buf)];
                if splits == 1 {
                    params.out_off = off(dweight)?;
                    params.flags = flag(false);
                    let uniform = mem.gpu.uniform(&params, "conv_backward_weight");
                    let buffers = [&uniform, inputs[0], inputs[1], mem.dummy(), mem.buffer(dweight.buf), act_y];
                    return Ok(vec![mem.gpu.dispatch(&BACKWARD_WEIGHT, &overrides(t, false), &buffers, groups)?]);
                }
                // Each split writes its own slice; a column sum over the slices finishes the job.
                let partials = mem.scratch((splits * g.weight_len() * 4) as u64, "conv weight partials")?;
                let uniform = mem.gpu.uniform(&params, "conv_backward_weight");
                let buffers = [&uniform, inputs[0], inputs[1], mem.dummy(), &partials, act_y];
                let mut dispatches =
                    vec![mem.gpu.dispatch(&BACKWARD_WEIGHT, &overrides(t, false), &buffers, groups)?];
                // Only the offsets of these views matter: the buffers are passed directly.
                let sum = SumAxis {
                    x: View::at(dweight.buf, 0),
                    out: dweight,
                    outer: splits,
                    mid: g.weight_len(),
                    inner: 1,
                    scale: 1.0,
                    accumulate: self.accumulate,
                    derivative: None,
                };
                dispatches.extend(sum.dispatches(mem, &partials, mem.buffer(dweight.buf))?);
                Ok(dispatches)
            }
        }
    }
}
