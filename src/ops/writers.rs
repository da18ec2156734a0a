//! Every kernel through every shader writer a wgpu backend uses (no device): naga turns each
//! variant the launchers compile — f32 and, where a kernel takes them, halves; each `override`
//! value the Rust code sets; each GEMM tiling — into SPIR-V (Vulkan), MSL (Metal), HLSL (DX12)
//! and GLSL ES 3.10 (OpenGL), and Khronos' `spirv-val` checks the SPIR-V against Vulkan 1.1's
//! rules. GLSL takes the f32 variants only: wgpu's GL backend has no `shader-f16`, and
//! `--precision f16` is refused there before any work.

use naga::back::{glsl, hlsl, msl, spv};
use naga::valid::{Capabilities, ModuleInfo, ValidationFlags, Validator};
use naga::{Module, ShaderStage};

use super::all_kernels;
use super::needs::override_sets;

fn validate(module: &Module) -> ModuleInfo {
    Validator::new(ValidationFlags::all(), Capabilities::all()).validate(module).expect("the kernel validates")
}

/// Write one specialised entry point with every writer; the SPIR-V words are returned.
fn write_all(module: &Module, entry: &str, halves: bool) -> Result<Vec<u32>, String> {
    let info = validate(module);
    let stage = ShaderStage::Compute;
    let spv_options = spv::Options { lang_version: (1, 3), ..spv::Options::default() };
    let spv_pipeline = spv::PipelineOptions { shader_stage: stage, entry_point: entry.to_string() };
    let words = spv::write_vec(module, &info, &spv_options, Some(&spv_pipeline)).map_err(|e| format!("SPIR-V: {e}"))?;

    let msl_options = msl::Options { lang_version: (2, 4), ..msl::Options::default() };
    let msl_pipeline = msl::PipelineOptions { entry_point: Some((stage, entry.to_string())), ..Default::default() };
    msl::write_string(module, &info, &msl_options, &msl_pipeline).map_err(|e| format!("MSL: {e}"))?;

    let hlsl_options = hlsl::Options { shader_model: hlsl::ShaderModel::V6_2, ..hlsl::Options::default() };
    let hlsl_pipeline = hlsl::PipelineOptions { entry_point: Some((stage, entry.to_string())) };
    let mut hlsl_text = String::new();
    hlsl::Writer::new(&mut hlsl_text, &hlsl_options, &hlsl_pipeline)
        .write(module, &info, None)
        .map_err(|e| format!("HLSL: {e}"))?;

    if !halves {
        let glsl_options = glsl::Options::default();
        let glsl_pipeline =
            glsl::PipelineOptions { shader_stage: stage, entry_point: entry.to_string(), multiview: None };
        let mut glsl_text = String::new();
        let policies = naga::proc::BoundsCheckPolicies::default();
        glsl::Writer::new(&mut glsl_text, module, &info, &glsl_options, &glsl_pipeline, policies)
            .and_then(|mut w| w.write())
            .map_err(|e| format!("GLSL: {e}"))?;
    }
    Ok(words)
}

/// `spirv-val --target-env vulkan1.1` on a module's words; Err with its message.
fn spirv_val(words: &[u32], file: &std::path::Path) -> Result<(), String> {
    std::fs::write(file, bytemuck::cast_slice::<u32, u8>(words)).unwrap();
    let out = std::process::Command::new("spirv-val")
        .args(["--target-env", "vulkan1.1"])
        .arg(file)
        .output()
        .map_err(|e| format!("cannot run spirv-val ({e}); install Debian's spirv-tools"))?;
    match out.status.success() {
        true => Ok(()),
        false => Err(format!("{}{}", String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr))),
    }
}

fn panic_message(panic: &Box<dyn std::any::Any + Send>) -> String {
    panic
        .downcast_ref::<String>()
        .cloned()
        .or_else(|| panic.downcast_ref::<&str>().map(|s| s.to_string()))
        .unwrap_or_default()
}

#[test]
fn every_kernel_variant_goes_through_every_shader_writer_and_spirv_val() {
    let dir = std::env::temp_dir().join(format!("autojoin-writers-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let mut failures = Vec::new();
    let mut variants = 0;
    for kernel in all_kernels() {
        let halves: Vec<bool> = (0..kernel.bindings.len()).map(|i| kernel.takes_halves(i)).collect();
        let mut precisions = vec![(false, kernel.source())];
        if halves.iter().any(|&h| h) {
            precisions.push((true, kernel.source_with(&halves)));
        }
        for (half, source) in precisions {
            let module = naga::front::wgsl::parse_str(&source).expect("the kernel parses");
            let info = validate(&module);
            for set in override_sets(&module) {
                let name = format!("{}::{} {} {set:?}", kernel.name, kernel.entry, if half { "f16" } else { "f32" });
                let constants: naga::back::PipelineConstants = set.iter().cloned().collect();
                let specialised = naga::back::pipeline_constants::process_overrides(
                    &module,
                    &info,
                    Some((ShaderStage::Compute, kernel.entry)),
                    &constants,
                );
                // A writer may panic on what it cannot express (naga's MSL writer on f64, say):
                // that too is a failure of this variant.
                let written = specialised.map_err(|e| format!("overrides: {e}")).and_then(|(m, _)| {
                    std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| write_all(&m, kernel.entry, half)))
                        .unwrap_or_else(|panic| Err(format!("a writer panicked: {}", panic_message(&panic))))
                });
                let checked = written.and_then(|words| spirv_val(&words, &dir.join(format!("{variants}.spv"))));
                if let Err(e) = checked {
                    failures.push(format!("{name}: {e}"));
                }
                variants += 1;
            }
        }
    }
    let _ = std::fs::remove_dir_all(&dir);
    assert!(failures.is_empty(), "{} of {variants} variants failed:\n{}", failures.len(), failures.join("\n"));
    assert!(variants > 150, "only {variants} variants");
    eprintln!("{variants} variants");
}

/// The checker itself refuses what Vulkan would: a module of a header and nothing else (no
/// capability, no memory model, no entry point).
#[test]
fn spirv_val_refuses_an_empty_module() {
    let file = std::env::temp_dir().join(format!("autojoin-empty-{}.spv", std::process::id()));
    let refused = spirv_val(&[0x0723_0203, 0x0001_0300, 0, 1, 0], &file);
    let _ = std::fs::remove_file(&file);
    assert!(refused.is_err_and(|e| !e.contains("cannot run")));
}
