//! ELU (alpha = 1), ReLU, Sigmoid, Tanh and LeakyReLU, forward and backward.
//!
//! Backward reads the forward output `y`: for each the derivative is a function of it (for
//! LeakyReLU with a positive slope, whose outputs keep their inputs' signs).

use crate::error::Result;
use crate::gpu::{Access, Dispatch, Kernel};
use crate::ops::native::{self, Input};
use crate::ops::{CpuMemory, GpuMemory, Op, OpImpl, View, linear_groups, shaders, u32_of};

const SOURCES: &[&str] = &[shaders::INDEX, shaders::ACTIVATE, shaders::wgsl!("nn/activation.wgsl")];
const BINDINGS: &[Access] =
    &[Access::Uniform(size_of::<Params>() as u64), Access::Read, Access::Read, Access::ReadWrite];

const fn kernel(entry: &'static str) -> Kernel {
    Kernel { name: "activation", sources: SOURCES, entry, bindings: BINDINGS }
}

pub static ELU_FORWARD: Kernel = kernel("elu_forward");
pub static RELU_FORWARD: Kernel = kernel("relu_forward");
pub static SIGMOID_FORWARD: Kernel = kernel("sigmoid_forward");
pub static ELU_BACKWARD: Kernel = kernel("elu_backward");
pub static RELU_BACKWARD: Kernel = kernel("relu_backward");
pub static SIGMOID_BACKWARD: Kernel = kernel("sigmoid_backward");
pub static SCALE_BY_DERIVATIVE: Kernel = kernel("scale_by_derivative");
pub static TANH_FORWARD: Kernel = kernel("tanh_forward");
pub static TANH_BACKWARD: Kernel = kernel("tanh_backward");
pub static LEAKY_RELU_FORWARD: Kernel = kernel("leaky_relu_forward");
pub static LEAKY_RELU_BACKWARD: Kernel = kernel("leaky_relu_backward");
pub static KERNELS: [&Kernel; 11] = [
    &ELU_FORWARD,
    &RELU_FORWARD,
    &SIGMOID_FORWARD,
    &ELU_BACKWARD,
    &RELU_BACKWARD,
    &SIGMOID_BACKWARD,
    &SCALE_BY_DERIVATIVE,
    &TANH_FORWARD,
    &TANH_BACKWARD,
    &LEAKY_RELU_FORWARD,
    &LEAKY_RELU_BACKWARD,
];

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Kind {
    Elu,
    Relu,
    Sigmoid,
    Tanh,
    /// max(x, 0) + slope min(x, 0), the slope positive (see [`Slope`]).
    LeakyRelu(Slope),
}

/// LeakyReLU's slope below zero, kept as its bits so that a kind compares exactly.
#[derive(Clone, Copy, PartialEq, Eq)]
pub struct Slope(u32);

impl Slope {
    /// `slope` if it is positive and finite (a negative one would flip the signs the backward
    /// pass reads).
    pub fn new(slope: f32) -> Option<Slope> {
        (slope.is_finite() && slope > 0.0).then(|| Slope(slope.to_bits()))
    }
    pub fn get(self) -> f32 {
        f32::from_bits(self.0)
    }
}

impl std::fmt::Debug for Slope {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}", self.get())
    }
}

