//! Headless adapter discovery and choice.
//!
//! wgpu's own variables steer it: `WGPU_BACKEND` limits the backends searched (read by
//! `InstanceDescriptor::new_without_display_handle_from_env`), `WGPU_ADAPTER_NAME` picks an adapter
//! whose name contains the given text, and `WGPU_POWER_PREF=low` prefers an integrated GPU.
//! `AUTOJOIN_VALIDATE=1` turns validation on (see [`validating`]).

use crate::error::{Error, Result};

/// What a user needs to know about one adapter (`autojoin info`).
#[derive(Clone, Debug)]
pub struct AdapterSummary {
    pub name: String,
    pub backend: String,
    pub device_type: String,
    pub driver: String,
    pub max_storage_binding_size: u64,
    pub max_buffer_size: u64,
    pub max_workgroup_size: [u32; 3],
    pub max_invocations_per_workgroup: u32,
    pub max_storage_buffers_per_stage: u32,
    pub max_workgroup_storage: u32,
    pub timestamps: bool,
    /// Half-precision storage in shaders (`SHADER_F16`), which `--precision f16` needs.
    pub f16: bool,
}

impl AdapterSummary {
    pub fn of(adapter: &wgpu::Adapter) -> Self {
        let info = adapter.get_info();
        let limits = adapter.limits();
        AdapterSummary {
            name: info.name,
            backend: format!("{:?}", info.backend),
            device_type: format!("{:?}", info.device_type),
            driver: format!("{} {}", info.driver, info.driver_info).trim().to_string(),
            max_storage_binding_size: limits.max_storage_buffer_binding_size,
            max_buffer_size: limits.max_buffer_size,
            max_workgroup_size: [
                limits.max_compute_workgroup_size_x,
                limits.max_compute_workgroup_size_y,
                limits.max_compute_workgroup_size_z,
            ],
            max_invocations_per_workgroup: limits.max_compute_invocations_per_workgroup,
            max_storage_buffers_per_stage: limits.max_storage_buffers_per_shader_stage,
            max_workgroup_storage: limits.max_compute_workgroup_storage_size,
            timestamps: adapter.features().contains(wgpu::Features::TIMESTAMP_QUERY),
            f16: adapter.features().contains(wgpu::Features::SHADER_F16),
        }
    }
}

/// The variable that turns validation on (`AUTOJOIN_VALIDATE=1`).
pub const VALIDATE: &str = "AUTOJOIN_VALIDATE";

/// Whether `AUTOJOIN_VALIDATE=1`: wgpu's validation and debug flags, and so Khronos' validation
/// layer where it is installed (wgpu turns its synchronisation validation on with it). wgpu and
/// the layer report through the `log` crate; the command line prints that on stderr. Unset,
/// empty or `0` is off; any other value is refused (see [`check_environment`]).
pub fn validating() -> bool {
    std::env::var(VALIDATE).is_ok_and(|v| v == "1")
}

/// The names `WGPU_BACKEND` takes, comma-separated (wgpu's `Backends::from_comma_list`, which
/// warns of any other and drops it).
const BACKEND_NAMES: [&str; 11] =
    ["vulkan", "vk", "metal", "mtl", "dx12", "d3d12", "gl", "gles", "opengl", "webgpu", "noop"];

/// Refuse the variables that steer adapter choice when they hold a value they do not take:
/// wgpu itself only warns and goes on without them, so a typo would silently search the wrong
/// backends (and then report no adapter) or skip validation.
pub fn check_environment() -> Result<()> {
    let var = |name: &str| std::env::var(name).ok().filter(|v| !v.trim().is_empty());
    if let Some(list) = var("WGPU_BACKEND") {
        let unknown: Vec<&str> =
            list.split(',').map(str::trim).filter(|b| !BACKEND_NAMES.contains(&b.to_lowercase().as_str())).collect();
        if !unknown.is_empty() {
            return Err(Error::setting(
                "WGPU_BACKEND",
                format!(
                    "WGPU_BACKEND={list:?}: {} is not a backend (wgpu takes vulkan, metal, dx12, gl or webgpu, comma-separated)",
                    unknown.join(", ")
                ),
            ));
        }
    }
    if let Some(value) = var(VALIDATE).filter(|v| v != "0" && v != "1") {
        return Err(Error::setting(VALIDATE, format!("{VALIDATE}={value:?}: it takes 1 (validate) or 0 (do not)")));
    }
    if let Some(value) =
        var("WGPU_POWER_PREF").filter(|v| !["low", "high", "none"].contains(&v.to_lowercase().as_str()))
    {
        return Err(Error::setting(
            "WGPU_POWER_PREF",
            format!("WGPU_POWER_PREF={value:?}: it takes low, high or none"),
        ));
    }
    Ok(())
}

/// The wgpu instance, after [`check_environment`].
pub fn instance() -> Result<wgpu::Instance> {
    check_environment()?;
    let mut descriptor = wgpu::InstanceDescriptor::new_without_display_handle_from_env();
    if validating() {
        descriptor.flags |= wgpu::InstanceFlags::VALIDATION | wgpu::InstanceFlags::DEBUG;
    }
    Ok(wgpu::Instance::new(descriptor))
}

/// Every adapter of every backend allowed by the environment.
pub fn enumerate(instance: &wgpu::Instance) -> Vec<wgpu::Adapter> {
    let backends = wgpu::Backends::from_env().unwrap_or(wgpu::Backends::all());
    pollster::block_on(instance.enumerate_adapters(backends))
}

/// Lower is better: discrete, then integrated, then virtual, then CPU drivers such as lavapipe.
fn rank(device_type: wgpu::DeviceType, prefer_low_power: bool) -> u32 {
    use wgpu::DeviceType::*;
    match (device_type, prefer_low_power) {
        (DiscreteGpu, false) | (IntegratedGpu, true) => 0,
        (IntegratedGpu, false) | (DiscreteGpu, true) => 1,
        (VirtualGpu, _) => 2,
        (Cpu, _) => 3,
        (Other, _) => 4,
    }
}

/// The index of the adapter autojoin will use, following `WGPU_ADAPTER_NAME` and `WGPU_POWER_PREF`.
pub fn choose(adapters: &[wgpu::Adapter]) -> Result<usize> {
    if adapters.is_empty() {
        return Err(Error::NoAdapter(no_adapter_help()));
    }
    if let Ok(wanted) = std::env::var("WGPU_ADAPTER_NAME") {
        let wanted = wanted.to_lowercase();
        return adapters.iter().position(|a| a.get_info().name.to_lowercase().contains(&wanted)).ok_or_else(|| {
            let names: Vec<String> = adapters.iter().map(|a| a.get_info().name).collect();
            Error::NoAdapter(format!("WGPU_ADAPTER_NAME={wanted:?} matches none of: {}", names.join(", ")))
        });
    }
    let low_power = std::env::var("WGPU_POWER_PREF").is_ok_and(|p| p.eq_ignore_ascii_case("low"));
    // GL lacks features the kernels rely on and is slower; among equals keep the driver's order.
    Ok(adapters
        .iter()
        .enumerate()
        .min_by_key(|(_, a)| {
            let info = a.get_info();
            (rank(info.device_type, low_power), info.backend == wgpu::Backend::Gl)
        })
        .map(|(i, _)| i)
        .expect("adapters is not empty"))
}

pub fn no_adapter_help() -> String {
    "no Vulkan, Metal or DX12 adapter was found. On Debian/Ubuntu install a software Vulkan \
     driver with `apt-get install mesa-vulkan-drivers libvulkan1` (lavapipe), or run with \
     `--device cpu` to use the native CPU backend."
        .to_string()
}
