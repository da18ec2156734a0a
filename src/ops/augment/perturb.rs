//! The perturbation passes and the training schedule as ops (kernels in `shaders/perturb_*`,
//! CPU reference in `crate::perturb::reference`, catalogue in `crate::perturb`).
//!
//! One [`Perturb`] op perturbs a whole batch, each image by its own [`Spec`]: four dispatches
//! over the batch (colour shifts, horizontal blur, vertical blur back into the colour buffer,
//! noise + distortion + output), whatever mix of ops the batch holds.

use crate::error::Result;
use crate::gpu::{Access, Dispatch, Kernel};
use crate::ops::{CpuMemory, GpuMemory, Op, OpImpl, View, linear_groups, shaders, u32_of};
use crate::perturb::{Draw, SCHEDULE_WORDS, SPEC_WORDS, Schedule, Spec, reference};

const RW: Access = Access::ReadWrite;
const R: Access = Access::Read;

pub static COLOUR: Kernel = Kernel {
    name: "perturb_colour",
    sources: &[shaders::PERTURB, shaders::TILE, shaders::COLOUR, shaders::wgsl!("augment/perturb_colour.wgsl")],
    entry: "perturb_colour",
    bindings: &[Access::Uniform(size_of::<Shape>() as u64), R, R, RW, RW, R],
};
pub static BLUR: Kernel = Kernel {
    name: "perturb_blur",
    sources: &[shaders::PERTURB, shaders::TILE, shaders::wgsl!("augment/perturb_blur.wgsl")],
    entry: "perturb_blur",
    bindings: &[Access::Uniform(size_of::<Shape>() as u64), R, R, RW, R],
};
pub static FINISH: Kernel = Kernel {
    name: "perturb_finish",
    sources: &[
        shaders::RNG,
        shaders::PERTURB,
        shaders::TILE,
        shaders::LIGHT,
        shaders::wgsl!("augment/perturb_finish.wgsl"),
    ],
    entry: "perturb_finish",
    bindings: &[Access::Uniform(size_of::<Shape>() as u64), R, R, RW, RW, R],
};
pub static COMPACT: Kernel = Kernel {
    name: "perturb_compact",
    sources: &[shaders::PERTURB, shaders::wgsl!("augment/perturb_compact.wgsl")],
    entry: "perturb_compact",
    bindings: &[Access::Uniform(16), R, RW, RW],
};
pub static SCHEDULE: Kernel = Kernel {
    name: "perturb_schedule",
    sources: &[shaders::RNG, shaders::PERTURB, shaders::SCHEDULE, shaders::wgsl!("augment/perturb_schedule.wgsl")],
    entry: "perturb_schedule",
    bindings: &[Access::Uniform(16), R, RW],
};
pub static KERNELS: [&Kernel; 5] = [&COLOUR, &BLUR, &FINISH, &SCHEDULE, &COMPACT];

/// Words per packed u8 HWC RGB image (each image starts on a word).
pub fn image_words(height: usize, width: usize) -> usize {
    (height * width * 3).div_ceil(4)
}

/// Pack HWC u8 images, each padded to a whole word.
pub fn pack_images(images: &[&[u8]]) -> Vec<u32> {
    let mut words = Vec::new();
    for image in images {
        let mut bytes = image.to_vec();
        bytes.resize(image.len().div_ceil(4) * 4, 0);
        words.extend(bytes.chunks_exact(4).map(|b| u32::from_le_bytes([b[0], b[1], b[2], b[3]])));
    }
    words
}

fn unpack_image(words: &[u32], image: usize, len: usize) -> Vec<u8> {
    let per = len.div_ceil(4);
    words[image * per..(image + 1) * per].iter().flat_map(|w| w.to_le_bytes()).take(len).collect()
}

/// Write image `image` of a batch (8-bit HWC `data`) to the outputs given: `network` as f32 CHW
/// in [0, 1], `bytes` one u32 per value (the CPU side of the perturbation passes' outputs).
pub(super) fn write_image(
    mem: &CpuMemory,
    (network, bytes): (Option<View>, Option<View>),
    image: usize,
    h: usize,
    w: usize,
    data: &[u8],
) {
    let len = h * w * 3;
    if let Some(v) = network {
        let mut d = mem.f32_mut(v.buf);
        for (i, px) in data.chunks_exact(3).enumerate() {
            for c in 0..3 {
                d[v.offset + image * len + c * h * w + i] = px[c] as f32 / 255.0;
            }
        }
    }
    if let Some(v) = bytes {
        let mut d = mem.u32_mut(v.buf);
        for (i, &b) in data.iter().enumerate() {
            d[v.offset + image * len + i] = b as u32;
        }
    }
}