impl Kind {
    /// Its name as a graph node.
    pub fn name(self) -> &'static str {
        match self {
            Kind::Elu => "elu",
            Kind::Relu => "relu",
            Kind::Sigmoid => "sigmoid",
            Kind::Tanh => "tanh",
            Kind::LeakyRelu(_) => "leaky_relu",
        }
    }

    /// Whether a GEMM epilogue can apply it (`lib/activate.wgsl` knows it by a code): ELU, ReLU
    /// and Sigmoid; the others run as passes of their own.
    pub fn fusable(self) -> bool {
        matches!(self, Kind::Elu | Kind::Relu | Kind::Sigmoid)
    }

    /// The number `lib/activate.wgsl` knows this activation by (0 is none).
    pub fn code(kind: Option<Kind>) -> u32 {
        match kind {
            None => 0,
            Some(Kind::Elu) => 1,
            Some(Kind::Relu) => 2,
            Some(Kind::Sigmoid) => 3,
            Some(Kind::Tanh | Kind::LeakyRelu(_)) => panic!("{kind:?} has no epilogue code (see Kind::fusable)"),
        }
    }

    /// `v` through the activation, if any (a GEMM epilogue's CPU reference).
    pub fn apply_opt(kind: Option<Kind>, v: f32) -> f32 {
        kind.map_or(v, |k| k.apply(v))
    }

    pub fn apply(self, x: f32) -> f32 {
        match self {
            Kind::Elu => {
                if x > 0.0 {
                    x
                } else {
                    x.exp() - 1.0
                }
            }
            Kind::Relu => x.max(0.0),
            Kind::Sigmoid => 1.0 / (1.0 + (-x).exp()),
            Kind::Tanh => x.tanh(),
            Kind::LeakyRelu(slope) => {
                if x > 0.0 {
                    x
                } else {
                    slope.get() * x
                }
            }
        }
    }

    /// d output / d input, as a function of the output.
    pub fn derivative_from_output(self, y: f32) -> f32 {
        match self {
            Kind::Elu => {
                if y > 0.0 {
                    1.0
                } else {
                    y + 1.0
                }
            }
            Kind::Relu => {
                if y > 0.0 {
                    1.0
                } else {
                    0.0
                }
            }
            Kind::Sigmoid => y * (1.0 - y),
            Kind::Tanh => 1.0 - y * y,
            Kind::LeakyRelu(slope) => {
                if y > 0.0 {
                    1.0
                } else {
                    slope.get()
                }
            }
        }
    }
}

/// An input read through an activation's derivative: each element times `kind'` at the same
/// element of `y`, the activation's forward output (a view of the input's length and layout).
/// How a layer with a fused activation takes the activation's backward pass: where its ops read
/// their output's gradient, with no pass of its own.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Derivative {
    pub kind: Kind,
    pub y: View,
}

impl Derivative {
    /// `values`, the `values.len()` elements of an input from its view's offset, times the
    /// derivative (CPU reference).
    pub fn apply(&self, mem: &CpuMemory, values: &mut [f32]) {
        let y = mem.f32(self.y.buf);
        for (v, &y) in values.iter_mut().zip(&y[self.y.offset..]) {
            *v *= self.kind.derivative_from_output(y);
        }
    }

    /// The `len` elements of `input` from its offset, times the derivative if there is one
    /// (CPU reference).
    pub fn applied(derivative: Option<Derivative>, mem: &CpuMemory, input: View, len: usize) -> Vec<f32> {
        let mut values = mem.f32(input.buf)[input.offset..input.offset + len].to_vec();
        if let Some(d) = derivative {
            d.apply(mem, &mut values);
        }
        values
    }

    /// As [`Input::read`], times the derivative where there is one: how the native backend
    /// reads an input through a fused activation's derivative (made once, in parallel chunks).
    pub(crate) fn input<'a>(
        derivative: Option<Derivative>,
        mem: &'a CpuMemory,
        view: View,
        len: usize,
        out: crate::ops::BufId,
    ) -> Input<'a> {
        let Some(d) = derivative else {
            return Input::read(mem, view, len, out);
        };
        let nothing = crate::ops::BufId(usize::MAX);
        let (values, y) = (Input::read(mem, view, len, nothing), Input::read(mem, d.y, len, nothing));
        let (values, y) = (&*values, &*y);
        let mut made = vec![0.0f32; len];
        native::for_chunks(&mut made, |start, chunk| {
            let (v, y) = (&values[start..start + chunk.len()], &y[start..start + chunk.len()]);
            for ((m, &v), &y) in chunk.iter_mut().zip(v).zip(y) {
                *m = v * d.kind.derivative_from_output(y);
            }
        });
        Input::Owned(made)
    }

    /// The shader's activation code (an `override`) and the index shift from the input to `y`.
    pub fn gpu_terms(derivative: Option<Derivative>, input: View) -> Result<(u32, i32)> {
        let Some(d) = derivative else {
            return Ok((0, 0));
        };
        let shift = d.y.offset as i64 - input.offset as i64;
        let shift =
            i32::try_from(shift).map_err(|_| crate::Error::invalid("activation offsets differ by more than i32"))?;
        Ok((Kind::code(Some(d.kind)), shift))
    }
}

