//! Batched strided matrix multiply, the core of linear layers (and later of convolutions).

use super::activation::{Derivative, Kind};
use super::tiling::{Tiling, tiling_for};
use crate::error::{Error, Result};
use crate::gpu::{Access, Dispatch, Kernel};
use crate::ops::native::{self, Input};
use crate::ops::{CpuMemory, GpuMemory, Op, OpImpl, View, shaders, u32_of};
use rayon::prelude::*;

pub static MATMUL: Kernel = Kernel {
    name: "matmul",
    sources: &[shaders::GEMM, shaders::ACTIVATE, shaders::wgsl!("nn/matmul.wgsl")],
    entry: "matmul",
    bindings: &[
        Access::Uniform(size_of::<Params>() as u64),
        Access::Read,
        Access::Read,
        Access::Read,
        Access::ReadWrite,
        Access::Read,
    ],
};
pub static KERNELS: [&Kernel; 1] = [&MATMUL];

/// Strides of one operand: element (r, c) of batch b sits at `offset + b*batch + r*row + c*col`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Layout {
    pub row: usize,
    pub col: usize,
    pub batch: usize,
}

impl Layout {
    /// Row-major `[rows, cols]`.
    pub fn row_major(cols: usize) -> Layout {
        Layout { row: cols, col: 1, batch: 0 }
    }
    /// The transpose of a row-major `[cols, rows]` matrix, read as `[rows, cols]`.
    pub fn transposed(rows: usize) -> Layout {
        Layout { row: 1, col: rows, batch: 0 }
    }
    pub fn batched(self, batch: usize) -> Layout {
        Layout { batch, ..self }
    }
}

/// `C[b] = act(alpha * A[b] @ B[b] (+ bias) (+ C[b]))`, with A `[m, k]`, B `[k, n]`, C `[m, n]`
/// row-major (C's row stride may exceed n).
#[derive(Clone, Debug)]
pub struct Matmul {
    pub a: View,
    pub a_layout: Layout,
    pub b: View,
    pub b_layout: Layout,
    pub c: View,
    pub c_row: usize,
    pub c_batch: usize,
    pub m: usize,
    pub n: usize,
    pub k: usize,
    pub batches: usize,
    pub bias: Option<View>,
    pub alpha: f32,
    pub accumulate: bool,
    /// Applied to each element of C as it is stored (the epilogue of a linear layer).
    pub activation: Option<Kind>,
    /// A read through an activation's derivative (`y` laid out as A): a fused activation's
    /// backward pass where its layer's gradients read dy.
    pub a_derivative: Option<Derivative>,
    /// `None`: as the device's [`crate::gpu::TilingMode`] says.
    pub tiling: Option<Tiling>,
}

impl Matmul {
    /// Plain row-major `C = A @ B` of one batch.
    pub fn new(a: View, b: View, c: View, m: usize, n: usize, k: usize) -> Matmul {
        Matmul {
            a,
            a_layout: Layout::row_major(k),
            b,
            b_layout: Layout::row_major(n),
            c,
            c_row: n,
            c_batch: 0,
            m,
            n,
            k,
            batches: 1,
            bias: None,
            alpha: 1.0,
            accumulate: false,
            activation: None,
            a_derivative: None,
            tiling: None,
        }
    }

    pub fn op(self) -> Op {
        Op::Matmul(self)
    }

    fn span(layout: Layout, rows: usize, cols: usize, batches: usize) -> usize {
        if rows == 0 || cols == 0 || batches == 0 {
            return 0;
        }
        (batches - 1) * layout.batch + (rows - 1) * layout.row + (cols - 1) * layout.col + 1
    }
}

/// Rows and columns of C per task of the native backend.
const BLOCK: usize = 128;

fn strides(l: Layout) -> native::Strides {
    native::Strides { row: l.row, col: l.col }
}

#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct Params {
    m: u32,
    n: u32,
    k: u32,
    flags: u32,
    a_off: u32,
    a_row: u32,
    a_col: u32,
    a_batch: u32,
    b_off: u32,
    b_row: u32,
    b_col: u32,
    b_batch: u32,
    c_off: u32,
    c_row: u32,
    c_batch: u32,
    bias_off: u32,
    alpha: f32,
    act_shift: i32,
    _pad: [u32; 2],
}