/// A list of images of a batch a pass runs over, and its grid, as [`CompactImages`] writes them.
#[derive(Clone, Copy, Debug)]
pub struct ImageList {
    /// Image indices (one u32 each, the batch at most).
    pub images: View,
    /// The pass's grid: tiles across, tiles down, and the list's length (3 u32).
    pub grid: View,
}

/// Perturb `batch` u8 images of `height x width` by their specs (with `only`, just the listed
/// ones: the others' outputs are left as they are). The source is packed four bytes to a word,
/// or with `unpacked_source` an earlier pass's `bytes` (a chain of ops). Outputs (each
/// optional): `network`, f32 CHW in [0, 1]; `bytes`, the 8-bit HWC result one u32 per value;
/// `clean`, the unperturbed image as f32 CHW (the reconstruction target).
#[derive(Clone, Debug)]
pub struct Perturb {
    pub only: Option<ImageList>,
    pub batch: usize,
    pub height: usize,
    pub width: usize,
    pub specs: View,
    pub source: View,
    pub unpacked_source: bool,
    pub network: Option<View>,
    pub bytes: Option<View>,
    pub clean: Option<View>,
}

impl Perturb {
    pub fn op(self) -> Op {
        Op::Perturb(self)
    }
    fn values(&self) -> usize {
        self.batch * self.height * self.width * 3
    }
    fn source_words(&self) -> usize {
        if self.unpacked_source { self.height * self.width * 3 } else { image_words(self.height, self.width) }
    }
}

#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct Shape {
    batch: u32,
    height: u32,
    width: u32,
    image_words: u32,
    flags: u32,
    network_off: u32,
    _pad: [u32; 2],
}

fn specs_of(mem: &CpuMemory, view: View, count: usize) -> Vec<Spec> {
    let words = &mem.u32(view.buf)[view.offset..view.offset + count * SPEC_WORDS];
    bytemuck::cast_slice::<u32, Spec>(words).to_vec()
}

impl OpImpl for Perturb {
    fn extents(&self) -> Vec<(View, usize)> {
        let mut e = vec![(self.specs, self.batch * SPEC_WORDS), (self.source, self.batch * self.source_words())];
        e.extend(self.network.map(|v| (v, self.values())));
        e.extend(self.bytes.map(|v| (v, self.values())));
        e.extend(self.clean.map(|v| (v, self.values())));
        e
    }

    fn run_cpu(&self, mem: &CpuMemory) {
        let (h, w) = (self.height, self.width);
        let len = h * w * 3;
        let specs = specs_of(mem, self.specs, self.batch);
        let words = mem.u32(self.source.buf)[self.source.offset..].to_vec();
        let images: Vec<usize> = match self.only {
            Some(list) => {
                let count = mem.u32(list.grid.buf)[list.grid.offset + 2] as usize;
                mem.u32(list.images.buf)[list.images.offset..][..count.min(self.batch)]
                    .iter()
                    .map(|&i| i as usize)
                    .collect()
            }
            None => (0..self.batch).collect(),
        };
        let perturbed = crate::ops::native::map_items(mem, &images, |&image| {
            let src: Vec<u8> = if self.unpacked_source {
                words[image * len..(image + 1) * len].iter().map(|&v| v.min(255) as u8).collect()
            } else {
                unpack_image(&words, image, len)
            };
            let out = reference::perturb(&src, h, w, &specs[image]);
            (src, out)
        });
        for (&image, (src, out)) in images.iter().zip(perturbed) {
            write_image(mem, (self.network, self.bytes), image, h, w, &out);
            write_image(mem, (self.clean, None), image, h, w, &src);
        }
    }

