//! `--device auto|gpu|cpu|reference`: which backend code above `ops` runs on.

use std::sync::Arc;

use crate::error::{Error, Result};
use crate::gpu::{Gpu, adapter};
use crate::ops::Backend;
use crate::ops::native::Threads;

#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum DeviceChoice {
    /// A real GPU where one exists; the native CPU backend where the only adapters are CPU
    /// drivers (lavapipe, llvmpipe, SwiftShader, WARP) or there is none.
    #[default]
    Auto,
    /// The best adapter wgpu finds, a CPU driver included.
    Gpu,
    /// The native CPU backend: every core ([`crate::ops::native`]).
    Cpu,
    /// The CPU reference loops: one thread, the ground truth of the tests.
    Reference,
}

impl std::str::FromStr for DeviceChoice {
    type Err = Error;
    fn from_str(s: &str) -> Result<Self> {
        match s.to_ascii_lowercase().as_str() {
            "auto" => Ok(DeviceChoice::Auto),
            "gpu" => Ok(DeviceChoice::Gpu),
            "cpu" => Ok(DeviceChoice::Cpu),
            "reference" => Ok(DeviceChoice::Reference),
            other => {
                Err(Error::setting("--device", format!("unknown device {other:?}: use auto, gpu, cpu or reference")))
            }
        }
    }
}

impl DeviceChoice {
    /// Whether this choice runs on a CPU backend without asking wgpu (native or reference).
    pub fn is_cpu(self) -> bool {
        matches!(self, DeviceChoice::Cpu | DeviceChoice::Reference)
    }

    /// Open the chosen backend. `Auto` takes the native CPU backend where wgpu finds no adapter
    /// or only CPU drivers, saying so and how to force the other; a GPU that exists but fails to
    /// open is an error, not a silent fallback.
    pub fn open(self) -> Result<Backend> {
        match self {
            DeviceChoice::Cpu => Ok(Backend::native(Threads::new(None)?)),
            DeviceChoice::Reference => Ok(Backend::cpu()),
            DeviceChoice::Gpu => Backend::gpu(Arc::new(Gpu::new(crate::ops::needs::request)?)),
            DeviceChoice::Auto => {
                let threads = crate::ops::native::threads_from_env()?;
                match auto_adapter()? {
                    AutoChoice::Gpu(adapter) => Backend::gpu(Arc::new(Gpu::open(adapter, crate::ops::needs::request)?)),
                    AutoChoice::Cpu(why) => {
                        let backend = Backend::native(Threads::new(threads)?);
                        eprintln!(
                            "note: {why}: running on the {} (`--device gpu` runs the WGSL kernels on it instead)",
                            backend.name()
                        );
                        Ok(backend)
                    }
                }
            }
        }
    }
}

enum AutoChoice {
    Gpu(wgpu::Adapter),
    /// Why the CPU backend was taken.
    Cpu(String),
}

/// The adapter `Auto` opens, or why it runs on the CPU.
fn auto_adapter() -> Result<AutoChoice> {
    let instance = adapter::instance()?;
    let adapters = adapter::enumerate(&instance);
    match auto_adapter_index(&adapters)? {
        Some(index) => Ok(AutoChoice::Gpu(adapters.into_iter().nth(index).expect("chosen index is valid"))),
        None if adapters.is_empty() => Ok(AutoChoice::Cpu("no GPU adapter was found".to_string())),
        None => {
            let names: Vec<String> = adapters.iter().map(|a| a.get_info().name).collect();
            Ok(AutoChoice::Cpu(format!("the only adapters are CPU drivers ({})", names.join(", "))))
        }
    }
}

/// Which of `adapters` `--device auto` opens: the one [`adapter::choose`] picks unless it is a
/// CPU driver (then `None`: the native CPU backend, faster than any CPU driver). A
/// `WGPU_ADAPTER_NAME` names an adapter outright, CPU driver or not.
pub fn auto_adapter_index(adapters: &[wgpu::Adapter]) -> Result<Option<usize>> {
    let index = match adapter::choose(adapters) {
        Ok(index) => index,
        Err(Error::NoAdapter(msg)) if !msg.contains("WGPU_ADAPTER_NAME") => return Ok(None),
        Err(e) => return Err(e),
    };
    let named = std::env::var("WGPU_ADAPTER_NAME").is_ok_and(|v| !v.trim().is_empty());
    Ok((named || adapters[index].get_info().device_type != wgpu::DeviceType::Cpu).then_some(index))
}
