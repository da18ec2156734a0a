//! Buffers: the ids and views ops name, and the memory each backend keeps them in (host
//! vectors for the CPU reference, wgpu buffers and a scratch pool on the GPU).

use std::cell::RefCell;
use std::collections::HashMap;
use std::sync::Arc;

use crate::error::Result;
use crate::gpu::Gpu;

/// A buffer owned by a [`Backend`](super::Backend).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct BufId(pub usize);

/// A tensor inside a buffer: its elements start `offset` elements in. Parameters live in one
/// flat buffer, so most tensors are views at an offset.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct View {
    pub buf: BufId,
    pub offset: usize,
}

/// Where an op puts a result: `view`, overwritten, or (`accumulate`) added to what is there (a
/// tensor read by several layers sums their gradients; losses may share a slot).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Dest {
    pub view: View,
    pub accumulate: bool,
}

impl View {
    pub fn whole(buf: BufId) -> View {
        View { buf, offset: 0 }
    }
    pub fn at(buf: BufId, offset: usize) -> View {
        View { buf, offset }
    }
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
    pub(super) fn len(&self) -> usize {
        match self {
            HostData::F32(v) | HostData::F16(v) => v.len(),
            HostData::U32(v) => v.len(),
        }
    }

    pub(super) fn dtype(&self) -> DType {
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
    pub(super) bufs: Vec<RefCell<HostData>>,
    /// The native backend's threads; `None` on the reference backend.
    pub(super) threads: Option<Arc<super::native::Threads>>,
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
    pub(super) fn round_halves(&self, extents: &[(View, usize)]) {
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
    pub(super) bufs: Vec<(wgpu::Buffer, DType, usize)>,
    pub(super) dummy: wgpu::Buffer,
    pub(super) dummy_input: wgpu::Buffer,
    pub(super) scratch: ScratchPool,
}

/// Ops' scratch buffers by role and size (see [`GpuMemory::scratch`]).
pub(super) type ScratchPool = Arc<std::sync::Mutex<HashMap<(&'static str, u64), wgpu::Buffer>>>;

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
    pub(crate) fn scratch_copy(&self, extents: &[(View, usize)]) -> Result<(GpuMemory, u64)> {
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
pub(super) fn alloc_gpu(gpu: &Gpu, len: usize, dtype: DType, label: &str) -> Result<wgpu::Buffer> {
    match dtype {
        DType::F16 => gpu.storage_f16(len as u64, label),
        DType::F32 | DType::U32 => gpu.storage(len as u64 * 4, label),
    }
}