#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Direction {
    /// out = f(x)
    Forward { x: View },
    /// out (+)= dy * f'(y), with y the forward output
    Backward { y: View, dy: View, accumulate: bool },
    /// out *= f'(y) in place: a fused activation's backward pass as a pass of its own over the
    /// layer's output gradient (where reading it through the derivative inside every GEMM load
    /// costs more; see `Graph::with_derivative_passes`).
    Scale { y: View },
}

#[derive(Clone, Debug)]
pub struct Activation {
    pub kind: Kind,
    pub direction: Direction,
    pub out: View,
    pub n: usize,
}

impl Activation {
    pub fn forward(kind: Kind, x: View, out: View, n: usize) -> Op {
        Op::Activation(Activation { kind, direction: Direction::Forward { x }, out, n })
    }
    pub fn backward(kind: Kind, y: View, dy: View, dx: View, n: usize, accumulate: bool) -> Op {
        Op::Activation(Activation { kind, direction: Direction::Backward { y, dy, accumulate }, out: dx, n })
    }
    pub fn scale_by_derivative(d: Derivative, dy: View, n: usize) -> Op {
        Op::Activation(Activation { kind: d.kind, direction: Direction::Scale { y: d.y }, out: dy, n })
    }
}

#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct Params {
    n: u32,
    out_off: u32,
    x_off: u32,
    dy_off: u32,
    accumulate: u32,
    /// LeakyReLU's slope.
    slope: f32,
    _pad: [u32; 2],
}

impl OpImpl for Activation {
    fn extents(&self) -> Vec<(View, usize)> {
        match self.direction {
            Direction::Forward { x } => vec![(x, self.n), (self.out, self.n)],
            Direction::Backward { y, dy, .. } => {
                vec![(y, self.n), (dy, self.n), (self.out, self.n)]
            }
            Direction::Scale { y } => vec![(y, self.n), (self.out, self.n)],
        }
    }

    fn run_cpu(&self, mem: &CpuMemory) {
        let (n, o) = (self.n, self.out.offset);
        match self.direction {
            Direction::Forward { x } => {
                let xs = mem.f32(x.buf)[x.offset..x.offset + n].to_vec();
                for (out, x) in mem.f32_mut(self.out.buf)[o..o + n].iter_mut().zip(xs) {
                    *out = self.kind.apply(x);
                }
            }
            Direction::Backward { y, dy, accumulate } => {
                let ys = mem.f32(y.buf)[y.offset..y.offset + n].to_vec();
                let dys = mem.f32(dy.buf)[dy.offset..dy.offset + n].to_vec();
                let mut out = mem.f32_mut(self.out.buf);
                for i in 0..n {
                    let g = dys[i] * self.kind.derivative_from_output(ys[i]);
                    out[o + i] = if accumulate { out[o + i] + g } else { g };
                }
            }
            Direction::Scale { y } => {
                let ys = mem.f32(y.buf)[y.offset..y.offset + n].to_vec();
                let mut out = mem.f32_mut(self.out.buf);
                for (g, y) in out[o..o + n].iter_mut().zip(ys) {
                    *g *= self.kind.derivative_from_output(y);
                }
            }
        }
    }

