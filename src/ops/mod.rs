//! Ops: each pairs a WGSL kernel with a plain-Rust CPU reference, side by side in its module.
//!
//! Code above this layer describes work as a list of [`Op`] values over buffers named by
//! [`BufId`]. A [`Backend`] owns the buffers and runs such a list: the CPU backend interprets it
//! with the reference loops on every run; the GPU backend compiles it once into dispatches
//! ([`Program`]) and replays them, so shapes, pipelines and bind groups are fixed up front.

pub mod activation;
pub mod adam;
pub mod advbn;
pub mod attack;
pub mod augmax;
pub mod augmix;
pub mod batchnorm;
pub mod consistency;
pub mod conv;
pub mod corrupt;
pub mod elementwise;
pub mod fuse;
pub mod gather;
pub mod linear;
pub mod loss;
pub mod loss_scale;
pub mod matmul;
pub mod maxup;
pub mod perturb;
pub mod pool;
pub mod reduce;
pub mod tuning;

use std::cell::RefCell;
use std::collections::HashMap;
use std::sync::Arc;

use crate::error::{Error, Result};
use crate::gpu::{Dispatch, Gpu, Kernel};

/// A buffer owned by a [`Backend`].
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct BufId(pub usize);

/// A tensor inside a buffer: its elements start `offset` elements in. Parameters live in one
/// flat buffer, so most tensors are views at an offset.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct View {
    pub buf: BufId,
    pub offset: usize,
}

impl View {
    pub fn whole(buf: BufId) -> View {
        View { buf, offset: 0 }
    }
    pub fn at(buf: BufId, offset: usize) -> View {
        View { buf, offset }
    }
}

/// One unit of work. Every variant is implemented on both backends.
#[derive(Clone, Debug)]
pub enum Op {
    Elementwise(elementwise::Elementwise),
    Activation(activation::Activation),
    Matmul(matmul::Matmul),
    SumAxis(reduce::SumAxis),
    Conv(conv::ConvOp),
    Loss(loss::Loss),
    Adam(adam::Adam),
    LossScale(loss_scale::LossScale),
    Perturb(perturb::Perturb),
    Schedule(perturb::ScheduleSpecs),
    CompactImages(perturb::CompactImages),
    Gather(gather::Gather),
    Attack(attack::Attack),
    SelectWorst(maxup::SelectWorst),
    MixWeights(augmix::MixWeights),
    Mix(augmix::Mix),
    Consistency(consistency::Consistency),
    WorstView(consistency::WorstView),
    AugMaxStart(augmax::AugMaxStart),
    AugMaxAscend(augmax::AugMaxAscend),
    FusePlan(fuse::FusePlan),
    FuseImages(fuse::FuseImages),
    Corrupt(corrupt::Corrupt),
    BatchNorm(batchnorm::BatchNormOp),
    Pool(pool::PoolOp),
    FeatureShift(advbn::ShiftOp),
}

/// What each op family provides: the extents it touches (validated before running), its CPU
/// reference and its GPU launcher.
pub trait OpImpl {
    /// Every (view, element count) the op reads or writes.
    fn extents(&self) -> Vec<(View, usize)>;
    fn run_cpu(&self, mem: &CpuMemory);
    fn compile_gpu(&self, mem: &GpuMemory) -> Result<Vec<Dispatch>>;
}

impl Op {
    fn imp(&self) -> &dyn OpImpl {
        match self {
            Op::Elementwise(op) => op,
            Op::Activation(op) => op,
            Op::Matmul(op) => op,
            Op::SumAxis(op) => op,
            Op::Conv(op) => op,
            Op::Loss(op) => op,
            Op::Adam(op) => op,
            Op::LossScale(op) => op,
            Op::Perturb(op) => op,
            Op::Schedule(op) => op,
            Op::CompactImages(op) => op,
            Op::Gather(op) => op,
            Op::Attack(op) => op,
            Op::SelectWorst(op) => op,
            Op::MixWeights(op) => op,
            Op::Mix(op) => op,
            Op::Consistency(op) => op,
            Op::WorstView(op) => op,
            Op::AugMaxStart(op) => op,
            Op::AugMaxAscend(op) => op,
            Op::FusePlan(op) => op,
            Op::FuseImages(op) => op,
            Op::Corrupt(op) => op,
            Op::BatchNorm(op) => op,
            Op::Pool(op) => op,
            Op::FeatureShift(op) => op,
        }
    }
}

