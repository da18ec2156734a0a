//! Gather a batch of packed images from a chunked, resident data set by index, each mirrored
//! left-right where its batch position's flag says so (the input stage's `--flip`).

use crate::error::Result;
use crate::gpu::{Access, Dispatch, Kernel};
use crate::ops::{BufId, CpuMemory, GpuMemory, Op, OpImpl, View, linear_groups, shaders, u32_of};

const R: Access = Access::Read;

pub static GATHER: Kernel = Kernel {
    name: "gather",
    sources: &[shaders::INDEX, shaders::wgsl!("augment/gather.wgsl")],
    entry: "gather",
    // The indices, the mirror flags and the chunk, then the batch.
    bindings: &[Access::Uniform(size_of::<Params>() as u64), R, R, R, Access::ReadWrite],
};
pub static KERNELS: [&Kernel; 1] = [&GATHER];

/// One buffer of the data set: images `first .. first + images`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Chunk {
    pub buf: BufId,
    pub first: usize,
    pub images: usize,
}

/// `out[b] = image indices[b]` for each of `batch` positions (u32 words, packed u8 HWC RGB
/// images of `width` pixels a row), mirrored left-right where `mirrored[b]` is not 0.
#[derive(Clone, Debug)]
pub struct Gather {
    pub chunks: Vec<Chunk>,
    pub image_words: usize,
    /// Bytes of an image (its last word padded with zeros).
    pub image_bytes: usize,
    pub width: usize,
    pub indices: View,
    pub mirrored: View,
    pub out: View,
    pub batch: usize,
}

impl Gather {
    pub fn op(self) -> Op {
        Op::Gather(self)
    }
}

#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct Params {
    count: u32,
    image_words: u32,
    first: u32,
    images: u32,
    width: u32,
    image_bytes: u32,
    _pad: [u32; 2],
}

/// Image `words` (packed bytes) mirrored left-right into `dst`: pixel (y, x) from pixel
/// (y, width - 1 - x).
fn mirror_into(words: &[u32], width: usize, image_bytes: usize, dst: &mut [u32]) {
    let byte = |s: usize| (words[s / 4] >> ((s % 4) * 8)) & 0xff;
    for (w, out) in dst.iter_mut().enumerate() {
        *out = (0..4).fold(0, |word, k| {
            let t = w * 4 + k;
            if t >= image_bytes {
                return word;
            }
            let (pixel, channel) = (t / 3, t % 3);
            let (y, x) = (pixel / width, pixel % width);
            word | byte((y * width + width - 1 - x) * 3 + channel) << (k * 8)
        });
    }
}

impl OpImpl for Gather {
    fn extents(&self) -> Vec<(View, usize)> {
        let mut e =
            vec![(self.indices, self.batch), (self.mirrored, self.batch), (self.out, self.batch * self.image_words)];
        e.extend(self.chunks.iter().map(|c| (View::whole(c.buf), c.images * self.image_words)));
        e
    }

    fn run_cpu(&self, mem: &CpuMemory) {
        let indices = mem.u32(self.indices.buf)[self.indices.offset..][..self.batch].to_vec();
        let mirrored = mem.u32(self.mirrored.buf)[self.mirrored.offset..][..self.batch].to_vec();
        let w = self.image_words;
        let mut out = mem.u32_mut(self.out.buf);
        for (b, &index) in indices.iter().enumerate() {
            let index = index as usize;
            if let Some(c) = self.chunks.iter().find(|c| (c.first..c.first + c.images).contains(&index)) {
                let src = mem.u32(c.buf);
                let image = &src[(index - c.first) * w..][..w];
                let dst = &mut out[self.out.offset + b * w..][..w];
                if mirrored[b] == 0 {
                    dst.copy_from_slice(image);
                } else {
                    mirror_into(image, self.width, self.image_bytes, dst);
                }
            }
        }
    }

    fn compile_gpu(&self, mem: &GpuMemory) -> Result<Vec<Dispatch>> {
        if self.indices.offset != 0 || self.mirrored.offset != 0 || self.out.offset != 0 {
            return Err(crate::Error::invalid("gather buffers must start at offset 0"));
        }
        let groups = linear_groups(self.batch * self.image_words)?;
        self.chunks
            .iter()
            .map(|c| {
                let params = Params {
                    count: u32_of(self.batch, "batch")?,
                    image_words: u32_of(self.image_words, "image size")?,
                    first: u32_of(c.first, "image index")?,
                    images: u32_of(c.images, "chunk size")?,
                    width: u32_of(self.width, "image width")?,
                    image_bytes: u32_of(self.image_bytes, "image size")?,
                    _pad: [0; 2],
                };
                let uniform = mem.gpu.uniform(&params, "gather");
                let (indices, mirrored) = (mem.buffer(self.indices.buf), mem.buffer(self.mirrored.buf));
                let buffers = [&uniform, indices, mirrored, mem.buffer(c.buf), mem.buffer(self.out.buf)];
                mem.gpu.dispatch(&GATHER, &[], &buffers, groups)
            })
            .collect()
    }
}
