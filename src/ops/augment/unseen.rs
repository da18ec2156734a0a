//! The Unseen corruptions as one op (kernels in `shaders/unseen_*.wgsl`, CPU reference in
//! `crate::perturb::unseen::reference`, catalogue and tables in `crate::perturb::unseen`).
//!
//! One [`Corrupt`] op corrupts a whole batch, each image by its own [`UnseenSpec`]: every
//! corruption's kernels run over the batch and skip the images of other kinds, so a batch may
//! mix corruptions and severities.

use super::perturb::image_words;
use crate::error::Result;
use crate::gpu::{Access, Dispatch, Kernel};
use crate::ops::{CpuMemory, GpuMemory, Op, OpImpl, View, shaders, u32_of};
use crate::perturb::unseen::{self, UNSEEN_SPEC_WORDS, UnseenSpec, reference};

const BINDINGS: &[Access] = &[
    Access::Uniform(size_of::<Shape>() as u64),
    Access::Read,
    Access::Read,
    Access::Read,
    Access::Read,
    Access::Read,
    Access::ReadWrite,
    Access::ReadWrite,
    Access::ReadWrite,
];

macro_rules! unseen_kernel {
    ($name:ident, $file:expr, $entry:literal) => {
        pub static $name: Kernel = Kernel {
            name: $entry,
            sources: &[shaders::RNG, shaders::UNSEEN, $file],
            entry: $entry,
            bindings: BINDINGS,
        };
    };
}
unseen_kernel!(JPEG_BLOCKS, shaders::wgsl!("augment/unseen_jpeg.wgsl"), "jpeg_blocks");
unseen_kernel!(JPEG_COLOUR, shaders::wgsl!("augment/unseen_jpeg.wgsl"), "jpeg_colour");
unseen_kernel!(PIXELATE, shaders::wgsl!("augment/unseen_pixelate.wgsl"), "pixelate");
unseen_kernel!(FOG, shaders::wgsl!("augment/unseen_fog.wgsl"), "fog");
unseen_kernel!(FROST, shaders::wgsl!("augment/unseen_frost.wgsl"), "frost");
unseen_kernel!(SNOW_LAYER, shaders::wgsl!("augment/unseen_snow.wgsl"), "snow_layer");
unseen_kernel!(SNOW, shaders::wgsl!("augment/unseen_snow.wgsl"), "snow");
unseen_kernel!(MOTION_BLUR, shaders::wgsl!("augment/unseen_motion.wgsl"), "motion_blur");
unseen_kernel!(ZOOM_BLUR, shaders::wgsl!("augment/unseen_zoom.wgsl"), "zoom_blur");
unseen_kernel!(RAIN, shaders::wgsl!("augment/unseen_rain.wgsl"), "rain");
pub static KERNELS: [&Kernel; 10] =
    [&JPEG_BLOCKS, &JPEG_COLOUR, &PIXELATE, &FOG, &FROST, &SNOW_LAYER, &SNOW, &MOTION_BLUR, &ZOOM_BLUR, &RAIN];

/// Corrupt `batch` packed u8 images of `height x width` by their specs (images without a kind
/// are left out: their outputs stay as they are). `tables` holds
/// [`unseen::Tables`]`::words` for this size, `fog` each image's fog map (`height * width` f32),
/// `frost` the texels of [`unseen::frost::Textures`]. Outputs (each optional): `network`, f32
/// CHW in [0, 1]; `bytes`, the 8-bit HWC result, one u32 per value.
#[derive(Clone, Debug)]
pub struct Corrupt {
    pub batch: usize,
    pub height: usize,
    pub width: usize,
    pub specs: View,
    pub source: View,
    pub tables: View,
    pub fog: View,
    pub frost: View,
    pub network: Option<View>,
    pub bytes: Option<View>,
}

impl Corrupt {
    pub fn op(self) -> Op {
        Op::Corrupt(self)
    }
    fn values(&self) -> usize {
        self.batch * self.height * self.width * 3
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
    scratch_words: u32,
    _pad: [u32; 2],
}

impl OpImpl for Corrupt {
    fn extents(&self) -> Vec<(View, usize)> {
        let pixels = self.height * self.width;
        let mut e = vec![
            (self.specs, self.batch * UNSEEN_SPEC_WORDS),
            (self.source, self.batch * image_words(self.height, self.width)),
            (self.fog, self.batch * pixels),
        ];
        e.extend(self.network.map(|v| (v, self.values())));
        e.extend(self.bytes.map(|v| (v, self.values())));
        e
    }

    fn run_cpu(&self, mem: &CpuMemory) {
        let (h, w) = (self.height, self.width);
        let (len, words) = (h * w * 3, image_words(h, w));
        let spec_words = &mem.u32(self.specs.buf)[self.specs.offset..][..self.batch * UNSEEN_SPEC_WORDS];
        let specs: Vec<UnseenSpec> = bytemuck::cast_slice(spec_words).to_vec();
        let source = mem.u32(self.source.buf)[self.source.offset..].to_vec();
        let fog = mem.f32(self.fog.buf)[self.fog.offset..].to_vec();
        let frost = mem.u32(self.frost.buf)[self.frost.offset..].to_vec();
        let corrupted: Vec<usize> = (0..specs.len()).filter(|&i| specs[i].corruption().is_some()).collect();
        let outputs = crate::ops::native::map_items(mem, &corrupted, |&image| {
            let src: Vec<u8> =
                source[image * words..(image + 1) * words].iter().flat_map(|v| v.to_le_bytes()).take(len).collect();
            let inputs = reference::Inputs { fog: &fog[image * h * w..(image + 1) * h * w], frost: &frost };
            reference::corrupt(&src, h, w, &specs[image], &inputs)
        });
        for (&image, out) in corrupted.iter().zip(outputs) {
            super::perturb::write_image(mem, (self.network, self.bytes), image, h, w, &out);
        }
    }