    fn run_native(&self, mem: &CpuMemory) {
        let n = self.n;
        let kind = self.kind;
        match self.direction {
            Direction::Forward { x } => {
                let x = Input::read(mem, x, n, self.out.buf);
                let x = &*x;
                native::for_chunks(&mut mem.f32_mut(self.out.buf)[self.out.offset..][..n], |start, out| {
                    out.iter_mut().zip(&x[start..]).for_each(|(o, &x)| *o = kind.apply(x));
                });
            }
            Direction::Backward { y, dy, accumulate } => {
                let (y, dy) = (Input::read(mem, y, n, self.out.buf), Input::read(mem, dy, n, self.out.buf));
                let (y, dy) = (&*y, &*dy);
                native::for_chunks(&mut mem.f32_mut(self.out.buf)[self.out.offset..][..n], |start, out| {
                    for ((o, &y), &dy) in out.iter_mut().zip(&y[start..]).zip(&dy[start..]) {
                        let g = dy * kind.derivative_from_output(y);
                        *o = if accumulate { *o + g } else { g };
                    }
                });
            }
            Direction::Scale { y } => {
                let y = Input::read(mem, y, n, self.out.buf);
                let y = &*y;
                native::for_chunks(&mut mem.f32_mut(self.out.buf)[self.out.offset..][..n], |start, out| {
                    out.iter_mut().zip(&y[start..]).for_each(|(o, &y)| *o *= kind.derivative_from_output(y));
                });
            }
        }
    }

    fn compile_gpu(&self, mem: &GpuMemory) -> Result<Vec<Dispatch>> {
        let (kernel, x, dy, accumulate) = match (self.direction, self.kind) {
            (Direction::Forward { x }, Kind::Elu) => (&ELU_FORWARD, x, None, false),
            (Direction::Forward { x }, Kind::Relu) => (&RELU_FORWARD, x, None, false),
            (Direction::Forward { x }, Kind::Sigmoid) => (&SIGMOID_FORWARD, x, None, false),
            (Direction::Backward { y, dy, accumulate }, Kind::Elu) => (&ELU_BACKWARD, y, Some(dy), accumulate),
            (Direction::Backward { y, dy, accumulate }, Kind::Relu) => (&RELU_BACKWARD, y, Some(dy), accumulate),
            (Direction::Backward { y, dy, accumulate }, Kind::Sigmoid) => (&SIGMOID_BACKWARD, y, Some(dy), accumulate),
            (Direction::Forward { x }, Kind::Tanh) => (&TANH_FORWARD, x, None, false),
            (Direction::Backward { y, dy, accumulate }, Kind::Tanh) => (&TANH_BACKWARD, y, Some(dy), accumulate),
            (Direction::Forward { x }, Kind::LeakyRelu(_)) => (&LEAKY_RELU_FORWARD, x, None, false),
            (Direction::Backward { y, dy, accumulate }, Kind::LeakyRelu(_)) => {
                (&LEAKY_RELU_BACKWARD, y, Some(dy), accumulate)
            }
            (Direction::Scale { y }, _) => (&SCALE_BY_DERIVATIVE, y, None, false),
        };
        if let Direction::Scale { y } = self.direction
            && y.buf == self.out.buf
        {
            return Err(crate::Error::invalid("an in-place derivative pass needs y in another buffer"));
        }
        let params = Params {
            n: u32_of(self.n, "n")?,
            out_off: u32_of(self.out.offset, "offset")?,
            x_off: u32_of(x.offset, "offset")?,
            dy_off: u32_of(dy.map_or(0, |v| v.offset), "offset")?,
            accumulate: accumulate as u32,
            slope: if let Kind::LeakyRelu(slope) = self.kind { slope.get() } else { 0.0 },
            _pad: [0; 2],
        };
        let uniform = mem.gpu.uniform(&params, kernel.entry);
        let dy_buf = dy.map_or(mem.dummy(), |v| mem.buffer(v.buf));
        // Only the derivative pass reads the code (of a fusable kind: it follows an epilogue).
        let scale = matches!(self.direction, Direction::Scale { .. });
        let code = [("KIND", if scale { Kind::code(Some(self.kind)) } else { 0 } as f64)];
        let overrides: &[(&str, f64)] = if scale { &code } else { &[] };
        let d = mem.gpu.dispatch(
            kernel,
            overrides,
            &[&uniform, mem.buffer(x.buf), dy_buf, mem.buffer(self.out.buf)],
            linear_groups(self.n)?,
        )?;
        Ok(vec![d])
    }
}
