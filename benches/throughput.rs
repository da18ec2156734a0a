//! `cargo bench`: kernel throughput and the training step on the chosen adapter, printed.
//! The same figures as `autojoin bench kernels --no-cpu` and `autojoin bench step`.

use std::sync::Arc;

use autojoin::bench;
use autojoin::gpu::Gpu;
use autojoin::nn::Objective;
use autojoin::ops::Backend;

fn main() -> autojoin::Result<()> {
    let gpu = Arc::new(Gpu::new(autojoin::ops::needs::request)?);
    println!("adapter: {} ({})", gpu.summary.name, gpu.summary.backend);
    let mut backend = Backend::gpu(gpu.clone())?;
    for f in bench::kernels(Some(&mut backend), false)? {
        println!("{:<28} {:<20} {:>8.2} {}", f.name, f.shape, f.rate(f.gpu_seconds).unwrap_or(f64::NAN), f.unit());
    }
    let batch = std::env::var("AUTOJOIN_BENCH_BATCH").ok().and_then(|b| b.parse().ok()).unwrap_or(32);
    let joint = Objective::Joint { lambda1: 1.0, lambda2: 10.0, lambda3: 0.0 };
    let precisions = bench::precisions(&gpu);
    let cases: Vec<_> = precisions.iter().flat_map(|&p| [(Objective::Regression, p), (joint, p)]).collect();
    let figures = bench::steps(&gpu, autojoin::nn::Model::Pilotnet, &cases, batch, 3)?;
    for ((objective, precision), f) in cases.iter().zip(figures) {
        let name = if *objective == Objective::Regression { "standard step" } else { "autojoin step" };
        println!(
            "{name:<14} {} batch {batch}: {:.1} ms, {:.1} img/s, {:.2} GFLOP/s, {:.0} MiB",
            precision.name(),
            f.seconds * 1e3,
            f.img_per_s,
            f.gflops,
            f.memory_bytes as f64 / (1u64 << 20) as f64
        );
    }
    Ok(())
}