    fn compile_gpu(&self, mem: &GpuMemory) -> Result<Vec<Dispatch>> {
        let views = [Some(self.specs), Some(self.source), Some(self.tables), Some(self.fog), Some(self.frost)];
        if views.into_iter().chain([self.network, self.bytes]).flatten().any(|v| v.offset != 0) {
            return Err(crate::Error::invalid("corruption buffers must start at offset 0"));
        }
        let (h, w) = (self.height, self.width);
        let scratch_words = unseen::scratch_words(h, w);
        let shape = Shape {
            batch: u32_of(self.batch, "batch")?,
            height: u32_of(h, "height")?,
            width: u32_of(w, "width")?,
            image_words: u32_of(image_words(h, w), "image size")?,
            flags: self.network.is_some() as u32 | (self.bytes.is_some() as u32) << 1,
            scratch_words: u32_of(scratch_words, "scratch")?,
            _pad: [0; 2],
        };
        let g = &mem.gpu;
        let uniform = g.uniform(&shape, "corrupt shape");
        let scratch = mem.scratch((self.batch * scratch_words * 4) as u64, "corrupt scratch")?;
        let out = |v: Option<View>| v.map_or(mem.dummy(), |v| mem.buffer(v.buf));
        let buffers = [
            &uniform,
            mem.buffer(self.specs.buf),
            mem.buffer(self.source.buf),
            mem.buffer(self.tables.buf),
            mem.buffer(self.fog.buf),
            mem.buffer(self.frost.buf),
            &scratch,
            out(self.network),
            out(self.bytes),
        ];
        let batch = shape.batch;
        let tiles = |rows: usize, cols: usize| -> Result<[u32; 3]> {
            Ok([u32_of(cols.div_ceil(8), "width")?, u32_of(rows.div_ceil(8), "height")?, batch])
        };
        let image = tiles(h, w)?;
        let (layer_rows, layer_cols) = unseen::snow_layer_size(h, w);
        let (ch, cw) = (h.div_ceil(2), w.div_ceil(2));
        let blocks = h.div_ceil(8) * w.div_ceil(8) + 2 * ch.div_ceil(8) * cw.div_ceil(8);
        let passes: [(&Kernel, [u32; 3]); 10] = [
            (&JPEG_BLOCKS, [u32_of(blocks.div_ceil(64), "blocks")?, 1, batch]),
            (&JPEG_COLOUR, image),
            (&PIXELATE, image),
            (&FOG, [1, 1, batch]),
            (&FROST, image),
            (&SNOW_LAYER, tiles(layer_rows, layer_cols)?),
            (&SNOW, image),
            (&MOTION_BLUR, image),
            (&ZOOM_BLUR, image),
            (&RAIN, image),
        ];
        passes.iter().map(|(kernel, grid)| g.dispatch(kernel, &[], &buffers, *grid)).collect()
    }
}

/// Corrupt same-sized HWC RGB u8 images, image i by `cases[i]` (corruption, severity) with its
/// draws keyed from `key`, in one batch on `backend`.
pub fn apply(
    backend: &mut crate::ops::Backend,
    height: usize,
    width: usize,
    images: &[&[u8]],
    cases: &[(unseen::Corruption, u32)],
    key: u32,
    textures: &unseen::frost::Textures,
) -> Result<Vec<Vec<u8>>> {
    let n = images.len();
    if n != cases.len() || images.iter().any(|i| i.len() != height * width * 3) {
        return Err(crate::Error::invalid("apply: one case per image, all images height x width x 3"));
    }
    let tables = unseen::Tables::new(height, width)?;
    textures.check(height, width)?;
    for &(_, severity) in cases {
        unseen::check_severity(severity)?;
    }
    let specs: Vec<UnseenSpec> = cases
        .iter()
        .enumerate()
        .map(|(i, &(c, s))| UnseenSpec::draw(c, s, crate::perturb::rng::pcg_hash(key ^ i as u32), &tables, textures))
        .collect();
    let values = height * width * 3;
    let u32s = crate::ops::DType::U32;
    let bufs = [
        backend.alloc(n * image_words(height, width), u32s, "corrupt source")?,
        backend.alloc(n * UNSEEN_SPEC_WORDS, u32s, "corrupt specs")?,
        backend.alloc(tables.words.len(), u32s, "corrupt tables")?,
        backend.alloc(n * height * width, crate::ops::DType::F32, "fog maps")?,
        backend.alloc(textures.texels.len().max(1), u32s, "frost texels")?,
        backend.alloc(n * values, u32s, "corrupt result")?,
    ];
    let [src, spec_buf, table_buf, fog, frost, bytes] = bufs;
    backend.write_u32(src, 0, &super::perturb::pack_images(images))?;
    backend.write_u32(spec_buf, 0, &UnseenSpec::words(&specs))?;
    backend.write_u32(table_buf, 0, &tables.words)?;
    backend.write_f32(fog, 0, &unseen::fog_maps(&specs, height, width))?;
    backend.write_u32(frost, 0, &textures.texels)?;
    let op = Corrupt {
        batch: n,
        height,
        width,
        specs: View::whole(spec_buf),
        source: View::whole(src),
        tables: View::whole(table_buf),
        fog: View::whole(fog),
        frost: View::whole(frost),
        network: None,
        bytes: Some(View::whole(bytes)),
    };
    backend.execute(&[op.op()])?;
    let out = backend.read_u32(bytes)?;
    for id in bufs {
        backend.free(id);
    }
    Ok(out.chunks_exact(values).map(|c| c.iter().map(|&v| v as u8).collect()).collect())
}
