//! The benchmark reports the CLI prints: tables, or JSON with `--json`.

use super::*;
use crate::device::DeviceChoice;
use crate::models::Objective;
use crate::named::Named;

/// One line of a report (writing to a String cannot fail).
macro_rules! put {
    ($out:expr, $($arg:tt)*) => {{
        $out.push_str(&format!($($arg)*));
        $out.push('\n');
    }};
}

fn pretty(value: &serde_json::Value) -> Result<String> {
    serde_json::to_string_pretty(value).map(|s| s + "\n").map_err(|e| Error::invalid(e.to_string()))
}

/// `bench kernels`: a table (or JSON) of every kernel's throughput.
pub fn kernels_report(device: DeviceChoice, json: bool, with_cpu: bool, tilings: bool) -> Result<String> {
    let mut out = String::new();
    let mut backend = match device {
        DeviceChoice::Cpu | DeviceChoice::Reference => None,
        _ => Some(DeviceChoice::Gpu.open()?),
    };
    let mut native = DeviceChoice::Cpu.open()?;
    let name = backend.as_ref().map_or("none (--device cpu)".to_string(), |b| b.name());
    if !json {
        eprintln!("benchmarking kernels on {name} and the {}", native.name());
    }
    let figures = kernels(backend.as_mut(), Some(&mut native), with_cpu)?;
    let tiling_figures = match (&mut backend, tilings) {
        (Some(b), true) => matmul_tilings(b, 512, &candidate_tilings())?,
        _ => Vec::new(),
    };
    if json {
        let report = serde_json::json!({
            "adapter": name,
            "native": native.name(),
            "kernels": figures.iter().map(KernelFigure::to_json).collect::<Vec<_>>(),
            "matmul_tilings": tiling_figures.iter().map(|(t, g)| serde_json::json!({
                "tiling": t.name(), "wg": [t.wg_x, t.wg_y], "gflops": g
            })).collect::<Vec<_>>(),
        });
        return pretty(&report);
    }
    put!(out, "{:<28} {:<20} {:>12} {:>12} {:>12} {:>9}", "kernel", "shape", "gpu", "native", "cpu ref", "unit");
    let fmt = |v: Option<f64>| v.map_or("-".to_string(), |v| format!("{v:.2}"));
    for f in &figures {
        put!(
            out,
            "{:<28} {:<20} {:>12} {:>12} {:>12} {:>9}",
            f.name,
            f.shape,
            fmt(f.rate(f.gpu_seconds)),
            fmt(f.rate(f.native_seconds)),
            fmt(f.rate(f.cpu_seconds)),
            f.unit()
        );
    }
    for (t, g) in &tiling_figures {
        put!(out, "matmul 512^3 {}: {g:.2} GFLOP/s", t.name());
    }
    Ok(out)
}

/// Tilings `bench kernels --tilings` tries: register-blocked workgroup shapes and the
/// workgroup-memory variant.
pub(super) fn candidate_tilings() -> Vec<Tiling> {
    [(8, 8), (16, 4), (4, 16), (32, 1), (16, 16), (32, 8)]
        .into_iter()
        .map(|(wg_x, wg_y)| Tiling::registers(wg_x, wg_y))
        .chain([Tiling::STAGED])
        .collect()
}

