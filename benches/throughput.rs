//! `cargo bench`: kernel throughput and the training step on the device `--device auto` takes
//! (a GPU, or the native CPU backend where the only adapters are CPU drivers), printed.
//! The same figures as `autojoin bench kernels --no-cpu` and `autojoin bench step`.

use autojoin::bench::{self, Target};
use autojoin::device::DeviceChoice;
use autojoin::models::Objective;
use autojoin::named::Named;

fn main() -> autojoin::Result<()> {
    let target = Target::open(DeviceChoice::Auto)?;
    println!("on: {}", target.name());
    let mut backend = target.backend()?;
    let (gpu, native) = if backend.is_gpu() { (Some(&mut backend), None) } else { (None, Some(&mut backend)) };
    for f in bench::kernels(gpu, native, false)? {
        let rate = f.rate(f.gpu_seconds.or(f.native_seconds)).unwrap_or(f64::NAN);
        println!("{:<28} {:<20} {rate:>8.2} {}", f.name, f.shape, f.unit());
    }
    let batch = std::env::var("AUTOJOIN_BENCH_BATCH").ok().and_then(|b| b.parse().ok()).unwrap_or(32);
    let joint = Objective::Joint { lambda1: 1.0, lambda2: 10.0, lambda3: 0.0 };
    let precisions = target.precisions();
    let cases: Vec<_> = precisions.iter().flat_map(|&p| [(Objective::Regression, p), (joint, p)]).collect();
    let figures = bench::steps(&target, autojoin::models::Model::Pilotnet, &cases, batch, 3)?;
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