    fn compile_gpu(&self, mem: &GpuMemory) -> Result<Vec<Dispatch>> {
        let flags = self.network.is_some() as u32
            | (self.bytes.is_some() as u32) << 1
            | (self.clean.is_some() as u32) << 2
            | (self.unpacked_source as u32) << 3
            | (self.only.is_some() as u32) << 4;
        let shape = Shape {
            batch: u32_of(self.batch, "batch")?,
            height: u32_of(self.height, "height")?,
            width: u32_of(self.width, "width")?,
            image_words: u32_of(image_words(self.height, self.width), "image size")?,
            flags,
            network_off: u32_of(self.network.map_or(0, |v| v.offset), "offset")?,
            _pad: [0; 2],
        };
        // Views at offsets would need offsets in every kernel; the batch buffers are whole but
        // for the network input (which may be one of several blocks of the network's batch).
        let list = self.only.map(|l| [l.images, l.grid]);
        for v in [Some(self.specs), Some(self.source), self.bytes, self.clean]
            .into_iter()
            .flatten()
            .chain(list.into_iter().flatten())
        {
            if v.offset != 0 {
                return Err(crate::Error::invalid("perturbation buffers must start at offset 0"));
            }
        }
        let uniform = mem.gpu.uniform(&shape, "perturb shape");
        let bytes = (self.values() * 4) as u64;
        let shifted = mem.scratch(bytes, "perturb shifted")?;
        let horizontal = mem.scratch(bytes, "perturb horizontal blur")?;
        let specs = mem.buffer(self.specs.buf);
        let out = |v: Option<View>| v.map_or(mem.dummy(), |v| mem.buffer(v.buf));
        let images = self.only.map_or(mem.dummy_input(), |l| mem.buffer(l.images.buf));
        let tiles = |n: usize| u32_of(n.div_ceil(TILE), "image size");
        let fixed = [tiles(self.width)?, tiles(self.height)?, u32_of(self.batch, "batch")?];
        let g = &mem.gpu;
        let pass = |kernel: &Kernel, overrides: &[(&str, f64)], buffers: &[&wgpu::Buffer]| match self.only {
            Some(list) => g.dispatch_indirect(kernel, overrides, buffers, mem.buffer(list.grid.buf), 0),
            None => g.dispatch(kernel, overrides, buffers, fixed),
        };
        Ok(vec![
            pass(&COLOUR, &[], &[&uniform, specs, mem.buffer(self.source.buf), &shifted, out(self.clean), images])?,
            pass(&BLUR, &[("AXIS", 0.0)], &[&uniform, specs, &shifted, &horizontal, images])?,
            pass(&BLUR, &[("AXIS", 1.0)], &[&uniform, specs, &horizontal, &shifted, images])?,
            pass(&FINISH, &[], &[&uniform, specs, &shifted, out(self.network), out(self.bytes), images])?,
        ])
    }
}

/// The side of the square tiles the perturbation passes run on (`TILE` in `shaders/lib/tile.wgsl`).
const TILE: usize = 8;

/// List the images of a batch whose spec is not the identity, with the grid of a pass over them
/// (see [`ImageList`]).
#[derive(Clone, Debug)]
pub struct CompactImages {
    pub specs: View,
    pub batch: usize,
    pub height: usize,
    pub width: usize,
    pub list: ImageList,
}

impl CompactImages {
    pub fn op(self) -> Op {
        Op::CompactImages(self)
    }
}

impl OpImpl for CompactImages {
    fn extents(&self) -> Vec<(View, usize)> {
        vec![(self.specs, self.batch * SPEC_WORDS), (self.list.images, self.batch), (self.list.grid, 3)]
    }

    fn run_cpu(&self, mem: &CpuMemory) {
        let specs = specs_of(mem, self.specs, self.batch);
        let listed: Vec<u32> = (0..self.batch as u32).filter(|&i| !specs[i as usize].is_identity()).collect();
        mem.u32_mut(self.list.images.buf)[self.list.images.offset..][..listed.len()].copy_from_slice(&listed);
        let grid = [self.width.div_ceil(TILE) as u32, self.height.div_ceil(TILE) as u32, listed.len() as u32];
        mem.u32_mut(self.list.grid.buf)[self.list.grid.offset..][..3].copy_from_slice(&grid);
    }