/// `bench step`: Standard and AutoJoin step times at each of `precisions` (empty: f32, and f16
/// where the adapter has it) and, with `profile`, every dispatch's at f32.
pub fn step_report(
    device: DeviceChoice,
    json: bool,
    model: crate::models::Model,
    batch: usize,
    reps: usize,
    profile: bool,
    precisions: &[Precision],
) -> Result<String> {
    let mut out = String::new();
    if batch == 0 || reps == 0 {
        return Err(Error::setting("--batch-size", "--batch-size and --reps must be positive"));
    }
    let target = Target::open(device)?;
    let precisions = if precisions.is_empty() { target.precisions() } else { precisions.to_vec() };
    if precisions.contains(&Precision::F16) && !target.has_f16() {
        return Err(Error::setting(
            "--precision",
            format!("--precision f16: {} lacks SHADER_F16 (half-precision storage in shaders)", target.name()),
        ));
    }
    if !json {
        eprintln!(
            "timing one {} training step at batch {batch} on {} ({} reps each)",
            model.name(),
            target.name(),
            reps
        );
    }
    let joint = Objective::Joint { lambda1: 1.0, lambda2: 10.0, lambda3: 0.0 };
    let cases: Vec<_> = precisions.iter().flat_map(|&p| [(Objective::Regression, p), (joint, p)]).collect();
    let figures = steps(&target, model, &cases, batch, reps)?;
    let (standard, autojoin) = (figures[0], figures[1]);
    // The denominator: the best 512^3 matmul any candidate tiling reaches in this run (on the
    // CPU, the one GEMM the backend runs).
    let matmul = match &target {
        Target::Gpu(gpu) => {
            let mut matmul_backend = crate::ops::Backend::gpu(gpu.clone())?;
            matmul_tilings(&mut matmul_backend, 512, &candidate_tilings())?.iter().map(|t| t.1).fold(0.0, f64::max)
        }
        Target::Native(_) => matmul_gflops(&mut target.backend()?, 512)?,
    };
    let per_image_ratio = autojoin.seconds / standard.seconds;
    if json {
        let report = serde_json::json!({
            "adapter": target.name(),
            "model": model.name(),
            "batch_size": batch,
            "standard": standard.to_json(),
            "autojoin": autojoin.to_json(),
            "best_matmul_gflops": matmul,
            "autojoin_share_of_best_matmul": autojoin.gflops / matmul,
            "autojoin_over_standard_time": per_image_ratio,
            "precisions": precisions.iter().zip(figures.chunks(2)).map(|(p, f)| serde_json::json!({
                "precision": p, "standard": f[0].to_json(), "autojoin": f[1].to_json() })).collect::<Vec<_>>(),
        });
        return pretty(&report);
    }
    put!(
        out,
        "{:<10} {:>9} {:>10} {:>10} {:>10} {:>12} {:>11}",
        "graph",
        "precision",
        "ms/step",
        "img/s",
        "GFLOP/s",
        if matches!(target, Target::Gpu(_)) { "GPU MiB" } else { "buffer MiB" },
        if matches!(target, Target::Gpu(_)) { "dispatches" } else { "ops" }
    );
    for (precision, f) in precisions.iter().zip(figures.chunks(2)) {
        for (name, f) in [("standard", f[0]), ("autojoin", f[1])] {
            let mib = f.memory_bytes as f64 / (1u64 << 20) as f64;
            put!(
                out,
                "{name:<10} {:>9} {:>10.1} {:>10.1} {:>10.2} {mib:>12.0} {:>11}",
                precision.name(),
                f.seconds * 1e3,
                f.img_per_s,
                f.gflops,
                f.dispatches
            );
        }
    }
    put!(
        out,
        "best matmul 512^3: {matmul:.2} GFLOP/s (AutoJoin step at f32 {:.2} of it); AutoJoin step / Standard step at f32: {per_image_ratio:.2}x",
        autojoin.gflops / matmul
    );
    if let (true, Target::Native(_)) = (profile, &target) {
        let session = warm_session(&target, model, joint, Precision::F32, batch)?;
        let program = session.program(crate::models::TRAIN).ok_or_else(|| Error::invalid("no training step"))?;
        let rows = session.backend.profile_cpu(program)?;
        let total: f64 = rows.iter().map(|(_, s)| s).sum();
        put!(out, "\nAutoJoin step, op by op (total {:.1} ms; {} ops):", total * 1e3, rows.len());
        for (i, (label, s)) in rows.iter().enumerate() {
            put!(out, "{i:>4} {label:<44} {:>9.2} ms {:>5.1}%", s * 1e3, 100.0 * s / total);
        }
    }
    if let (true, Target::Gpu(gpu)) = (profile, &target) {
        let rows = step_profile(gpu, model, joint, batch)?;
        let total: f64 = rows.iter().map(|(_, s)| s).sum();
        let unfused = unfused_step_dispatches(gpu, model, joint, batch)?;
        put!(
            out,
            "\nAutoJoin step, dispatch by dispatch (total {:.1} ms; {} dispatches, {unfused} with activations unfused):",
            total * 1e3,
            rows.len()
        );
        for (i, (label, s)) in rows.iter().enumerate() {
            put!(out, "{i:>4} {label:<24} {:>9.2} ms {:>5.1}%", s * 1e3, 100.0 * s / total);
        }
    }
    Ok(out)
}