/// Every kernel the crate launches, for validation and for warming the pipeline cache.
pub fn all_kernels() -> Vec<&'static Kernel> {
    let mut kernels = Vec::new();
    kernels.extend(elementwise::KERNELS);
    kernels.extend(activation::KERNELS);
    kernels.extend(matmul::KERNELS);
    kernels.extend(reduce::KERNELS);
    kernels.extend(conv::KERNELS);
    kernels.extend(loss::KERNELS);
    kernels.extend(adam::KERNELS);
    kernels.extend(loss_scale::KERNELS);
    kernels.extend(perturb::KERNELS);
    kernels.extend(gather::KERNELS);
    kernels.extend(attack::KERNELS);
    kernels.extend(maxup::KERNELS);
    kernels.extend(augmix::KERNELS);
    kernels.extend(consistency::KERNELS);
    kernels.extend(augmax::KERNELS);
    kernels.extend(fuse::KERNELS);
    kernels.extend(corrupt::KERNELS);
    kernels.extend(batchnorm::KERNELS);
    kernels.extend(pool::KERNELS);
    kernels.extend(advbn::KERNELS);
    kernels
}

/// Every WGSL file, by path under `shaders/`, and its text (for the naga test).
pub fn all_shader_files() -> Vec<(&'static str, &'static str)> {
    vec![
        ("lib/index.wgsl", shaders::INDEX),
        ("elementwise.wgsl", shaders::ELEMENTWISE),
        ("lib/activate.wgsl", shaders::ACTIVATE),
        ("activation.wgsl", shaders::ACTIVATION),
        ("lib/gemm.wgsl", shaders::GEMM),
        ("matmul.wgsl", shaders::MATMUL),
        ("reduce.wgsl", shaders::REDUCE),
        ("lib/conv.wgsl", shaders::CONV),
        ("conv_forward.wgsl", shaders::CONV_FORWARD),
        ("conv_backward_input.wgsl", shaders::CONV_BACKWARD_INPUT),
        ("conv_backward_weight.wgsl", shaders::CONV_BACKWARD_WEIGHT),
        ("loss.wgsl", shaders::LOSS),
        ("adam.wgsl", shaders::ADAM),
        ("lib/loss_scale.wgsl", shaders::LOSS_SEED_SCALE),
        ("loss_scale.wgsl", shaders::LOSS_SCALE),
        ("lib/rng.wgsl", shaders::RNG),
        ("lib/colour.wgsl", shaders::COLOUR),
        ("lib/perturb.wgsl", shaders::PERTURB),
        ("lib/schedule.wgsl", shaders::SCHEDULE),
        ("lib/tile.wgsl", shaders::TILE),
        ("perturb_compact.wgsl", shaders::PERTURB_COMPACT),
        ("perturb_colour.wgsl", shaders::PERTURB_COLOUR),
        ("perturb_blur.wgsl", shaders::PERTURB_BLUR),
        ("perturb_finish.wgsl", shaders::PERTURB_FINISH),
        ("perturb_schedule.wgsl", shaders::PERTURB_SCHEDULE),
        ("gather.wgsl", shaders::GATHER),
        ("attack.wgsl", shaders::ATTACK),
        ("maxup.wgsl", shaders::MAXUP),
        ("augmix_weights.wgsl", shaders::AUGMIX_WEIGHTS),
        ("augmix_mix.wgsl", shaders::AUGMIX_MIX),
        ("consistency.wgsl", shaders::CONSISTENCY),
        ("lib/augmax.wgsl", shaders::AUGMAX),
        ("augmax_start.wgsl", shaders::AUGMAX_START),
        ("augmax_ascend.wgsl", shaders::AUGMAX_ASCEND),
        ("fuse_plan.wgsl", shaders::FUSE_PLAN),
        ("fuse_images.wgsl", shaders::FUSE_IMAGES),
        ("lib/channels.wgsl", shaders::CHANNELS),
        ("batchnorm.wgsl", shaders::BATCHNORM),
        ("pool.wgsl", shaders::POOL),
        ("advbn.wgsl", shaders::ADVBN),
        ("lib/unseen.wgsl", shaders::UNSEEN),
        ("unseen_jpeg.wgsl", shaders::UNSEEN_JPEG),
        ("unseen_pixelate.wgsl", shaders::UNSEEN_PIXELATE),
        ("unseen_fog.wgsl", shaders::UNSEEN_FOG),
        ("unseen_frost.wgsl", shaders::UNSEEN_FROST),
        ("unseen_snow.wgsl", shaders::UNSEEN_SNOW),
        ("unseen_motion.wgsl", shaders::UNSEEN_MOTION),
        ("unseen_zoom.wgsl", shaders::UNSEEN_ZOOM),
        ("unseen_rain.wgsl", shaders::UNSEEN_RAIN),
    ]
}

