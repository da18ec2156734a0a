//! The `autojoin` command line: parses arguments and calls the library, nothing more.

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use clap::{Parser, Subcommand};

use autojoin::bench::{self, KernelFigure};
use autojoin::device::DeviceChoice;
use autojoin::gpu::{AdapterSummary, adapter};
use autojoin::nn::Objective;
use autojoin::ops::matmul::Tiling;
use autojoin::{Error, Result};

#[derive(Parser)]
#[command(name = "autojoin", version, about = "AutoJoin robust steering models on the GPU")]
struct Cli {
    /// Where to run: gpu, cpu (the reference backend) or auto (GPU when an adapter exists).
    #[arg(long, global = true, default_value = "auto")]
    device: DeviceChoice,
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// List GPU adapters and say which one autojoin uses.
    Info,
    /// Measure throughput.
    #[command(subcommand)]
    Bench(BenchCommand),
    /// Make, look at and summarise data sets.
    #[command(subcommand)]
    Data(DataCommand),
    /// Perturb an image with one op (or write the gallery of all 15).
    Perturb {
        /// Input image (PNG, JPEG, ...).
        #[arg(long)]
        image: PathBuf,
        /// An op (r_darker ... v_lighter, noise, blur, distort) or combined_1 ... combined_6.
        #[arg(long, required_unless_present = "gallery")]
        op: Option<String>,
        /// Write one labelled grid of the clean image and all 15 ops.
        #[arg(long, conflicts_with = "op")]
        gallery: bool,
        /// Intensity in [0, 1.5] (the training range is [0, 1]).
        #[arg(long, default_value_t = 0.5)]
        intensity: f32,
        /// Seed of the noise.
        #[arg(long, default_value_t = 0)]
        seed: u32,
        /// Output PNG.
        #[arg(long)]
        out: PathBuf,
    },
}

#[derive(Subcommand)]
enum DataCommand {
    /// Write a SullyChen-format folder (455x256 JPEG frames and data.txt) of synthetic scenes.
    Synth {
        #[arg(long)]
        out: PathBuf,
        #[arg(long, default_value_t = 1000)]
        count: usize,
        #[arg(long, default_value_t = 0)]
        seed: u64,
    },
    /// Write a grid of frames labelled with their angles.
    Preview {
        /// synthetic, synthetic:COUNT, a SullyChen folder or a .csv index.
        #[arg(long, default_value = "synthetic:16")]
        data: String,
        #[arg(long)]
        out: PathBuf,
        /// Frames in the grid.
        #[arg(long, default_value_t = 16)]
        count: usize,
        /// Skip missing or corrupt images and malformed lines (and say which).
        #[arg(long)]
        skip_bad: bool,
    },
    /// Count, label statistics and a histogram.
    Stats {
        #[arg(long, default_value = "synthetic")]
        data: String,
        #[arg(long)]
        skip_bad: bool,
    },
}

#[derive(Subcommand)]
enum BenchCommand {
    /// GFLOP/s or GB/s of each kernel on the adapter and on the CPU reference.
    Kernels {
        /// Print one JSON object instead of a table.
        #[arg(long)]
        json: bool,
        /// Skip the (slow) CPU reference column.
        #[arg(long)]
        no_cpu: bool,
        /// Also time the matmul under several workgroup shapes.
        #[arg(long)]
        tilings: bool,
    },
    /// Images/s and GFLOP/s of one training step (forward, backward, Adam) of the Standard
    /// graph (encoder + head, L1) and the AutoJoin graph (+ decoder, joint loss).
    Step {
        #[arg(long)]
        json: bool,
        #[arg(long, default_value_t = 128)]
        batch_size: usize,
        /// Timed steps per graph (the median is reported).
        #[arg(long, default_value_t = 5)]
        reps: usize,
        /// Also list the GPU time of every dispatch of the AutoJoin step.
        #[arg(long)]
        profile: bool,
    },
    /// Frames/s of the synthetic scene generator at 455x256 and 200x66 on all cores.
    Synth {
        #[arg(long, default_value_t = 2000)]
        count: usize,
    },
    /// Perturbed images/s at 66x200 for a mixed batch (every image its own op and intensity).
    Perturb {
        #[arg(long)]
        json: bool,
        #[arg(long, default_value_t = 128)]
        batch_size: usize,
    },
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    match run(cli) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e}");
            ExitCode::FAILURE
        }
    }
}

fn run(cli: Cli) -> Result<()> {
    match cli.command {
        Command::Info => info(cli.device),
        Command::Bench(BenchCommand::Kernels { json, no_cpu, tilings }) => {
            bench_kernels(cli.device, json, !no_cpu, tilings)
        }
        Command::Bench(BenchCommand::Step { json, batch_size, reps, profile }) => {
            bench_step(cli.device, json, batch_size, reps, profile)
        }
        Command::Bench(BenchCommand::Perturb { json, batch_size }) => bench_perturb(cli.device, json, batch_size),
        Command::Data(command) => data(command),
        Command::Bench(BenchCommand::Synth { count }) => {
            for (w, h) in [autojoin::data::synthetic::SULLYCHEN_SIZE, (autojoin::data::WIDTH, autojoin::data::HEIGHT)] {
                let start = std::time::Instant::now();
                autojoin::data::synthetic::render_many(0, count, w, h);
                let s = start.elapsed().as_secs_f64();
                println!("synthetic {w}x{h}: {:.0} frames/s ({count} frames in {s:.2} s)", count as f64 / s);
            }
            Ok(())
        }
        Command::Perturb { image, op, gallery, intensity, seed, out } => {
            perturb(cli.device, &image, op.as_deref(), gallery, intensity, seed, &out)
        }
    }
}

