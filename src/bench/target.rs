//! Where a benchmark runs: a GPU timed by its timestamps, or the native CPU backend timed by
//! the wall clock.

use crate::error::{Error, Result};
use crate::graph::Precision;
use crate::ops::Backend;

/// Where a step benchmark runs: a GPU, timed by its timestamps, or the native CPU backend,
/// timed by the wall clock.
pub enum Target {
    Gpu(std::sync::Arc<crate::gpu::Gpu>),
    Native(std::sync::Arc<crate::ops::native::Threads>),
}

impl Target {
    /// The target `device` names (`auto` as `--device auto` chooses; the reference loops are
    /// not a target: they take minutes a step).
    pub fn open(device: crate::device::DeviceChoice) -> Result<Target> {
        use crate::device::DeviceChoice;
        if device == DeviceChoice::Reference {
            return Err(Error::invalid("benchmarks time --device cpu (native), gpu or auto, not the reference loops"));
        }
        if device == DeviceChoice::Gpu {
            return Ok(Target::Gpu(std::sync::Arc::new(crate::gpu::Gpu::new(crate::ops::needs::request)?)));
        }
        Target::of(&device.open()?)
    }

    /// The target a backend runs on.
    pub fn of(backend: &Backend) -> Result<Target> {
        match backend {
            Backend::Gpu(mem) => Ok(Target::Gpu(mem.gpu.clone())),
            Backend::Cpu(_) => match backend.threads() {
                Some(t) => Ok(Target::Native(t)),
                None => Err(Error::invalid("benchmarks time the native CPU backend, not the reference loops")),
            },
        }
    }

    pub fn backend(&self) -> Result<Backend> {
        match self {
            Target::Gpu(gpu) => Backend::gpu(gpu.clone()),
            Target::Native(threads) => Ok(Backend::native(threads.clone())),
        }
    }

    /// The adapter's name, or the CPU backend's with its thread count.
    pub fn name(&self) -> String {
        match self {
            Target::Gpu(gpu) => gpu.summary.name.clone(),
            Target::Native(threads) => format!("native CPU backend, {}", threads.describe()),
        }
    }

    pub fn has_f16(&self) -> bool {
        match self {
            Target::Gpu(gpu) => gpu.has_f16(),
            Target::Native(_) => true,
        }
    }

    /// The precisions benchmarks time unless told: f32, and f16 where a GPU has SHADER_F16
    /// (the CPU backends compute halves in f32 and round: no faster).
    pub fn precisions(&self) -> Vec<Precision> {
        match self {
            Target::Gpu(gpu) => precisions(gpu),
            Target::Native(_) => vec![Precision::F32],
        }
    }

    /// Bytes of GPU storage created so far (0 on the CPU).
    pub(super) fn storage_bytes(&self) -> u64 {
        match self {
            Target::Gpu(gpu) => gpu.storage_bytes(),
            Target::Native(_) => 0,
        }
    }

    /// Seconds of one run of `session`'s program `name`, waited for.
    pub(super) fn time(&self, session: &crate::models::Session, name: &str) -> Result<f64> {
        let program =
            session.program(name).ok_or_else(|| Error::invalid(format!("the session has no {name} program")))?;
        match self {
            Target::Gpu(gpu) => Ok(gpu.time(&program.dispatches(), 1)?[0]),
            Target::Native(_) => {
                let start = std::time::Instant::now();
                session.backend.run(program)?;
                Ok(start.elapsed().as_secs_f64())
            }
        }
    }
}

/// The precisions benchmarks time on `gpu` unless told: f32, and f16 where the adapter has
/// SHADER_F16.
pub fn precisions(gpu: &crate::gpu::Gpu) -> Vec<Precision> {
    if gpu.has_f16() { vec![Precision::F32, Precision::F16] } else { vec![Precision::F32] }
}