/// The WGSL sources, embedded at build time.
pub mod shaders {
    pub const INDEX: &str = include_str!("../../shaders/lib/index.wgsl");
    pub const ELEMENTWISE: &str = include_str!("../../shaders/elementwise.wgsl");
    pub const ACTIVATE: &str = include_str!("../../shaders/lib/activate.wgsl");
    pub const ACTIVATION: &str = include_str!("../../shaders/activation.wgsl");
    pub const GEMM: &str = include_str!("../../shaders/lib/gemm.wgsl");
    pub const MATMUL: &str = include_str!("../../shaders/matmul.wgsl");
    pub const REDUCE: &str = include_str!("../../shaders/reduce.wgsl");
    pub const CONV: &str = include_str!("../../shaders/lib/conv.wgsl");
    pub const CONV_FORWARD: &str = include_str!("../../shaders/conv_forward.wgsl");
    pub const CONV_BACKWARD_INPUT: &str = include_str!("../../shaders/conv_backward_input.wgsl");
    pub const CONV_BACKWARD_WEIGHT: &str = include_str!("../../shaders/conv_backward_weight.wgsl");
    pub const LOSS: &str = include_str!("../../shaders/loss.wgsl");
    pub const ADAM: &str = include_str!("../../shaders/adam.wgsl");
    pub const LOSS_SEED_SCALE: &str = include_str!("../../shaders/lib/loss_scale.wgsl");
    pub const LOSS_SCALE: &str = include_str!("../../shaders/loss_scale.wgsl");
    pub const RNG: &str = include_str!("../../shaders/lib/rng.wgsl");
    pub const COLOUR: &str = include_str!("../../shaders/lib/colour.wgsl");
    pub const PERTURB: &str = include_str!("../../shaders/lib/perturb.wgsl");
    pub const SCHEDULE: &str = include_str!("../../shaders/lib/schedule.wgsl");
    pub const TILE: &str = include_str!("../../shaders/lib/tile.wgsl");
    pub const PERTURB_COMPACT: &str = include_str!("../../shaders/perturb_compact.wgsl");
    pub const PERTURB_COLOUR: &str = include_str!("../../shaders/perturb_colour.wgsl");
    pub const PERTURB_BLUR: &str = include_str!("../../shaders/perturb_blur.wgsl");
    pub const PERTURB_FINISH: &str = include_str!("../../shaders/perturb_finish.wgsl");
    pub const PERTURB_SCHEDULE: &str = include_str!("../../shaders/perturb_schedule.wgsl");
    pub const GATHER: &str = include_str!("../../shaders/gather.wgsl");
    pub const ATTACK: &str = include_str!("../../shaders/attack.wgsl");
    pub const MAXUP: &str = include_str!("../../shaders/maxup.wgsl");
    pub const AUGMIX_WEIGHTS: &str = include_str!("../../shaders/augmix_weights.wgsl");
    pub const AUGMIX_MIX: &str = include_str!("../../shaders/augmix_mix.wgsl");
    pub const CONSISTENCY: &str = include_str!("../../shaders/consistency.wgsl");
    pub const AUGMAX: &str = include_str!("../../shaders/lib/augmax.wgsl");
    pub const AUGMAX_START: &str = include_str!("../../shaders/augmax_start.wgsl");
    pub const AUGMAX_ASCEND: &str = include_str!("../../shaders/augmax_ascend.wgsl");
    pub const FUSE_PLAN: &str = include_str!("../../shaders/fuse_plan.wgsl");
    pub const FUSE_IMAGES: &str = include_str!("../../shaders/fuse_images.wgsl");
    pub const CHANNELS: &str = include_str!("../../shaders/lib/channels.wgsl");
    pub const BATCHNORM: &str = include_str!("../../shaders/batchnorm.wgsl");
    pub const POOL: &str = include_str!("../../shaders/pool.wgsl");
    pub const ADVBN: &str = include_str!("../../shaders/advbn.wgsl");
    pub const UNSEEN: &str = include_str!("../../shaders/lib/unseen.wgsl");
    pub const UNSEEN_JPEG: &str = include_str!("../../shaders/unseen_jpeg.wgsl");
    pub const UNSEEN_PIXELATE: &str = include_str!("../../shaders/unseen_pixelate.wgsl");
    pub const UNSEEN_FOG: &str = include_str!("../../shaders/unseen_fog.wgsl");
    pub const UNSEEN_FROST: &str = include_str!("../../shaders/unseen_frost.wgsl");
    pub const UNSEEN_SNOW: &str = include_str!("../../shaders/unseen_snow.wgsl");
    pub const UNSEEN_MOTION: &str = include_str!("../../shaders/unseen_motion.wgsl");
    pub const UNSEEN_ZOOM: &str = include_str!("../../shaders/unseen_zoom.wgsl");
    pub const UNSEEN_RAIN: &str = include_str!("../../shaders/unseen_rain.wgsl");
}

/// Element type of a buffer.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum DType {
    F32,
    U32,
    /// Half-precision floats (activations under `--precision f16`): ops compute in f32 and
    /// round to f16 when they store. Read and written from the host as f32.
    F16,
}

/// Host storage of the CPU backend.
#[derive(Clone, Debug)]
pub enum HostData {
    F32(Vec<f32>),
    U32(Vec<u32>),
    /// f32 values that are all f16 values: the reference rounds every element an op touched
    /// in such a buffer after the op ran, where the GPU rounds at its store.
    F16(Vec<f32>),
}

impl HostData {
    fn len(&self) -> usize {
        match self {
            HostData::F32(v) | HostData::F16(v) => v.len(),
            HostData::U32(v) => v.len(),
        }
    }

