//! `--device cpu|gpu|auto`: which backend code above `ops` runs on.

use std::sync::Arc;

use crate::error::{Error, Result};
use crate::gpu::Gpu;
use crate::ops::Backend;

#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum DeviceChoice {
    /// The GPU when an adapter exists, else the CPU reference backend.
    #[default]
    Auto,
    Gpu,
    Cpu,
}

impl std::str::FromStr for DeviceChoice {
    type Err = Error;
    fn from_str(s: &str) -> Result<Self> {
        match s.to_ascii_lowercase().as_str() {
            "auto" => Ok(DeviceChoice::Auto),
            "gpu" => Ok(DeviceChoice::Gpu),
            "cpu" => Ok(DeviceChoice::Cpu),
            other => Err(Error::invalid(format!("unknown device {other:?}: use cpu, gpu or auto"))),
        }
    }
}

impl DeviceChoice {
    /// Open the chosen backend. `Auto` falls back to the CPU only when no adapter exists; a GPU
    /// that exists but fails to open is an error, not a silent fallback.
    pub fn open(self) -> Result<Backend> {
        match self {
            DeviceChoice::Cpu => Ok(Backend::cpu()),
            DeviceChoice::Gpu => Backend::gpu(Arc::new(Gpu::new(crate::ops::needs::request)?)),
            DeviceChoice::Auto => match Gpu::new(crate::ops::needs::request) {
                Ok(gpu) => Backend::gpu(Arc::new(gpu)),
                Err(Error::NoAdapter(msg)) if !msg.contains("WGPU_ADAPTER_NAME") => {
                    eprintln!("note: {msg}\nnote: falling back to the CPU reference backend");
                    Ok(Backend::cpu())
                }
                Err(e) => Err(e),
            },
        }
    }
}
