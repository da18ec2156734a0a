//! AutoJoin-Fuse's fused images (kernels in `shaders/fuse_*.wgsl`): the step's plan of which
//! images are averaged with which, drawn from the schedule words, and the averaging.

use crate::error::{Error, Result};
use crate::gpu::{Access, Dispatch, Kernel};
use crate::ops::{CpuMemory, GpuMemory, Op, OpImpl, View, linear_groups, shaders, u32_of};
use crate::perturb::{SCHEDULE_WORDS, Schedule, fuse_plan, fused_count};

const R: Access = Access::Read;
const RW: Access = Access::ReadWrite;
pub static PLAN: Kernel = Kernel {
    name: "fuse_plan",
    sources: &[shaders::RNG, shaders::SCHEDULE, shaders::wgsl!("augment/fuse_plan.wgsl")],
    entry: "fuse_plan",
    bindings: &[Access::Uniform(16), R, RW, RW],
};
pub static IMAGES: Kernel = Kernel {
    name: "fuse_images",
    sources: &[shaders::INDEX, shaders::wgsl!("augment/fuse_images.wgsl")],
    entry: "fuse_images",
    bindings: &[Access::Uniform(16), R, R, RW],
};
pub static KERNELS: [&Kernel; 2] = [&PLAN, &IMAGES];

/// The step's plan (see [`fuse_plan`]): 3 u32 per image into `plan`; `order` (`batch` u32) is
/// the shuffle's workspace.
#[derive(Clone, Debug)]
pub struct FusePlan {
    pub schedule: View,
    pub order: View,
    pub plan: View,
    pub batch: usize,
}

impl FusePlan {
    pub fn op(self) -> Op {
        Op::FusePlan(self)
    }
}

fn check_whole(views: &[View]) -> Result<()> {
    if views.iter().any(|v| v.offset != 0) {
        return Err(Error::invalid("AutoJoin-Fuse's buffers must start at offset 0"));
    }
    Ok(())
}

impl OpImpl for FusePlan {
    fn extents(&self) -> Vec<(View, usize)> {
        vec![(self.schedule, SCHEDULE_WORDS), (self.order, self.batch), (self.plan, 3 * self.batch)]
    }

    fn run_cpu(&self, mem: &CpuMemory) {
        let words: [u32; SCHEDULE_WORDS] =
            mem.u32(self.schedule.buf)[self.schedule.offset..][..SCHEDULE_WORDS].try_into().expect("extent checked");
        let (schedule, epoch, step, _) = Schedule::from_words(&words);
        let plan = fuse_plan(schedule.seed, epoch, step, self.batch as u32);
        let flat: Vec<u32> = plan.into_iter().flatten().collect();
        mem.u32_mut(self.plan.buf)[self.plan.offset..][..flat.len()].copy_from_slice(&flat);
    }

    fn compile_gpu(&self, mem: &GpuMemory) -> Result<Vec<Dispatch>> {
        check_whole(&[self.schedule, self.order, self.plan])?;
        let batch = u32_of(self.batch, "batch")?;
        let uniform = mem.gpu.uniform(&[batch, fused_count(batch), 0, 0], "fuse plan");
        let buffers = [&uniform, mem.buffer(self.schedule.buf), mem.buffer(self.order.buf), mem.buffer(self.plan.buf)];
        Ok(vec![mem.gpu.dispatch(&PLAN, &[], &buffers, [1, 1, 1])?])
    }
}

/// `out_i = (src_i + src_j + src_k) / 3` for each image i with plan `[i, j, k]` (a copy where
/// j = k = i), over `batch` images of `len` values.
#[derive(Clone, Debug)]
pub struct FuseImages {
    pub plan: View,
    pub src: View,
    pub out: View,
    pub batch: usize,
    pub len: usize,
}

impl FuseImages {
    pub fn op(self) -> Op {
        Op::FuseImages(self)
    }
}

impl OpImpl for FuseImages {
    fn extents(&self) -> Vec<(View, usize)> {
        let n = self.batch * self.len;
        vec![(self.plan, 3 * self.batch), (self.src, n), (self.out, n)]
    }

    fn run_cpu(&self, mem: &CpuMemory) {
        let plan = mem.u32(self.plan.buf)[self.plan.offset..][..3 * self.batch].to_vec();
        let src = mem.f32(self.src.buf)[self.src.offset..][..self.batch * self.len].to_vec();
        let mut out = mem.f32_mut(self.out.buf);
        for (i, p) in plan.chunks_exact(3).enumerate() {
            let at = |image: u32, e: usize| src[image as usize * self.len + e];
            for e in 0..self.len {
                out[self.out.offset + i * self.len + e] =
                    if p[1] as usize == i { at(p[0], e) } else { (at(p[0], e) + at(p[1], e) + at(p[2], e)) / 3.0 };
            }
        }
    }

    fn compile_gpu(&self, mem: &GpuMemory) -> Result<Vec<Dispatch>> {
        check_whole(&[self.plan, self.src, self.out])?;
        if self.src.buf == self.out.buf {
            return Err(Error::invalid("AutoJoin-Fuse writes its images to a buffer it does not read"));
        }
        let params = [u32_of(self.batch, "batch")?, u32_of(self.len, "image size")?, 0, 0];
        let uniform = mem.gpu.uniform(&params, "fuse images");
        let buffers = [&uniform, mem.buffer(self.plan.buf), mem.buffer(self.src.buf), mem.buffer(self.out.buf)];
        let wg = [("WG", crate::ops::LINEAR_WG as f64)];
        Ok(vec![mem.gpu.dispatch(&IMAGES, &wg, &buffers, linear_groups(self.batch * self.len)?)?])
    }
}
