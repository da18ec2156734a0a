//! A device that offers less than the kernels need: under wgpu's downlevel limits (what the
//! weakest adapters promise; `AUTOJOIN_LIMITS=downlevel`) each model trains where every need is
//! met, and is otherwise refused before any work, naming the limit, the kernel, the need and the
//! offer.

use autojoin::ops::needs::needs;

use crate::fixtures::{autojoin, text};

#[test]
fn each_model_trains_or_is_refused_naming_the_limit_under_downlevel_limits() {
    let downlevel = wgpu::Limits::downlevel_defaults();
    let short = needs().iter().find(|n| (n.offered)(&downlevel) < n.needed);
    for (model, data, batch) in [("pilotnet", "synthetic:24", "4"), ("resnet50", "synthetic:12", "2")] {
        let out = std::env::temp_dir().join(format!("autojoin-downlevel-{model}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&out);
        let args = [
            "--device",
            "gpu",
            "train",
            "--model",
            model,
            "--method",
            "standard",
            "--data",
            data,
            "--batch-size",
            batch,
        ];
        let run = autojoin(
            &[&args[..], &["--epochs", "1", "--no-eval", "--out", out.to_str().unwrap()]].concat(),
            &[("AUTOJOIN_LIMITS", "downlevel")],
        );
        let said = text(&run);
        match short {
            Some(need) => {
                assert!(!run.status.success(), "{model}: trained though {} needs {}", need.by, need.needed);
                let offered = (need.offered)(&downlevel);
                let expected = format!("offers {offered} for the limit {}, and autojoin's kernel", need.limit);
                assert!(said.contains(&expected) && said.contains(&need.by), "{model}: {said}");
                assert!(!out.exists(), "{model}: refused before any work, nothing is left");
            }
            None => assert!(run.status.success(), "{model}: {said}"),
        }
        let _ = std::fs::remove_dir_all(&out);
    }
}

/// The needs worked out by hand from the WGSL: the Unseen corruptions' kernels share one layout
/// of eight storage buffers (`lib/unseen.wgsl`: specs, source, tables, fog maps, frost texels,
/// scratch, network, bytes; WebGPU's default is 8, the downlevel limit 4); the staged GEMM tiles hold two 512-float tiles and a step count (4100
/// bytes), more than reduce's 1024-float partials or AugMax's 256 vec4s (4096 each); the widest
/// workgroups have 256 invocations (the 1-D kernels' 256, the staged tiling's 16 x 16), which
/// are also the widest in x (256) and in y (16); no kernel spreads a workgroup over z.
#[test]
fn the_kernels_needs_are_those_of_their_wgsl() {
    let found: Vec<(&str, u32)> = needs().iter().map(|n| (n.limit, n.needed)).collect();
    assert_eq!(
        found,
        [
            ("max_storage_buffers_per_shader_stage", 8),
            ("max_compute_workgroup_storage_size", 4100),
            ("max_compute_invocations_per_workgroup", 256),
            ("max_compute_workgroup_size_x", 256),
            ("max_compute_workgroup_size_y", 16),
            ("max_compute_workgroup_size_z", 1),
        ]
    );
}

/// The device is opened asking for what the kernels need and no more (beyond the downlevel
/// limits every adapter offers), but with bindings and buffers as large as the adapter offers.
#[test]
fn the_device_asks_for_what_the_kernels_need() {
    let Ok(gpu) = autojoin::gpu::Gpu::new(autojoin::ops::needs::request) else {
        eprintln!("no GPU adapter here: nothing to open");
        return;
    };
    for need in needs() {
        assert_eq!((need.offered)(gpu.limits()), need.needed, "{}", need.limit);
    }
    let downlevel = wgpu::Limits::downlevel_defaults();
    assert_eq!(gpu.limits().max_bind_groups, downlevel.max_bind_groups);
    assert_eq!(gpu.limits().max_storage_buffer_binding_size, gpu.summary.max_storage_binding_size);
    assert_eq!(gpu.limits().max_buffer_size, gpu.summary.max_buffer_size);
}

/// A value of `AUTOJOIN_LIMITS` it does not know is refused, not ignored.
#[test]
fn an_unknown_limits_setting_is_refused_before_any_work() {
    let out = std::env::temp_dir().join(format!("autojoin-limits-unknown-{}", std::process::id()));
    let args = [
        "--device",
        "gpu",
        "train",
        "--data",
        "synthetic:24",
        "--batch-size",
        "4",
        "--epochs",
        "1",
        "--no-eval",
        "--out",
    ];
    let run = autojoin(&[&args[..], &[out.to_str().unwrap()]].concat(), &[("AUTOJOIN_LIMITS", "low")]);
    assert!(!run.status.success());
    assert!(text(&run).contains("AUTOJOIN_LIMITS=\"low\""), "{}", text(&run));
    assert!(!out.exists(), "refused before any work");
}
