//! MaxUp's per-image choice of its worst copy (kernel in `shaders/maxup.wgsl`).

use crate::error::{Error, Result};
use crate::gpu::{Access, Dispatch, Kernel};
use crate::ops::{CpuMemory, GpuMemory, Op, OpImpl, View, linear_groups, shaders, u32_of};
use crate::perturb::{MAXUP_COPIES, SPEC_WORDS};

const R: Access = Access::Read;
pub static SELECT_WORST: Kernel = Kernel {
    name: "maxup",
    sources: &[shaders::PERTURB, shaders::wgsl!("augment/maxup.wgsl")],
    entry: "select_worst",
    bindings: &[Access::Uniform(size_of::<Params>() as u64), R, R, R, R, R, Access::ReadWrite],
};
pub static KERNELS: [&Kernel; 1] = [&SELECT_WORST];

/// `chosen[i] = copies[k][i]` for the k with the largest `losses[k * batch + i]` (the first on a
/// tie): the spec of each image's worst copy.
#[derive(Clone, Debug)]
pub struct SelectWorst {
    /// `MAXUP_COPIES` blocks of `batch` per-image losses.
    pub losses: View,
    /// Each copy's specs, one buffer a copy.
    pub copies: [View; MAXUP_COPIES as usize],
    pub chosen: View,
    pub batch: usize,
}

impl SelectWorst {
    pub fn op(self) -> Op {
        Op::SelectWorst(self)
    }

    /// The worst copy of image `i`.
    fn worst(losses: &[f32], batch: usize, i: usize) -> usize {
        (1..MAXUP_COPIES as usize)
            .fold(0, |best, k| if losses[k * batch + i] > losses[best * batch + i] { k } else { best })
    }
}

#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct Params {
    batch: u32,
    copies: u32,
    losses_off: u32,
    _pad: u32,
}

impl OpImpl for SelectWorst {
    fn extents(&self) -> Vec<(View, usize)> {
        let mut e = vec![(self.losses, MAXUP_COPIES as usize * self.batch), (self.chosen, self.batch * SPEC_WORDS)];
        e.extend(self.copies.iter().map(|&c| (c, self.batch * SPEC_WORDS)));
        e
    }

    fn run_cpu(&self, mem: &CpuMemory) {
        let n = MAXUP_COPIES as usize * self.batch;
        let losses = mem.f32(self.losses.buf)[self.losses.offset..self.losses.offset + n].to_vec();
        for i in 0..self.batch {
            let copy = self.copies[SelectWorst::worst(&losses, self.batch, i)];
            let spec = mem.u32(copy.buf)[copy.offset + i * SPEC_WORDS..][..SPEC_WORDS].to_vec();
            mem.u32_mut(self.chosen.buf)[self.chosen.offset + i * SPEC_WORDS..][..SPEC_WORDS].copy_from_slice(&spec);
        }
    }

    fn compile_gpu(&self, mem: &GpuMemory) -> Result<Vec<Dispatch>> {
        if self.chosen.offset != 0 || self.copies.iter().any(|c| c.offset != 0) {
            return Err(Error::invalid("MaxUp's spec buffers must start at offset 0"));
        }
        let params = Params {
            batch: u32_of(self.batch, "batch")?,
            copies: MAXUP_COPIES,
            losses_off: u32_of(self.losses.offset, "offset")?,
            _pad: 0,
        };
        let uniform = mem.gpu.uniform(&params, "select_worst");
        let mut buffers = vec![&uniform, mem.buffer(self.losses.buf)];
        buffers.extend(self.copies.iter().map(|c| mem.buffer(c.buf)));
        buffers.push(mem.buffer(self.chosen.buf));
        let wg = [("WG", crate::ops::LINEAR_WG as f64)];
        Ok(vec![mem.gpu.dispatch(&SELECT_WORST, &wg, &buffers, linear_groups(self.batch)?)?])
    }
}
