//! The WGSL sources, embedded at build time, in the role folders of `src/ops/` (`nn/`,
//! `augment/`, `adversarial/`, `saliency/`; shared snippets in `lib/`).

/// Each constant is the text of its file under `shaders/`; [`FILES`] lists them all.
macro_rules! shaders {
    ($($name:ident = $path:literal,)*) => {
        $(pub const $name: &str = include_str!(concat!("../../shaders/", $path));)*
        /// Every WGSL file, by path under `shaders/`, and its text (for the naga tests).
        pub const FILES: &[(&str, &str)] = &[$(($path, $name)),*];
    };
}

shaders! {
    // Snippets, prepended to the kernels that include them.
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
    // The network's arithmetic.
    ELEMENTWISE = "nn/elementwise.wgsl",
    ACTIVATION = "nn/activation.wgsl",
    MATMUL = "nn/matmul.wgsl",
    REDUCE = "nn/reduce.wgsl",
    CONV_FORWARD = "nn/conv_forward.wgsl",
    CONV_BACKWARD_INPUT = "nn/conv_backward_input.wgsl",
    CONV_BACKWARD_WEIGHT = "nn/conv_backward_weight.wgsl",
    LOSS = "nn/loss.wgsl",
    ADAM = "nn/adam.wgsl",
    LOSS_SCALE = "nn/loss_scale.wgsl",
    BATCHNORM = "nn/batchnorm.wgsl",
    POOL = "nn/pool.wgsl",
    // The input stage: gathering, perturbing, corrupting, mixing images.
    PERTURB_COMPACT = "augment/perturb_compact.wgsl",
    PERTURB_COLOUR = "augment/perturb_colour.wgsl",
    PERTURB_BLUR = "augment/perturb_blur.wgsl",
    PERTURB_FINISH = "augment/perturb_finish.wgsl",
    PERTURB_SCHEDULE = "augment/perturb_schedule.wgsl",
    GATHER = "augment/gather.wgsl",
    MAXUP = "augment/maxup.wgsl",
    AUGMIX_WEIGHTS = "augment/augmix_weights.wgsl",
    AUGMIX_MIX = "augment/augmix_mix.wgsl",
    CONSISTENCY = "augment/consistency.wgsl",
    AUGMAX_START = "augment/augmax_start.wgsl",
    AUGMAX_ASCEND = "augment/augmax_ascend.wgsl",
    FUSE_PLAN = "augment/fuse_plan.wgsl",
    FUSE_IMAGES = "augment/fuse_images.wgsl",
    UNSEEN_JPEG = "augment/unseen_jpeg.wgsl",
    UNSEEN_PIXELATE = "augment/unseen_pixelate.wgsl",
    UNSEEN_FOG = "augment/unseen_fog.wgsl",
    UNSEEN_FROST = "augment/unseen_frost.wgsl",
    UNSEEN_SNOW = "augment/unseen_snow.wgsl",
    UNSEEN_MOTION = "augment/unseen_motion.wgsl",
    UNSEEN_ZOOM = "augment/unseen_zoom.wgsl",
    UNSEEN_RAIN = "augment/unseen_rain.wgsl",
    // Attacks and adversarial feature statistics.
    ATTACK = "adversarial/attack.wgsl",
    ADVBN = "adversarial/advbn.wgsl",
    // What a network looks at.
    VBP = "saliency/vbp.wgsl",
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
        let schedule = [RNG, PERTURB, SCHEDULE, PERTURB_SCHEDULE].concat();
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
        let mut registered: Vec<String> = FILES.iter().map(|(p, _)| p.to_string()).collect();
        registered.sort();
        assert_eq!(on_disk, registered);
        let kernels = all_kernels();
        for &(path, source) in FILES {
            assert!(kernels.iter().any(|k| k.sources.contains(&source)), "{path} is used by no kernel");
        }
    }
}