/// `bench eval`: test images/s through every case of `suites`.
pub fn eval_report(
    device: DeviceChoice,
    json: bool,
    frames: usize,
    batch: usize,
    suites: &[crate::eval::Suite],
) -> Result<String> {
    if device == DeviceChoice::Reference {
        return Err(Error::invalid("bench eval times --device cpu (native), gpu or auto, not the reference loops"));
    }
    let f = evaluation(device, frames, batch, suites)?;
    if json {
        let mut j = f.to_json();
        j["adapter"] = f.adapter.clone().into();
        return pretty(&j);
    }
    Ok(format!(
        "{} cases x {} frames at batch {} in {:.1} s: {:.0} test images/s on {}\n",
        f.cases,
        f.frames,
        f.batch,
        f.seconds,
        f.images_per_s(),
        f.adapter
    ))
}

/// `bench perturb`: mixed-batch perturbation throughput on the GPU and the CPU reference.
pub fn perturb_report(device: DeviceChoice, json: bool, batch: usize) -> Result<String> {
    let mut out = String::new();
    let mut gpu = match device {
        DeviceChoice::Cpu | DeviceChoice::Reference => None,
        _ => Some(DeviceChoice::Gpu.open()?),
    };
    let figures = perturb(gpu.as_mut(), batch)?;
    if json {
        let j = serde_json::json!({
            "batch_size": batch,
            "adapter": gpu.as_ref().map(|b| b.name()),
            "gpu_img_per_s": figures.gpu_seconds.map(|s| batch as f64 / s),
            "gpu_ms": figures.gpu_seconds.map(|s| s * 1e3),
            "native_img_per_s": batch as f64 / figures.native_seconds,
            "native_ms": figures.native_seconds * 1e3,
            "unseen_native_img_per_s": batch as f64 / figures.unseen_native_seconds,
            "unseen_native_ms": figures.unseen_native_seconds * 1e3,
            "cpu_img_per_s": batch as f64 / figures.cpu_seconds,
            "cpu_ms": figures.cpu_seconds * 1e3,
            "unseen_gpu_img_per_s": figures.unseen_gpu_seconds.map(|s| batch as f64 / s),
            "unseen_gpu_ms": figures.unseen_gpu_seconds.map(|s| s * 1e3),
            "unseen_cpu_img_per_s": batch as f64 / figures.unseen_cpu_seconds,
            "unseen_cpu_ms": figures.unseen_cpu_seconds * 1e3,
            "lighting_gpu_img_per_s": figures.lighting_gpu_seconds.map(|s| batch as f64 / s),
            "lighting_native_img_per_s": batch as f64 / figures.lighting_native_seconds,
            "lighting_cpu_img_per_s": batch as f64 / figures.lighting_cpu_seconds,
        });
        return pretty(&j);
    }
    let (h, w) = (crate::frame::HEIGHT, crate::frame::WIDTH);
    for (mix, gpu_s, native_s, cpu_s) in [
        ("training ops", figures.gpu_seconds, figures.native_seconds, figures.cpu_seconds),
        ("unseen mix", figures.unseen_gpu_seconds, figures.unseen_native_seconds, figures.unseen_cpu_seconds),
        ("lighting mix", figures.lighting_gpu_seconds, figures.lighting_native_seconds, figures.lighting_cpu_seconds),
    ] {
        if let Some(s) = gpu_s {
            put!(
                out,
                "{mix}: gpu {:.1} ms per mixed batch of {batch} at {h}x{w}, {:.0} images/s",
                s * 1e3,
                batch as f64 / s
            );
        }
        put!(out, "{mix}: native cpu {:.1} ms per batch, {:.0} images/s", native_s * 1e3, batch as f64 / native_s);
        put!(out, "{mix}: cpu reference {:.1} ms per batch, {:.0} images/s", cpu_s * 1e3, batch as f64 / cpu_s);
    }
    Ok(out)
}