fn info(device: DeviceChoice) -> Result<()> {
    let instance = adapter::instance();
    let adapters = adapter::enumerate(&instance);
    for (i, a) in adapters.iter().enumerate() {
        print_adapter(i, &AdapterSummary::of(a));
    }
    if device == DeviceChoice::Cpu {
        println!("using: the CPU reference backend (--device cpu)");
        return Ok(());
    }
    let chosen = adapter::choose(&adapters)?;
    println!("using: adapter {chosen} ({})", adapters[chosen].get_info().name);
    Ok(())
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
        "  max workgroup size: {x}x{y}x{z} ({} invocations), timestamps: {}",
        a.max_invocations_per_workgroup,
        if a.timestamps { "yes" } else { "no" }
    );
}

fn bench_kernels(device: DeviceChoice, json: bool, with_cpu: bool, tilings: bool) -> Result<()> {
    let mut backend = match device {
        DeviceChoice::Cpu => None,
        _ => Some(DeviceChoice::Gpu.open()?),
    };
    let name = backend.as_ref().map_or("none (--device cpu)".to_string(), |b| b.name());
    if !json {
        eprintln!("benchmarking kernels on {name}");
    }
    let with_cpu = with_cpu || backend.is_none();
    let figures = bench::kernels(backend.as_mut(), with_cpu)?;
    let tiling_figures = match (&mut backend, tilings) {
        (Some(b), true) => bench::matmul_tilings(b, 512, &candidate_tilings())?,
        _ => Vec::new(),
    };
    if json {
        let report = serde_json::json!({
            "adapter": name,
            "kernels": figures.iter().map(KernelFigure::to_json).collect::<Vec<_>>(),
            "matmul_tilings": tiling_figures.iter().map(|(t, g)| serde_json::json!({
                "wg": [t.wg_x, t.wg_y], "gflops": g
            })).collect::<Vec<_>>(),
        });
        println!("{}", serde_json::to_string_pretty(&report).map_err(|e| Error::invalid(e.to_string()))?);
        return Ok(());
    }
    println!("{:<28} {:<20} {:>12} {:>12} {:>9}", "kernel", "shape", "gpu", "cpu ref", "unit");
    let fmt = |v: Option<f64>| v.map_or("-".to_string(), |v| format!("{v:.2}"));
    for f in &figures {
        println!(
            "{:<28} {:<20} {:>12} {:>12} {:>9}",
            f.name,
            f.shape,
            fmt(f.rate(f.gpu_seconds)),
            fmt(f.rate(f.cpu_seconds)),
            f.unit()
        );
    }
    for (t, g) in &tiling_figures {
        println!("matmul 512^3 workgroup {}x{}: {g:.2} GFLOP/s", t.wg_x, t.wg_y);
    }
    Ok(())
}

fn candidate_tilings() -> Vec<Tiling> {
    [(8, 8), (16, 4), (4, 16), (32, 1), (16, 16), (32, 8)]
        .into_iter()
        .map(|(wg_x, wg_y)| Tiling { wg_x, wg_y })
        .collect()
}

fn bench_step(device: DeviceChoice, json: bool, batch: usize, reps: usize, profile: bool) -> Result<()> {
    if device == DeviceChoice::Cpu {
        return Err(Error::invalid("bench step times the GPU step; run it without --device cpu"));
    }
    if batch == 0 || reps == 0 {
        return Err(Error::invalid("--batch-size and --reps must be positive"));
    }
    let gpu = std::sync::Arc::new(autojoin::gpu::Gpu::new()?);
    if !json {
        eprintln!("timing one training step at batch {batch} on {} ({} reps each)", gpu.summary.name, reps);
    }
    let joint = Objective::Joint { lambda1: 1.0, lambda2: 10.0 };
    let figures = bench::steps(&gpu, &[Objective::Regression, joint], batch, reps)?;
    let (standard, autojoin) = (figures[0], figures[1]);
    let mut matmul_backend = autojoin::ops::Backend::gpu(gpu.clone())?;
    let matmul = bench::matmul_tilings(&mut matmul_backend, 512, &[autojoin::ops::matmul::tiling_for(512, 512)])?[0].1;
    let per_image_ratio = autojoin.seconds / standard.seconds;
    if json {
        let report = serde_json::json!({
            "adapter": gpu.summary.name,
            "batch_size": batch,
            "standard": standard.to_json(),
            "autojoin": autojoin.to_json(),
            "matmul_gflops": matmul,
            "autojoin_over_standard_time": per_image_ratio,
        });
        println!("{}", serde_json::to_string_pretty(&report).map_err(|e| Error::invalid(e.to_string()))?);
        return Ok(());
    }
    println!("{:<10} {:>10} {:>10} {:>10}", "graph", "ms/step", "img/s", "GFLOP/s");
    for (name, f) in [("standard", standard), ("autojoin", autojoin)] {
        println!("{name:<10} {:>10.1} {:>10.1} {:>10.2}", f.seconds * 1e3, f.img_per_s, f.gflops);
    }
    println!("matmul 512^3: {matmul:.2} GFLOP/s; AutoJoin step / Standard step: {per_image_ratio:.2}x");
    if profile {
        let rows = bench::step_profile(&gpu, joint, batch)?;
        let total: f64 = rows.iter().map(|(_, s)| s).sum();
        println!("\nAutoJoin step, dispatch by dispatch (total {:.1} ms):", total * 1e3);
        for (i, (label, s)) in rows.iter().enumerate() {
            println!("{i:>4} {label:<24} {:>9.2} ms {:>5.1}%", s * 1e3, 100.0 * s / total);
        }
    }
    Ok(())
}