    fn compile_gpu(&self, mem: &GpuMemory) -> Result<Vec<Dispatch>> {
        if [self.specs, self.list.images, self.list.grid].iter().any(|v| v.offset != 0) {
            return Err(crate::Error::invalid("image-list buffers must start at offset 0"));
        }
        let tiles = |n: usize| u32_of(n.div_ceil(TILE), "image size");
        let params = [u32_of(self.batch, "batch")?, tiles(self.width)?, tiles(self.height)?, 0];
        let uniform = mem.gpu.uniform(&params, "perturb compact");
        let buffers =
            [&uniform, mem.buffer(self.specs.buf), mem.buffer(self.list.images.buf), mem.buffer(self.list.grid.buf)];
        Ok(vec![mem.gpu.dispatch(&COMPACT, &[], &buffers, [1, 1, 1])?])
    }
}

/// Fill `specs` for a batch from the schedule buffer, by one of its draws.
#[derive(Clone, Debug)]
pub struct ScheduleSpecs {
    pub schedule: View,
    pub specs: View,
    pub batch: usize,
    pub draw: Draw,
}

impl ScheduleSpecs {
    pub fn op(self) -> Op {
        Op::Schedule(self)
    }
}

impl OpImpl for ScheduleSpecs {
    fn extents(&self) -> Vec<(View, usize)> {
        vec![(self.schedule, SCHEDULE_WORDS), (self.specs, self.batch * SPEC_WORDS)]
    }

    fn run_cpu(&self, mem: &CpuMemory) {
        let words: [u32; SCHEDULE_WORDS] =
            mem.u32(self.schedule.buf)[self.schedule.offset..][..SCHEDULE_WORDS].try_into().expect("extent checked");
        let (schedule, epoch, step, batch) = Schedule::from_words(&words);
        let specs = schedule.specs(epoch, step, batch, self.draw);
        let mut out = mem.u32_mut(self.specs.buf);
        out[self.specs.offset..self.specs.offset + self.batch * SPEC_WORDS]
            .copy_from_slice(&Spec::words(&specs[..self.batch]));
    }

    fn compile_gpu(&self, mem: &GpuMemory) -> Result<Vec<Dispatch>> {
        if self.schedule.offset != 0 || self.specs.offset != 0 {
            return Err(crate::Error::invalid("schedule buffers must start at offset 0"));
        }
        let groups = linear_groups(self.batch)?;
        let draw = mem.gpu.uniform(&self.draw.words(), "schedule draw");
        Ok(vec![mem.gpu.dispatch(
            &SCHEDULE,
            &[("WG", crate::ops::LINEAR_WG as f64)],
            &[&draw, mem.buffer(self.schedule.buf), mem.buffer(self.specs.buf)],
            groups,
        )?])
    }
}

/// Perturb same-sized HWC RGB u8 images, each by its spec, in one batch on `backend`.
pub fn apply(
    backend: &mut crate::ops::Backend,
    height: usize,
    width: usize,
    images: &[&[u8]],
    specs: &[Spec],
) -> Result<Vec<Vec<u8>>> {
    let n = images.len();
    if n != specs.len() || images.iter().any(|i| i.len() != height * width * 3) {
        return Err(crate::Error::invalid("apply: one spec per image, all images height x width x 3"));
    }
    let values = height * width * 3;
    let src = backend.alloc(n * image_words(height, width), crate::ops::DType::U32, "perturb source")?;
    let spec_buf = backend.alloc(n * SPEC_WORDS, crate::ops::DType::U32, "perturb specs")?;
    let bytes = backend.alloc(n * values, crate::ops::DType::U32, "perturb result")?;
    backend.write_u32(src, 0, &pack_images(images))?;
    backend.write_u32(spec_buf, 0, &Spec::words(specs))?;
    let op = Perturb {
        batch: n,
        height,
        width,
        specs: View::whole(spec_buf),
        source: View::whole(src),
        unpacked_source: false,
        only: None,
        network: None,
        bytes: Some(View::whole(bytes)),
        clean: None,
    };
    backend.execute(&[op.op()])?;
    let out = backend.read_u32(bytes)?;
    for id in [src, spec_buf, bytes] {
        backend.free(id);
    }
    Ok(out.chunks_exact(values).map(|c| c.iter().map(|&v| v as u8).collect()).collect())
}
