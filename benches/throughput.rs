//! `cargo bench`: kernel throughput and the training step on the chosen adapter, printed.
//! The same figures as `autojoin bench kernels --no-cpu` and `autojoin bench step`.

use std::sync::Arc;

use autojoin::bench;
use autojoin::gpu::Gpu;
use autojoin::nn::Objective;
use autojoin::ops::Backend;

fn main() -> autojoin::Result<()> {
    let gpu = Arc::new(Gpu::new()?);
    println!("adapter: {} ({})", gpu.summary.name, gpu.summary.backend);
    let mut backend = Backend::gpu(gpu.clone())?;
    for f in bench::kernels(Some(&mut backend), false)? {
        println!("{:<28} {:<20} {:>8.2} {}", f.name, f.shape, f.rate(f.gpu_seconds).unwrap_or(f64::NAN), f.unit());
    }
    let batch = std::env::var("AUTOJOIN_BENCH_BATCH").ok().and_then(|b| b.parse().ok()).unwrap_or(32);
    let joint = Objective::Joint { lambda1: 1.0, lambda2: 10.0, lambda3: 0.0 };
    let figures = bench::steps(&gpu, autojoin::nn::Model::Pilotnet, &[Objective::Regression, joint], batch, 3)?;
    for (name, f) in ["standard step", "autojoin step"].iter().zip(figures) {
        println!(
            "{name:<14} batch {batch}: {:.1} ms, {:.1} img/s, {:.2} GFLOP/s",
            f.seconds * 1e3,
            f.img_per_s,
            f.gflops
        );
    }
    Ok(())
}
