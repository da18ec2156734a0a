//! The WGSL sources, embedded at build time, in the role folders of `src/ops/` (`nn/`,
//! `augment/`, `adversarial/`, `saliency/`): each op's module embeds its own files with
//! `wgsl!`; the snippets several kernels share (`lib/`) are the constants here. A test checks
//! that every file under `shaders/` is part of some kernel, so none escapes validation.

/// The text of a file under `shaders/`, embedded at build time.
macro_rules! wgsl {
    ($path:literal) => {
        include_str!(concat!(env!("CARGO_MANIFEST_DIR"), "/shaders/", $path))
    };
}
pub(crate) use wgsl;

/// Each constant is the text of its snippet under `shaders/lib/`.
macro_rules! snippets {
    ($($name:ident = $path:literal,)*) => {
        $(pub const $name: &str = wgsl!($path);)*
    };
}

// Snippets, prepended to the kernels that include them.
snippets! {
    INDEX = "lib/index.wgsl",
    ACTIVATE = "lib/activate.wgsl",
    GEMM = "lib/gemm.wgsl",
    CONV = "lib/conv.wgsl",
    LOSS_SEED_SCALE = "lib/loss_scale.wgsl",
    RNG = "lib/rng.wgsl",
    COLOUR = "lib/colour.wgsl",
    PERTURB = "lib/perturb.wgsl",
    SCHEDULE = "lib/schedule.wgsl",
    TILE = "lib/tile.wgsl",
    AUGMAX = "lib/augmax.wgsl",
    CHANNELS = "lib/channels.wgsl",
    UNSEEN = "lib/unseen.wgsl",
    LIGHT = "lib/light.wgsl",
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::ops::all_kernels;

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
        let schedule = [RNG, PERTURB, SCHEDULE, wgsl!("augment/perturb_schedule.wgsl")].concat();
        assert_eq!(struct_size(&schedule, "Spec") as usize, std::mem::size_of::<crate::perturb::Spec>());
        assert_eq!(struct_size(&schedule, "Schedule") as usize, 4 * crate::perturb::SCHEDULE_WORDS);
    }

    /// Each file in `shaders/` is part of some kernel, so none escapes validation.
    #[test]
    fn every_shader_file_is_used_by_a_kernel() {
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
        assert!(on_disk.len() >= 50, "only {} WGSL files found under {}", on_disk.len(), root.display());
        let kernels = all_kernels();
        for path in on_disk {
            let source = std::fs::read_to_string(root.join(&path)).unwrap();
            assert!(kernels.iter().any(|k| k.sources.contains(&source.as_str())), "{path} is used by no kernel");
        }
    }
}