    fn dtype(&self) -> DType {
        match self {
            HostData::F32(_) => DType::F32,
            HostData::U32(_) => DType::U32,
            HostData::F16(_) => DType::F16,
        }
    }
}

/// `v` rounded to the nearest f16 (ties to even), as an f32.
pub fn round_to_f16(v: f32) -> f32 {
    half::f16::from_f32(v).to_f32()
}

/// The CPU backend's buffers. Ops borrow inputs shared and outputs exclusively; an op never
/// names the same buffer as both an input and its output unless it reads and writes it in
/// place (axpy, accumulating backward ops).
#[derive(Default)]
pub struct CpuMemory {
    bufs: Vec<RefCell<HostData>>,
}

impl CpuMemory {
    /// An f32 or f16 buffer's values.
    pub fn f32(&self, id: BufId) -> std::cell::Ref<'_, [f32]> {
        std::cell::Ref::map(self.bufs[id.0].borrow(), |d| match d {
            HostData::F32(v) | HostData::F16(v) => v.as_slice(),
            HostData::U32(_) => panic!("buffer {} holds u32, not f32", id.0),
        })
    }
    pub fn f32_mut(&self, id: BufId) -> std::cell::RefMut<'_, [f32]> {
        std::cell::RefMut::map(self.bufs[id.0].borrow_mut(), |d| match d {
            HostData::F32(v) | HostData::F16(v) => v.as_mut_slice(),
            HostData::U32(_) => panic!("buffer {} holds u32, not f32", id.0),
        })
    }
    pub fn u32_mut(&self, id: BufId) -> std::cell::RefMut<'_, [u32]> {
        std::cell::RefMut::map(self.bufs[id.0].borrow_mut(), |d| match d {
            HostData::U32(v) => v.as_mut_slice(),
            _ => panic!("buffer {} holds floats, not u32", id.0),
        })
    }
    pub fn u32(&self, id: BufId) -> std::cell::Ref<'_, [u32]> {
        std::cell::Ref::map(self.bufs[id.0].borrow(), |d| match d {
            HostData::U32(v) => v.as_slice(),
            _ => panic!("buffer {} holds floats, not u32", id.0),
        })
    }

    /// Round to f16 what an op touched in buffers of halves (its stores, as the GPU's).
    fn round_halves(&self, extents: &[(View, usize)]) {
        for &(view, count) in extents {
            if let HostData::F16(v) = &mut *self.bufs[view.buf.0].borrow_mut() {
                v[view.offset..view.offset + count].iter_mut().for_each(|x| *x = round_to_f16(*x));
            }
        }
    }
}

/// The GPU backend's buffers plus 4-byte dummies bound where a kernel has an unused binding:
/// one for outputs and one for inputs (a dispatch may not use one buffer both ways).
pub struct GpuMemory {
    pub gpu: Arc<Gpu>,
    bufs: Vec<(wgpu::Buffer, DType, usize)>,
    dummy: wgpu::Buffer,
    dummy_input: wgpu::Buffer,
    scratch: ScratchPool,
}