impl OpImpl for Matmul {
    fn extents(&self) -> Vec<(View, usize)> {
        let c_layout = Layout { row: self.c_row, col: 1, batch: self.c_batch };
        let mut e = vec![
            (self.a, Self::span(self.a_layout, self.m, self.k, self.batches)),
            (self.b, Self::span(self.b_layout, self.k, self.n, self.batches)),
            (self.c, Self::span(c_layout, self.m, self.n, self.batches)),
        ];
        if let Some(bias) = self.bias {
            e.push((bias, self.n));
        }
        if let Some(d) = self.a_derivative {
            e.push((d.y, Self::span(self.a_layout, self.m, self.k, self.batches)));
        }
        e
    }

    fn run_cpu(&self, mem: &CpuMemory) {
        let a = Derivative::applied(
            self.a_derivative,
            mem,
            self.a,
            Self::span(self.a_layout, self.m, self.k, self.batches),
        );
        let b = mem.f32(self.b.buf);
        let bias = self.bias.map(|v| mem.f32(v.buf)[v.offset..v.offset + self.n].to_vec());
        let (al, bl) = (self.a_layout, self.b_layout);
        let mut result = vec![0.0f32; self.n];
        let mut out_rows = Vec::with_capacity(self.batches * self.m);
        for batch in 0..self.batches {
            let a0 = batch * al.batch; // `a` holds A's span from its offset
            let b0 = self.b.offset + batch * bl.batch;
            for i in 0..self.m {
                result.fill(0.0);
                for kk in 0..self.k {
                    let av = a[a0 + i * al.row + kk * al.col];
                    let brow = b0 + kk * bl.row;
                    for (j, r) in result.iter_mut().enumerate() {
                        *r += av * b[brow + j * bl.col];
                    }
                }
                out_rows.push(result.clone());
            }
        }
        drop((a, b));
        let mut c = mem.f32_mut(self.c.buf);
        for (row_index, row) in out_rows.into_iter().enumerate() {
            let (batch, i) = (row_index / self.m.max(1), row_index % self.m.max(1));
            let base = self.c.offset + batch * self.c_batch + i * self.c_row;
            for (j, v) in row.into_iter().enumerate() {
                let mut v = self.alpha * v;
                if let Some(bias) = &bias {
                    v += bias[j];
                }
                let v = if self.accumulate { c[base + j] + v } else { v };
                c[base + j] = Kind::apply_opt(self.activation, v);
            }
        }
    }

    /// Blocks of C of at most `BLOCK`² elements per batch, each one serial GEMM, in parallel
    /// (in order, one after another, where C's batches overlap in memory).
    fn run_native(&self, mem: &CpuMemory) {
        let span = |l: Layout, rows, cols| Self::span(l, rows, cols, self.batches);
        let a = Derivative::input(self.a_derivative, mem, self.a, span(self.a_layout, self.m, self.k), self.c.buf);
        let b = Input::read(mem, self.b, span(self.b_layout, self.k, self.n), self.c.buf);
        let bias = self.bias.map(|v| Input::read(mem, v, self.n, self.c.buf));
        let c_layout = Layout { row: self.c_row, col: 1, batch: self.c_batch };
        let mut c = mem.f32_mut(self.c.buf);
        let c = &mut c[self.c.offset..self.c.offset + span(c_layout, self.m, self.n)];
        let (row_blocks, col_blocks) = (self.m.div_ceil(BLOCK), self.n.div_ceil(BLOCK));
        let blocks = self.batches * row_blocks * col_blocks;
        let shared = native::SharedOut(c.as_mut_ptr());
        let (a, b, bias) = (&*a, &*b, bias.as_deref());
        let block = |index: usize| {
            let batch = index / (row_blocks * col_blocks);
            let (r0, c0) = ((index / col_blocks) % row_blocks * BLOCK, index % col_blocks * BLOCK);
            let (rows, cols) = (BLOCK.min(self.m - r0), BLOCK.min(self.n - c0));
            let (al, bl) = (self.a_layout, self.b_layout);
            let a = native::Mat { data: &a[batch * al.batch + r0 * al.row..], strides: strides(al) };
            let b = native::Mat { data: &b[batch * bl.batch + c0 * bl.col..], strides: strides(bl) };
            let start = batch * self.c_batch + r0 * self.c_row + c0;
            // SAFETY: blocks of one batch are disjoint, and batches are disjoint where the
            // blocks run in parallel (checked below); all lie inside c's span.
            unsafe {
                let out = shared.at(start);
                native::gemm_into(
                    rows,
                    cols,
                    self.k,
                    a,
                    b,
                    out,
                    native::Strides::row_major(self.c_row),
                    self.alpha,
                    self.accumulate,
                );
                for r in 0..rows {
                    let row = std::slice::from_raw_parts_mut(out.add(r * self.c_row), cols);
                    for (j, v) in row.iter_mut().enumerate() {
                        let biased = bias.map_or(*v, |bias| *v + bias[c0 + j]);
                        *v = Kind::apply_opt(self.activation, biased);
                    }
                }
            }
        };
        let batches_disjoint = self.batches <= 1 || self.c_batch >= Self::span(c_layout, self.m, self.n, 1);
        if batches_disjoint && self.c_row >= self.n {
            (0..blocks).into_par_iter().for_each(block);
        } else {
            (0..blocks).for_each(block);
        }
    }