/// `bench epoch`: Standard and AutoJoin epoch wall times on the same data.
pub fn epoch_report(
    device: DeviceChoice,
    json: bool,
    model: crate::models::Model,
    data: &str,
    batch: usize,
    methods: &[crate::train::Method],
) -> Result<String> {
    let mut out = String::new();
    let standard = crate::train::Method::parse("standard")?;
    // Standard first: every other method's time is given against it.
    let mut methods: Vec<_> = methods.iter().copied().filter(|&m| m != standard).collect();
    methods.insert(0, standard);
    let (dataset, _) = crate::data::load(&crate::data::Source::parse(data)?, &crate::data::LoadOptions::default())?;
    let figures = epochs(&dataset, data, model, batch, device, &methods)?;
    let base = figures[0].seconds;
    if json {
        let mut j = serde_json::json!({ "adapter": figures[0].adapter, "data": data, "batch_size": batch });
        for f in &figures {
            j[f.method.name()] = f.to_json(base);
        }
        return pretty(&j);
    }
    for f in &figures {
        put!(out, "{}", f.line(base));
    }
    let storage =
        if figures[0].gpu_mib.is_some() { " (MiB: the run's GPU storage, resident data included)" } else { "" };
    put!(out, "on {}{storage}", figures[0].adapter);
    Ok(out)
}

/// `bench attack`: FGSM and PGD crafting beside a Standard training step of the same batch.
pub fn attack_report(device: DeviceChoice, json: bool, batch: usize, reps: usize, steps: usize) -> Result<String> {
    let mut out = String::new();
    if batch == 0 || reps == 0 || steps == 0 {
        return Err(Error::setting("--batch-size", "--batch-size, --reps and --pgd-steps must be positive"));
    }
    let target = Target::open(device)?;
    let f = attacks(&target, batch, reps, steps)?;
    let rate = |s: f64| batch as f64 / s;
    if json {
        return pretty(&serde_json::json!({
            "adapter": target.name(), "batch_size": batch, "pgd_steps": steps,
            "standard_step_ms": f.standard_step * 1e3,
            "fgsm": {"ms": f.fgsm * 1e3, "img_per_s": rate(f.fgsm), "over_standard_step": f.fgsm / f.standard_step},
            "pgd": {"ms": f.pgd * 1e3, "img_per_s": rate(f.pgd), "over_standard_step": f.pgd / f.standard_step},
        }));
    }
    put!(out, "on {} at batch {batch} (median of {reps}):", target.name());
    put!(out, "standard training step {:>9.1} ms", f.standard_step * 1e3);
    put!(
        out,
        "fgsm crafting          {:>9.1} ms {:>8.1} img/s {:>6.2}x the step",
        f.fgsm * 1e3,
        rate(f.fgsm),
        f.fgsm / f.standard_step
    );
    put!(
        out,
        "pgd-{steps} crafting        {:>9.1} ms {:>8.1} img/s {:>6.2}x the step",
        f.pgd * 1e3,
        rate(f.pgd),
        f.pgd / f.standard_step
    );
    Ok(out)
}