/// Ops' scratch buffers by role and size (see [`GpuMemory::scratch`]).
type ScratchPool = Arc<std::sync::Mutex<HashMap<(&'static str, u64), wgpu::Buffer>>>;

impl GpuMemory {
    pub fn buffer(&self, id: BufId) -> &wgpu::Buffer {
        &self.bufs[id.0].0
    }
    /// For an unused output (or read-write) binding.
    pub fn dummy(&self) -> &wgpu::Buffer {
        &self.dummy
    }
    /// For an unused read-only binding.
    pub fn dummy_input(&self) -> &wgpu::Buffer {
        &self.dummy_input
    }

    /// A buffer of `bytes` for an op's intermediate results, shared with every other op of any
    /// program on this memory that asks for the same `role` and size. That is safe because an
    /// op's scratch holds nothing once its last dispatch has run, and dispatches run one after
    /// another on one queue; without it a program of many like ops (AugMix: 19 perturbations,
    /// two batch-sized temporaries each) held one set per op.
    pub fn scratch(&self, bytes: u64, role: &'static str) -> Result<wgpu::Buffer> {
        let mut pool = self.scratch.lock().unwrap_or_else(|e| e.into_inner());
        if let Some(buffer) = pool.get(&(role, bytes)) {
            return Ok(buffer.clone());
        }
        let buffer = self.gpu.storage(bytes, role)?;
        pool.insert((role, bytes), buffer.clone());
        Ok(buffer)
    }

    /// A memory whose buffers named in `extents` are fresh ones as large as those views reach
    /// (the rest stand in with the dummy): an op compiled against it runs without touching the
    /// real data (a tiling trial). Also the bytes it allocated.
    fn scratch_copy(&self, extents: &[(View, usize)]) -> Result<(GpuMemory, u64)> {
        let mut reach: HashMap<usize, usize> = HashMap::new();
        for (view, len) in extents {
            let end = reach.entry(view.buf.0).or_default();
            *end = (*end).max(view.offset + len);
        }
        let mut bufs: Vec<_> = self.bufs.iter().map(|&(_, dtype, len)| (self.dummy.clone(), dtype, len)).collect();
        let mut bytes = 0;
        for (&id, &elements) in &reach {
            let buffer = alloc_gpu(&self.gpu, elements.max(1), bufs[id].1, "tiling trial")?;
            bytes += buffer.size();
            bufs[id].0 = buffer;
        }
        let copy = GpuMemory {
            gpu: self.gpu.clone(),
            bufs,
            dummy: self.dummy.clone(),
            dummy_input: self.dummy_input.clone(),
            scratch: self.scratch.clone(),
        };
        Ok((copy, bytes))
    }
}

impl Drop for GpuMemory {
    fn drop(&mut self) {
        let halves = self.bufs.iter().filter(|(_, dtype, _)| *dtype == DType::F16).map(|(b, _, _)| b);
        self.gpu.forget_halves(halves);
    }
}

/// A zero-filled GPU buffer of `len` elements of `dtype`.
fn alloc_gpu(gpu: &Gpu, len: usize, dtype: DType, label: &str) -> Result<wgpu::Buffer> {
    match dtype {
        DType::F16 => gpu.storage_f16(len as u64, label),
        DType::F32 | DType::U32 => gpu.storage(len as u64 * 4, label),
    }
}

/// Where ops run.
pub enum Backend {
    Cpu(CpuMemory),
    Gpu(GpuMemory),
}

/// A compiled op list, ready to run on the backend that compiled it.
pub enum Program {
    Cpu(Vec<Op>),
    Gpu(Vec<Dispatch>),
}

impl Program {
    pub fn dispatches(&self) -> Vec<&Dispatch> {
        match self {
            Program::Cpu(_) => Vec::new(),
            Program::Gpu(d) => d.iter().collect(),
        }
    }
}

impl Backend {
    pub fn cpu() -> Backend {
        Backend::Cpu(CpuMemory::default())
    }

    pub fn gpu(gpu: Arc<Gpu>) -> Result<Backend> {
        let dummy = gpu.storage(4, "dummy")?;
        let dummy_input = gpu.storage(4, "dummy input")?;
        Ok(Backend::Gpu(GpuMemory { gpu, bufs: Vec::new(), dummy, dummy_input, scratch: ScratchPool::default() }))
    }

    pub fn name(&self) -> String {
        match self {
            Backend::Cpu(_) => "cpu (reference)".to_string(),
            Backend::Gpu(m) => format!("gpu ({}, {})", m.gpu.summary.name, m.gpu.summary.backend),
        }
    }

    pub fn is_gpu(&self) -> bool {
        matches!(self, Backend::Gpu(_))
    }

    /// Bytes of storage created on this backend's device so far (GPU only).
    pub fn gpu_storage_bytes(&self) -> Option<u64> {
        match self {
            Backend::Cpu(_) => None,
            Backend::Gpu(m) => Some(m.gpu.storage_bytes()),
        }
    }

    /// A zero-filled buffer of `len` elements.
    pub fn alloc(&mut self, len: usize, dtype: DType, label: &str) -> Result<BufId> {
        match self {
            Backend::Cpu(m) => {
                m.bufs.push(RefCell::new(match dtype {
                    DType::F32 => HostData::F32(vec![0.0; len]),
                    DType::U32 => HostData::U32(vec![0; len]),
                    DType::F16 => HostData::F16(vec![0.0; len]),
                }));
                Ok(BufId(m.bufs.len() - 1))
            }
            Backend::Gpu(m) => {
                let buffer = alloc_gpu(&m.gpu, len, dtype, label)?;
                m.bufs.push((buffer, dtype, len));
                Ok(BufId(m.bufs.len() - 1))
            }
        }
    }

    /// Whether buffers of halves ([`DType::F16`]) can be made here: always on the CPU
    /// reference, where the adapter has `SHADER_F16` on a GPU.
    pub fn has_f16(&self) -> bool {
        match self {
            Backend::Cpu(_) => true,
            Backend::Gpu(m) => m.gpu.has_f16(),
        }
    }

    /// The element type of buffer `id`.
    pub fn dtype(&self, id: BufId) -> DType {
        match self {
            Backend::Cpu(m) => m.bufs[id.0].borrow().dtype(),
            Backend::Gpu(m) => m.bufs[id.0].1,
        }
    }

    /// The most bytes one storage binding may hold (`None` on the CPU: no limit).
    pub fn max_binding_bytes(&self) -> Option<u64> {
        match self {
            Backend::Cpu(_) => None,
            Backend::Gpu(m) => Some(m.gpu.limits().max_storage_buffer_binding_size),
        }
    }

    /// Whether a layer with a fused activation should scale its output gradient by the
    /// derivative in a pass of its own before its GEMMs read it, rather than inside every load:
    /// so on register-blocked GEMMs (CPU drivers), where each operand element is loaded once per
    /// use and the derivative with it (lavapipe, PilotNet AutoJoin at batch 128: 5.4 s a step
    /// through the loads, 4.4 s with the passes); not where GEMMs stage tiles (a GPU).
    pub fn prefers_derivative_passes(&self) -> bool {
        match self {
            Backend::Cpu(_) => false,
            Backend::Gpu(m) => m.gpu.tiling_mode() == crate::gpu::TilingMode::Registers,
        }
    }

    /// Release a buffer's memory. The id stays reserved and holds nothing: an op that names it
    /// is refused when compiled.
    pub fn free(&mut self, id: BufId) {
        match self {
            Backend::Cpu(m) => {
                let mut data = m.bufs[id.0].borrow_mut();
                *data = match &*data {
                    HostData::F32(_) => HostData::F32(Vec::new()),
                    HostData::U32(_) => HostData::U32(Vec::new()),
                    HostData::F16(_) => HostData::F16(Vec::new()),
                };
            }
            Backend::Gpu(m) => {
                let (buffer, _, len) = &mut m.bufs[id.0];
                buffer.destroy();
                *len = 0;
            }
        }
    }

    pub fn len(&self, id: BufId) -> usize {
        match self {
            Backend::Cpu(m) => m.bufs[id.0].borrow().len(),
            Backend::Gpu(m) => m.bufs[id.0].2,
        }
    }

    /// Check that `count` elements at `offset` fit buffer `id` and that it holds `dtype` (f32
    /// data also goes to and from buffers of halves).
    fn check_write(&self, id: BufId, offset: usize, count: usize, dtype: DType) -> Result<()> {
        let len = self.len(id);
        let actual = match self.dtype(id) {
            DType::F16 if dtype == DType::F32 => DType::F32,
            other => other,
        };
        if actual != dtype {
            return Err(Error::invalid(format!("buffer {} holds {actual:?}, not {dtype:?}", id.0)));
        }
        if offset + count > len {
            return Err(Error::invalid(format!(
                "{count} elements at offset {offset} overrun buffer {} of {len}",
                id.0
            )));
        }
        Ok(())
    }

    /// Write f32 values (rounded to f16 into a buffer of halves, which takes writes at even
    /// offsets only: the GPU copies whole 4-byte words).
    pub fn write_f32(&mut self, id: BufId, offset: usize, data: &[f32]) -> Result<()> {
        self.check_write(id, offset, data.len(), DType::F32)?;
        let halves = self.dtype(id) == DType::F16;
        if halves && offset % 2 == 1 {
            return Err(Error::invalid(format!("buffer {} holds halves: writes must start at an even offset", id.0)));
        }
        match self {
            Backend::Cpu(m) => {
                let mut target = m.f32_mut(id);
                let target = &mut target[offset..offset + data.len()];
                target.copy_from_slice(data);
                if halves {
                    target.iter_mut().for_each(|x| *x = round_to_f16(*x));
                }
            }
            Backend::Gpu(m) if halves => {
                let bits: Vec<half::f16> = data.iter().map(|&x| half::f16::from_f32(x)).collect();
                m.gpu.write(&m.bufs[id.0].0, offset as u64 * 2, &bits)
            }
            Backend::Gpu(m) => m.gpu.write(&m.bufs[id.0].0, offset as u64 * 4, data),
        }
        Ok(())
    }

    pub fn write_u32(&mut self, id: BufId, offset: usize, data: &[u32]) -> Result<()> {
        self.check_write(id, offset, data.len(), DType::U32)?;
        match self {
            Backend::Cpu(m) => m.u32_mut(id)[offset..offset + data.len()].copy_from_slice(data),
            Backend::Gpu(m) => m.gpu.write(&m.bufs[id.0].0, offset as u64 * 4, data),
        }
        Ok(())
    }

    /// The whole buffer as f32 (waits for queued GPU work).
    pub fn read_f32(&self, id: BufId) -> Result<Vec<f32>> {
        self.check_write(id, 0, 0, DType::F32)?;
        match self {
            Backend::Cpu(m) => Ok(m.f32(id).to_vec()),
            Backend::Gpu(m) if m.bufs[id.0].1 == DType::F16 => {
                let bits: Vec<half::f16> = m.gpu.read(&m.bufs[id.0].0, m.bufs[id.0].2)?;
                Ok(bits.iter().map(|h| h.to_f32()).collect())
            }
            Backend::Gpu(m) => m.gpu.read(&m.bufs[id.0].0, m.bufs[id.0].2),
        }
    }

    pub fn read_u32(&self, id: BufId) -> Result<Vec<u32>> {
        self.check_write(id, 0, 0, DType::U32)?;
        match self {
            Backend::Cpu(m) => Ok(m.u32(id).to_vec()),
            Backend::Gpu(m) => m.gpu.read(&m.bufs[id.0].0, m.bufs[id.0].2),
        }
    }

    /// Check every op's extents against its buffers, then prepare it for [`Backend::run`].
    pub fn compile(&self, ops: &[Op]) -> Result<Program> {
        for op in ops {
            for (view, count) in op.imp().extents() {
                if view.buf.0 >= self.buffer_count() {
                    return Err(Error::invalid(format!("{op:?} names unknown buffer {}", view.buf.0)));
                }
                let len = self.len(view.buf);
                if view.offset + count > len {
                    return Err(Error::invalid(format!(
                        "{op:?} touches {count} elements at offset {} of buffer {} which holds {len}",
                        view.offset, view.buf.0
                    )));
                }
            }
        }
        match self {
            Backend::Cpu(_) => Ok(Program::Cpu(ops.to_vec())),
            Backend::Gpu(m) => {
                let mut dispatches = Vec::new();
                for op in ops {
                    dispatches.extend(op.imp().compile_gpu(m)?);
                }
                Ok(Program::Gpu(dispatches))
            }
        }
    }

    fn buffer_count(&self) -> usize {
        match self {
            Backend::Cpu(m) => m.bufs.len(),
            Backend::Gpu(m) => m.bufs.len(),
        }
    }

    /// Run a compiled program: on the GPU one compute pass, one submission, no wait.
    pub fn run(&self, program: &Program) -> Result<()> {
        match (self, program) {
            (Backend::Cpu(m), Program::Cpu(ops)) => {
                for op in ops {
                    op.imp().run_cpu(m);
                    m.round_halves(&op.imp().extents());
                }
                Ok(())
            }
            (Backend::Gpu(m), Program::Gpu(dispatches)) => {
                m.gpu.run(&dispatches.iter().collect::<Vec<_>>());
                Ok(())
            }
            _ => Err(Error::invalid("program was compiled for another backend")),
        }
    }

    /// Compile and run in one go (tests, one-off work).
    pub fn execute(&self, ops: &[Op]) -> Result<()> {
        let program = self.compile(ops)?;
        self.run(&program)?;
        self.sync()
    }

    /// Wait for queued work and surface any GPU error.
    pub fn sync(&self) -> Result<()> {
        match self {
            Backend::Cpu(_) => Ok(()),
            Backend::Gpu(m) => m.gpu.wait(),
        }
    }
}

/// Central finite differences of `loss` with respect to every element of `buf`, for gradient
/// checks of backward ops: (loss(v + h) - loss(v - h)) / 2h, element by element.
pub fn numeric_gradient(backend: &mut Backend, buf: BufId, h: f32, loss: &dyn Fn(&Backend) -> f64) -> Result<Vec<f64>> {
    let base = backend.read_f32(buf)?;
    let mut gradient = Vec::with_capacity(base.len());
    for i in 0..base.len() {
        let mut probe = base.clone();
        probe[i] += h;
        backend.write_f32(buf, 0, &probe)?;
        let up = loss(backend);
        probe[i] -= 2.0 * h;
        backend.write_f32(buf, 0, &probe)?;
        let down = loss(backend);
        gradient.push((up - down) / (2.0 * h as f64));
    }
    backend.write_f32(buf, 0, &base)?;
    Ok(gradient)
}

/// Elements per invocation group for 1-D kernels.
pub const LINEAR_WG: u32 = 256;

/// A uniform parameter buffer and the standard 1-D grid for `n` elements.
pub(crate) fn linear_groups(n: usize) -> Result<[u32; 3]> {
    crate::gpu::linear_grid((n as u64).div_ceil(LINEAR_WG as u64))
}

/// The sign as WGSL's `sign` and PyTorch's: 0 at 0.
pub(crate) fn sign(v: f32) -> f32 {
    if v > 0.0 {
        1.0
    } else if v < 0.0 {
        -1.0
    } else {
        0.0
    }
}

/// Offsets and sizes go to kernels as u32.
pub(crate) fn u32_of(v: usize, what: &str) -> Result<u32> {
    u32::try_from(v).map_err(|_| Error::invalid(format!("{what} = {v} exceeds u32")))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn validate(name: &str, source: &str) {
        let module =
            naga::front::wgsl::parse_str(source).unwrap_or_else(|e| panic!("{name}: {}", e.emit_to_string(source)));
        naga::valid::Validator::new(naga::valid::ValidationFlags::all(), naga::valid::Capabilities::all())
            .validate(&module)
            .unwrap_or_else(|e| panic!("{name}: {}", e.emit_to_string(source)));
    }

    /// Every kernel as it is compiled (its snippets concatenated), validated by naga: no device.
    /// Snippets are validated inside the kernels that include them (see the next test).
    #[test]
    fn every_kernel_parses_and_validates() {
        for kernel in all_kernels() {
            validate(&format!("{}::{}", kernel.name, kernel.entry), &kernel.source());
        }
    }

    /// Kernels that take halves, validated with every binding that may hold them holding them.
    #[test]
    fn every_kernel_validates_with_halves_where_it_takes_them() {
        let mut with_halves = 0;
        for kernel in all_kernels() {
            let halves: Vec<bool> = (0..kernel.bindings.len()).map(|i| kernel.takes_halves(i)).collect();
            if halves.iter().any(|&h| h) {
                validate(&format!("{}::{} (f16)", kernel.name, kernel.entry), &kernel.source_with(&halves));
                with_halves += 1;
            }
        }
        // The training step's kernels: convolutions, matmul, activations, elementwise, sums,
        // losses, perturbation, normalisation, pooling.
        assert!(with_halves >= 25, "only {with_halves} kernels take halves");
    }

    /// Each kernel's Rust binding list is its WGSL's: binding i of group 0 exists with the same
    /// address space and access, every global the entry point uses is listed, and each uniform
    /// parameter struct has the byte size the Rust launcher uploads. The per-image `Spec` and
    /// the schedule buffer have the Rust layouts' sizes.
    #[test]
    fn every_kernel_binding_list_and_parameter_struct_match_its_wgsl() {
        use crate::gpu::Access;
        use naga::AddressSpace;
        for kernel in all_kernels() {
            let name = format!("{}::{}", kernel.name, kernel.entry);
            let module = naga::front::wgsl::parse_str(&kernel.source()).unwrap();
            let info =
                naga::valid::Validator::new(naga::valid::ValidationFlags::all(), naga::valid::Capabilities::all())
                    .validate(&module)
                    .unwrap();
            let mut layouter = naga::proc::Layouter::default();
            layouter.update(module.to_ctx()).unwrap();
            let entry = module.entry_points.iter().position(|e| e.name == kernel.entry).unwrap_or_else(|| {
                panic!("{name}: no entry point {}", kernel.entry);
            });
            let uses = info.get_entry_point(entry);
            let mut declared = vec![None; kernel.bindings.len()];
            for (handle, var) in module.global_variables.iter() {
                let Some(binding) = &var.binding else { continue };
                assert_eq!(binding.group, 0, "{name}: {:?} is not in group 0", var.name);
                let slot = binding.binding as usize;
                if slot >= kernel.bindings.len() {
                    assert!(uses[handle].is_empty(), "{name}: binding {slot} ({:?}) is used but not listed", var.name);
                    continue;
                }
                let size = layouter[var.ty].size as u64;
                declared[slot] = Some((var.space, size, var.name.clone()));
            }
            for (slot, (access, wgsl)) in kernel.bindings.iter().zip(&declared).enumerate() {
                let (space, size, var) =
                    wgsl.clone().unwrap_or_else(|| panic!("{name}: binding {slot} is not declared"));
                let matches = match (access, space) {
                    (Access::Uniform(bytes), AddressSpace::Uniform) => {
                        assert_eq!(*bytes, size, "{name}: uniform {var:?} is {size} bytes in WGSL, {bytes} in Rust");
                        true
                    }
                    (Access::Read, AddressSpace::Storage { access }) => !access.contains(naga::StorageAccess::STORE),
                    (Access::ReadWrite, AddressSpace::Storage { access }) => {
                        access.contains(naga::StorageAccess::STORE)
                    }
                    _ => false,
                };
                assert!(matches, "{name}: binding {slot} ({var:?}) is {space:?} in WGSL, {access:?} in Rust");
            }
        }
        let struct_size = |source: &str, wanted: &str| -> u32 {
            let module = naga::front::wgsl::parse_str(source).unwrap();
            let mut layouter = naga::proc::Layouter::default();
            layouter.update(module.to_ctx()).unwrap();
            let (handle, _) =
                module.types.iter().find(|(_, t)| t.name.as_deref() == Some(wanted)).expect("struct declared");
            layouter[handle].size
        };
        let schedule = [shaders::RNG, shaders::PERTURB, shaders::SCHEDULE, shaders::PERTURB_SCHEDULE].concat();
        assert_eq!(struct_size(&schedule, "Spec") as usize, std::mem::size_of::<crate::perturb::Spec>());
        assert_eq!(struct_size(&schedule, "Schedule") as usize, 4 * crate::perturb::SCHEDULE_WORDS);
    }

    /// Each file in `shaders/` is registered, so none escapes validation, and each is used.
    #[test]
    fn every_shader_file_is_registered_and_used() {
        let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("shaders");
        let mut on_disk = Vec::new();
        let mut stack = vec![root.clone()];
        while let Some(dir) = stack.pop() {
            for entry in std::fs::read_dir(&dir).unwrap() {
                let path = entry.unwrap().path();
                if path.is_dir() {
                    stack.push(path);
                } else if path.extension().is_some_and(|e| e == "wgsl") {
                    on_disk.push(path.strip_prefix(&root).unwrap().to_string_lossy().replace('\\', "/"));
                }
            }
        }
        on_disk.sort();
        let mut registered: Vec<String> = all_shader_files().iter().map(|(p, _)| p.to_string()).collect();
        registered.sort();
        assert_eq!(on_disk, registered);
        let kernels = all_kernels();
        for (path, source) in all_shader_files() {
            assert!(kernels.iter().any(|k| k.sources.contains(&source)), "{path} is used by no kernel");
        }
    }
}