    fn compile_gpu(&self, mem: &GpuMemory) -> Result<Vec<Dispatch>> {
        if self.m == 0 || self.n == 0 || self.batches == 0 {
            return Ok(Vec::new());
        }
        let shape =
            format!("{}x{}x{} x{} {:?} {:?}", self.m, self.n, self.k, self.batches, self.a_layout, self.b_layout);
        let (t, _) = super::tiling::choose(
            mem,
            self.tiling,
            tiling_for(self.m, self.n),
            "matmul",
            shape,
            &self.extents(),
            &|t, scratch| Matmul { tiling: Some(t), ..self.clone() }.compile_gpu(scratch),
        )?;
        if t.wg_x == 0 || t.wg_y == 0 || (t.staged && t != Tiling::STAGED) {
            return Err(Error::invalid("matmul workgroup dimensions must be positive (16x16 when staged)"));
        }
        let (a_derivative, act_shift) = Derivative::gpu_terms(self.a_derivative, self.a)?;
        let params = Params {
            m: u32_of(self.m, "m")?,
            n: u32_of(self.n, "n")?,
            k: u32_of(self.k, "k")?,
            flags: self.bias.is_some() as u32 | (self.accumulate as u32) << 1 | Kind::code(self.activation) << 2,
            a_off: u32_of(self.a.offset, "offset")?,
            a_row: u32_of(self.a_layout.row, "stride")?,
            a_col: u32_of(self.a_layout.col, "stride")?,
            a_batch: u32_of(self.a_layout.batch, "stride")?,
            b_off: u32_of(self.b.offset, "offset")?,
            b_row: u32_of(self.b_layout.row, "stride")?,
            b_col: u32_of(self.b_layout.col, "stride")?,
            b_batch: u32_of(self.b_layout.batch, "stride")?,
            c_off: u32_of(self.c.offset, "offset")?,
            c_row: u32_of(self.c_row, "stride")?,
            c_batch: u32_of(self.c_batch, "stride")?,
            bias_off: u32_of(self.bias.map_or(0, |v| v.offset), "offset")?,
            alpha: self.alpha,
            act_shift,
            _pad: [0; 2],
        };
        let uniform = mem.gpu.uniform(&params, "matmul");
        let bias = self.bias.map_or(mem.dummy(), |v| mem.buffer(v.buf));
        let act_y = self.a_derivative.map_or(mem.dummy_input(), |d| mem.buffer(d.y.buf));
        let [gx, gy] = t.groups(self.m, self.n)?;
        let groups = [gx, gy, u32_of(self.batches, "matmul batches")?];
        let [x, y, tiled, short] = t.overrides();
        let d = mem.gpu.dispatch(
            &MATMUL,
            &[x, y, tiled, short, ("A_DERIVATIVE", a_derivative as f64)],
            &[&uniform, mem.buffer(self.a.buf), mem.buffer(self.b.buf), bias, mem.buffer(self.c.buf), act_y],
            groups,
        )?;
        Ok(vec![d])
    }
}
