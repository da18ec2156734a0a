//! A backend runs op lists: the CPU one interprets them with the reference loops on every run,
//! the GPU one compiles them once into dispatches and replays them.

use std::cell::RefCell;
use std::sync::Arc;

use super::memory::{CpuMemory, GpuMemory, HostData, ScratchPool, alloc_gpu};
use super::native::Threads;
use super::{BufId, DType, Op, round_to_f16};
use crate::error::{Error, Result};
use crate::gpu::{Dispatch, Gpu};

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
    /// Ops (CPU) or dispatches (GPU) in the program.
    pub fn len(&self) -> usize {
        match self {
            Program::Cpu(ops) => ops.len(),
            Program::Gpu(d) => d.len(),
        }
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    pub fn dispatches(&self) -> Vec<&Dispatch> {
        match self {
            Program::Cpu(_) => Vec::new(),
            Program::Gpu(d) => d.iter().collect(),
        }
    }
}

impl Backend {
    /// The CPU reference: the plain loops every other backend is tested against, one thread.
    pub fn cpu() -> Backend {
        Backend::Cpu(CpuMemory::default())
    }

    /// The native CPU backend: the same buffers, the ops run on `threads` (see [`super::native`]).
    pub fn native(threads: Arc<Threads>) -> Backend {
        Backend::Cpu(CpuMemory { bufs: Vec::new(), threads: Some(threads) })
    }

    /// The native CPU backend's threads.
    pub fn threads(&self) -> Option<Arc<Threads>> {
        match self {
            Backend::Cpu(m) => m.threads.clone(),
            Backend::Gpu(_) => None,
        }
    }

    /// Bytes the CPU backends' buffers hold (0 on a GPU: see [`Backend::gpu_storage_bytes`]).
    pub fn host_buffer_bytes(&self) -> u64 {
        match self {
            Backend::Cpu(m) => m.bufs.iter().map(|b| b.borrow().len() as u64 * 4).sum(),
            Backend::Gpu(_) => 0,
        }
    }

    /// Whether this is the native CPU backend (not the reference, not a GPU).
    pub fn is_native(&self) -> bool {
        matches!(self, Backend::Cpu(m) if m.threads.is_some())
    }

    /// A backend on `gpu`, refused where the device offers less than a kernel needs.
    pub fn gpu(gpu: Arc<Gpu>) -> Result<Backend> {
        super::needs::check(&gpu)?;
        let dummy = gpu.storage(4, "dummy")?;
        let dummy_input = gpu.storage(4, "dummy input")?;
        Ok(Backend::Gpu(GpuMemory { gpu, bufs: Vec::new(), dummy, dummy_input, scratch: ScratchPool::default() }))
    }

    pub fn name(&self) -> String {
        match self {
            Backend::Cpu(CpuMemory { threads: Some(t), .. }) => {
                format!("cpu (native, {})", t.describe())
            }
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

    /// The memory this backend may use and where that figure comes from (see
    /// [`Gpu::memory_budget`]; the CPU reference: the host's free memory).
    pub fn memory_budget(&self) -> Option<(u64, String)> {
        match self {
            Backend::Cpu(_) => crate::host::available_memory().map(|b| (b, "the host memory free".to_string())),
            Backend::Gpu(m) => m.gpu.memory_budget().map(|(b, from)| (b, from.to_string())),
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
    /// The native CPU backend takes the passes too: its GEMMs then read plain operands.
    pub fn prefers_derivative_passes(&self) -> bool {
        match self {
            Backend::Cpu(m) => m.threads.is_some(),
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
                let run_all = || {
                    for op in ops {
                        match m.threads {
                            Some(_) => op.imp().run_native(m),
                            None => op.imp().run_cpu(m),
                        }
                        m.round_halves(&op.imp().extents());
                    }
                };
                match &m.threads {
                    Some(t) => {
                        let on_pool = OnePoolThread(run_all);
                        t.pool.install(move || on_pool.run())
                    }
                    None => run_all(),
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

    /// Each op of a CPU program run alone, in order, with its wall time (`bench step
    /// --profile` on the native backend): where the step's time goes.
    pub fn profile_cpu(&self, program: &Program) -> Result<Vec<(String, f64)>> {
        let Program::Cpu(ops) = program else {
            return Err(Error::invalid("profile_cpu takes a CPU program"));
        };
        let mut rows = Vec::new();
        for op in ops {
            let single = Program::Cpu(vec![op.clone()]);
            let start = std::time::Instant::now();
            self.run(&single)?;
            rows.push((op.label(), start.elapsed().as_secs_f64()));
        }
        Ok(rows)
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

/// The native backend's op loop, sent to one of its pool's threads. The loop holds the CPU
/// memory, whose `RefCell`s are not `Sync`; that is sound here because `install` blocks the
/// calling thread until the loop returns, so exactly one thread touches the cells at a time
/// (the pool's hand-over orders the accesses), and the ops' parallel parts share only slices.
struct OnePoolThread<F>(F);
// SAFETY: see above.
unsafe impl<F> Send for OnePoolThread<F> {}

impl<F: FnOnce()> OnePoolThread<F> {
    /// Taking `self` whole, so a closure that calls this captures the wrapper, not its field.
    fn run(self) {
        (self.0)()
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
