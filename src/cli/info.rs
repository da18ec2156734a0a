//! `autojoin info`: the adapters, and which one autojoin uses.

use autojoin::Result;
use autojoin::device::DeviceChoice;
use autojoin::gpu::{AdapterSummary, TilingMode, adapter};

pub fn run(device: DeviceChoice) -> Result<()> {
    let instance = adapter::instance()?;
    let adapters = adapter::enumerate(&instance);
    for (i, a) in adapters.iter().enumerate() {
        print_adapter(i, &AdapterSummary::of(a));
    }
    match device {
        DeviceChoice::Reference => println!("using: the CPU reference loops, one thread (--device reference)"),
        DeviceChoice::Cpu => println!("using: the native CPU backend, {} (--device cpu)", threads()?),
        DeviceChoice::Gpu => {
            let chosen = adapter::choose(&adapters)?;
            println!("using: adapter {chosen} ({})", adapters[chosen].get_info().name);
        }
        DeviceChoice::Auto => match autojoin::device::auto_adapter_index(&adapters)? {
            Some(chosen) => println!("using: adapter {chosen} ({})", adapters[chosen].get_info().name),
            None => println!(
                "using: the native CPU backend, {} (no adapter but CPU drivers; --device gpu runs on them)",
                threads()?
            ),
        },
    }
    Ok(())
}

/// The native backend's thread count as `info` says it.
fn threads() -> Result<String> {
    Ok(autojoin::ops::native::Threads::new(None)?.describe())
}

fn print_adapter(index: usize, a: &AdapterSummary) {
    println!("adapter {index}: {}", a.name);
    println!("  backend: {}, type: {}, driver: {}", a.backend, a.device_type, a.driver);
    println!(
        "  max storage binding: {} MiB, max buffer: {} MiB",
        a.max_storage_binding_size >> 20,
        a.max_buffer_size >> 20
    );
    let [x, y, z] = a.max_workgroup_size;
    println!(
        "  max workgroup size: {x}x{y}x{z} ({} invocations), workgroup storage: {} KiB, storage buffers per stage: {}",
        a.max_invocations_per_workgroup,
        a.max_workgroup_storage >> 10,
        a.max_storage_buffers_per_stage
    );
    let yes = |b: bool| if b { "yes" } else { "no" };
    let tiling = match autojoin::gpu::default_tiling(a) {
        TilingMode::Registers => "register-blocked",
        TilingMode::Staged => "workgroup memory",
        TilingMode::Auto => "timed per shape",
    };
    println!("  timestamps: {}, f16 (--precision f16): {}, GEMM tiling: {tiling}", yes(a.timestamps), yes(a.f16));
}