fn perturb(
    device: DeviceChoice,
    image: &Path,
    op: Option<&str>,
    gallery: bool,
    intensity: f32,
    seed: u32,
    out: &Path,
) -> Result<()> {
    use autojoin::perturb::{self, Named};
    perturb::check_intensity(intensity)?;
    let named = op.map(Named::parse).transpose()?;
    let (width, height, pixels) = autojoin::plot::load_rgb(image)?;
    let mut backend = device.open()?;
    if gallery {
        perturb::gallery(&mut backend, height, width, &pixels, intensity, seed)?.save_png(out)?;
    } else {
        let spec = named.expect("clap requires --op without --gallery").spec(intensity)?;
        let spec = spec.with_noise_key(autojoin::perturb::rng::rng_key(seed, 0, 0));
        let result = perturb::apply(&mut backend, height, width, &[&pixels], &[spec])?;
        autojoin::plot::save_rgb_png(out, width, height, &result[0])?;
    }
    eprintln!("wrote {}", out.display());
    Ok(())
}

fn bench_perturb(device: DeviceChoice, json: bool, batch: usize) -> Result<()> {
    let mut gpu = match device {
        DeviceChoice::Cpu => None,
        _ => Some(DeviceChoice::Gpu.open()?),
    };
    let figures = bench::perturb(gpu.as_mut(), batch)?;
    if json {
        let j = serde_json::json!({
            "batch_size": batch,
            "adapter": gpu.as_ref().map(|b| b.name()),
            "gpu_img_per_s": figures.gpu_seconds.map(|s| batch as f64 / s),
            "gpu_ms": figures.gpu_seconds.map(|s| s * 1e3),
            "cpu_img_per_s": batch as f64 / figures.cpu_seconds,
            "cpu_ms": figures.cpu_seconds * 1e3,
        });
        println!("{}", serde_json::to_string_pretty(&j).map_err(|e| Error::invalid(e.to_string()))?);
        return Ok(());
    }
    if let Some(s) = figures.gpu_seconds {
        println!("gpu: {:.1} ms per mixed batch of {batch} at 66x200, {:.0} images/s", s * 1e3, batch as f64 / s);
    }
    let s = figures.cpu_seconds;
    println!("cpu reference: {:.1} ms per batch, {:.0} images/s", s * 1e3, batch as f64 / s);
    Ok(())
}

fn load_source(data: &str, skip_bad: bool) -> Result<autojoin::data::Dataset> {
    let source = autojoin::data::Source::parse(data)?;
    let (dataset, report) = autojoin::data::load(&source, skip_bad)?;
    if let Some(summary) = report.summary() {
        eprintln!("warning: {summary}");
    }
    Ok(dataset)
}

fn data(command: DataCommand) -> Result<()> {
    use autojoin::data::{self, synthetic};
    match command {
        DataCommand::Synth { out, count, seed } => {
            if count == 0 {
                return Err(Error::invalid("--count must be positive"));
            }
            let (w, h) = synthetic::SULLYCHEN_SIZE;
            let start = std::time::Instant::now();
            let (pixels, labels) = synthetic::render_many(seed, count, w, h);
            let frames: Vec<Vec<u8>> = pixels.chunks_exact(w * h * 3).map(<[u8]>::to_vec).collect();
            data::write_sullychen(&out, &frames, w, h, &labels)?;
            eprintln!("wrote {count} frames to {} in {:.1} s", out.display(), start.elapsed().as_secs_f64());
        }
        DataCommand::Preview { data, out, count, skip_bad } => {
            data::preview(&load_source(&data, skip_bad)?, count).save_png(&out)?;
            eprintln!("wrote {}", out.display());
        }
        DataCommand::Stats { data, skip_bad } => print!("{}", data::stats_text(&load_source(&data, skip_bad)?)),
    }
    Ok(())
}
