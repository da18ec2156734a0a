//! The `autojoin` command line: parses arguments and calls the library, nothing more.

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use clap::{CommandFactory, FromArgMatches, Parser, Subcommand};

use autojoin::bench;
use autojoin::device::DeviceChoice;
use autojoin::gpu::{AdapterSummary, adapter};
use autojoin::perturb::unseen::Corruption;
use autojoin::perturb::{Perturbation, Spec};
use autojoin::{Error, Result};

#[derive(Parser)]
#[command(name = "autojoin", version, about = "AutoJoin robust steering models on the GPU")]
struct Cli {
    /// Where to run: gpu, cpu (the reference backend) or auto (GPU when an adapter exists).
    #[arg(long, global = true, default_value = "auto")]
    device: DeviceChoice,
    /// GEMM kernels' layout: register-blocked (fastest on lavapipe), staged through workgroup
    /// memory (64x64 tiles, for discrete GPUs), or auto: per kernel shape by a short timed
    /// trial, cached in $XDG_CACHE_HOME/autojoin/tilings.json. Default: auto on GPUs,
    /// registers on CPU drivers.
    #[arg(long, global = true, value_enum)]
    tiling: Option<TilingArg>,
    #[command(subcommand)]
    command: Command,
}

#[derive(Clone, Copy, Debug, clap::ValueEnum)]
enum TilingArg {
    Registers,
    Workgroup,
    Auto,
}

#[derive(Subcommand)]
enum Command {
    /// List GPU adapters and say which one autojoin uses.
    Info,
    /// Measure throughput.
    #[command(subcommand)]
    Bench(BenchCommand),
    /// Train a model (default: AutoJoin on the built-in synthetic set, then evaluate it).
    Train(TrainArgs),
    /// Evaluate a run's best model: MA and MAE on each case of the suites (default Clean, Single,
    /// Combined and Unseen).
    Eval(EvalArgs),
    /// Train several methods alike (into OUT/<method>/), evaluate each on the same test frames,
    /// and write one table of them (comparison.md, .json, .csv, .png). A rerun trains and
    /// evaluates only what is missing.
    Compare(autojoin::compare::CompareConfig),
    /// One of the paper's ablation studies: AutoJoin variants trained and evaluated alike, in one
    /// table (default --out runs/ablate-STUDY).
    Ablate {
        /// The study to run.
        #[arg(long, value_enum)]
        study: autojoin::compare::ablate::Study,
        #[command(flatten)]
        shared: autojoin::compare::Shared,
    },
    /// Write one adversarial image (FGSM or PGD, at the network's 200x66) crafted on a run's best
    /// model, and print that model's prediction before and after.
    Attack {
        /// The run whose model crafts the image.
        #[arg(long)]
        run: PathBuf,
        /// The clean image to attack (PNG, JPEG, ...; resized to 200x66).
        #[arg(long)]
        image: PathBuf,
        /// The image's true steering-wheel angle in degrees (what the attack moves away from).
        #[arg(long, allow_negative_numbers = true)]
        label: f32,
        /// FGSM (one signed-gradient step of epsilon) or PGD (--pgd-steps projected steps from a
        /// random start).
        #[arg(long, value_enum)]
        method: autojoin::eval::AttackMethod,
        /// L-infinity radius, pixels in [0, 1].
        #[arg(long, allow_negative_numbers = true)]
        epsilon: f32,
        /// PGD's steps, each of 2.5 epsilon / steps.
        #[arg(long, default_value_t = autojoin::eval::PGD_STEPS)]
        pgd_steps: usize,
        /// Seed of PGD's random start.
        #[arg(long, default_value_t = 0)]
        seed: u32,
        /// Output image (.png or .jpg).
        #[arg(long)]
        out: PathBuf,
        /// Print the predictions before and after as one JSON object instead of text.
        #[arg(long)]
        json: bool,
    },
    /// Steering angles (wheel degrees) of images, from a run's best model.
    Predict {
        /// The run folder (`train --out`) whose best model predicts.
        #[arg(long)]
        run: PathBuf,
        /// Print one JSON object instead of text.
        #[arg(long)]
        json: bool,
        #[arg(required = true)]
        images: Vec<PathBuf>,
    },
    /// Make, look at and summarise data sets.
    #[command(subcommand)]
    Data(DataCommand),
    /// Make what the project ships besides code (`frost`: our five frost textures for the
    /// Unseen suite, as committed in assets/frost/).
    Assets {
        #[arg(value_enum)]
        what: Asset,
        /// The folder to write.
        #[arg(long, default_value = "assets/frost")]
        out: PathBuf,
    },
    /// Perturb an image with one op (or write the gallery of all 15, or of the eight Unseen
    /// corruptions).
    Perturb {
        /// Input image (PNG, JPEG, ...).
        #[arg(long)]
        image: PathBuf,
        /// A training op (r_darker ... v_lighter, noise, blur, distort), combined_1 ...
        /// combined_6, or an Unseen corruption (jpeg, pixelate, fog, frost, snow, motion_blur,
        /// zoom_blur, rain).
        #[arg(long, required_unless_present = "gallery")]
        op: Option<String>,
        /// Write one labelled grid of the clean image and all 15 ops (with --unseen: the eight
        /// Unseen corruptions at --severity).
        #[arg(long, conflicts_with = "op")]
        gallery: bool,
        /// The gallery shows the Unseen corruptions.
        #[arg(long, requires = "gallery")]
        unseen: bool,
        /// Intensity of a training op, in [0, 1.5] (the training range is [0, 1]; default 0.5).
        #[arg(long, allow_negative_numbers = true)]
        intensity: Option<f32>,
        /// Severity of an Unseen corruption, 1 ..= 5 (default 3).
        #[arg(long)]
        severity: Option<u32>,
        /// Seed of the random draws (noise, fog, frost, snow, motion, rain).
        #[arg(long, default_value_t = 0)]
        seed: u32,
        /// ImageNet-C's frost textures folder instead of the project's own.
        #[arg(long)]
        frost_textures: Option<PathBuf>,
        /// Output PNG.
        #[arg(long)]
        out: PathBuf,
    },
}

#[derive(clap::ValueEnum, Clone, Copy)]
enum Asset {
    Frost,
}

#[derive(clap::Args, Clone)]
struct TrainArgs {
    #[command(flatten)]
    config: autojoin::train::TrainConfig,
    /// Continue the run in --out from its checkpoint, with its own settings (--epochs may extend
    /// it; any other setting given must match the run's).
    #[arg(long)]
    resume: bool,
    /// Replace the run --out holds (its model, checkpoint, log and reports are deleted).
    #[arg(long, conflicts_with = "resume")]
    force: bool,
    /// Start from a named set of settings (flags given explicitly still win): `paper` is the
    /// paper's long run (batch 128, lr 1e-4, lambda 1 and 10, 500 epochs).
    #[arg(long, value_enum, conflicts_with = "resume")]
    preset: Option<autojoin::train::Preset>,
    /// Skip the evaluation after training.
    #[arg(long)]
    no_eval: bool,
    /// Test frames the evaluation after training uses.
    #[arg(long, default_value_t = 256)]
    eval_limit: usize,
}

/// `autojoin eval` flags.
#[derive(clap::Args)]
struct EvalArgs {
    /// The run folder (`train --out`) whose best model is evaluated.
    #[arg(long)]
    run: PathBuf,
    /// Evaluate on all of this source instead of the run's own test split.
    #[arg(long)]
    data: Option<String>,
    /// Comma-separated: clean, single, combined, unseen, rain, fgsm, pgd.
    #[arg(long, default_value = autojoin::eval::Suite::DEFAULT)]
    suite: String,
    /// A folder with ImageNet-C's frost1.png .. frost5.jpg (e.g. an installed imagecorruptions
    /// package's `frost/`) for the frost cases, instead of the project's own textures.
    #[arg(long)]
    frost_textures: Option<PathBuf>,
    /// At most this many test frames.
    #[arg(long)]
    limit: Option<usize>,
    /// Also write the report as JSON here.
    #[arg(long)]
    json: Option<PathBuf>,
    /// Skip missing or corrupt images and malformed lines (and say which).
    #[arg(long)]
    skip_bad: bool,
    /// Craft the FGSM/PGD images on this run's model (transfer); without it, on the model under
    /// test (white-box).
    #[arg(long)]
    attack_from: Option<PathBuf>,
    /// FGSM/PGD radii (L-infinity, pixels in [0, 1]).
    #[arg(long, value_delimiter = ',', default_values_t = autojoin::eval::EPSILONS)]
    epsilons: Vec<f32>,
    /// PGD's steps, each of 2.5 epsilon / steps.
    #[arg(long, default_value_t = autojoin::eval::PGD_STEPS)]
    pgd_steps: usize,
}

#[derive(Subcommand)]
enum DataCommand {
    /// Write a SullyChen-format folder (455x256 JPEG frames and data.txt) of synthetic scenes.
    Synth {
        /// The folder to write.
        #[arg(long)]
        out: PathBuf,
        /// Frames to write.
        #[arg(long, default_value_t = 1000)]
        count: usize,
        /// Seed of the scenes.
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Frames at the network's 200x66 instead of SullyChen's 455x256.
        #[arg(long)]
        network_size: bool,
    },
    /// Write a grid of frames labelled with their angles.
    Preview {
        /// synthetic, synthetic:COUNT, a SullyChen folder or a .csv index.
        #[arg(long, default_value = "synthetic:16")]
        data: String,
        /// Output PNG.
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
        /// synthetic, synthetic:COUNT, a SullyChen folder or a .csv index.
        #[arg(long, default_value = "synthetic")]
        data: String,
        /// Skip missing or corrupt images and malformed lines (and say which).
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
        /// Print one JSON object instead of a table.
        #[arg(long)]
        json: bool,
        /// Images per batch.
        #[arg(long, default_value_t = 128)]
        batch_size: usize,
        /// Timed steps per graph (the median is reported).
        #[arg(long, default_value_t = 5)]
        reps: usize,
        /// Also list the GPU time of every dispatch of the AutoJoin step.
        #[arg(long)]
        profile: bool,
        /// The backbone.
        #[arg(long, value_enum, default_value = "pilotnet")]
        model: autojoin::nn::Model,
        /// Comma-separated activation precisions to time (default: f32, and f16 where the
        /// adapter has SHADER_F16).
        #[arg(long, value_enum, value_delimiter = ',')]
        precision: Vec<autojoin::graph::Precision>,
    },
    /// Wall time of one epoch of Standard and of each method (default AutoJoin) on the same data and batch size (the
    /// second of two, once the driver has compiled every pipeline).
    Epoch {
        /// Print one JSON object instead of a table.
        #[arg(long)]
        json: bool,
        /// synthetic, synthetic:COUNT, a SullyChen folder or a .csv index.
        #[arg(long, default_value = "synthetic:1500")]
        data: String,
        /// Images per batch.
        #[arg(long, default_value_t = 128)]
        batch_size: usize,
        /// Methods to time beside Standard.
        #[arg(long, value_delimiter = ',', default_value = "autojoin")]
        methods: Vec<autojoin::train::Method>,
        /// The backbone.
        #[arg(long, value_enum, default_value = "pilotnet")]
        model: autojoin::nn::Model,
    },
    /// FGSM and PGD crafting time per batch beside one Standard training step of the same batch.
    Attack {
        /// Print one JSON object instead of a table.
        #[arg(long)]
        json: bool,
        /// Images per batch.
        #[arg(long, default_value_t = 128)]
        batch_size: usize,
        /// Timed batches per attack (the median is reported).
        #[arg(long, default_value_t = 3)]
        reps: usize,
        /// PGD's steps, each of 2.5 epsilon / steps.
        #[arg(long, default_value_t = autojoin::eval::PGD_STEPS)]
        pgd_steps: usize,
    },
    /// Frames/s of the synthetic scene generator at 455x256 and 200x66 on all cores.
    Synth {
        /// Frames to generate at each size.
        #[arg(long, default_value_t = 2000)]
        count: usize,
    },
    /// Perturbed images/s at 66x200 for a mixed batch (every image its own op and intensity),
    /// by the training ops and by the Unseen corruptions.
    Perturb {
        /// Print one JSON object instead of a table.
        #[arg(long)]
        json: bool,
        /// Images per batch.
        #[arg(long, default_value_t = 128)]
        batch_size: usize,
    },
    /// Test images/s of the evaluation: synthetic frames through every case of the suites, on a
    /// PilotNet trained one epoch (the timing starts at the first case).
    Eval {
        /// Print one JSON object instead of a table.
        #[arg(long)]
        json: bool,
        /// Synthetic test frames.
        #[arg(long, default_value_t = 256)]
        frames: usize,
        /// Images per batch.
        #[arg(long, default_value_t = 128)]
        batch_size: usize,
        /// Comma-separated: clean, single, combined, unseen, rain, fgsm, pgd.
        #[arg(long, default_value = autojoin::eval::Suite::DEFAULT)]
        suites: String,
    },
    /// Every benchmark (kernels, PilotNet and ResNet-50 steps, perturbation, evaluation, epochs,
    /// attacks), each sized to what is left of the budget: a table, or one JSON document with
    /// --json (the table then goes to stderr).
    All {
        /// Print one JSON object instead of a table.
        #[arg(long)]
        json: bool,
        /// Seconds the whole run may take (about; the kernels and a PilotNet step always run).
        #[arg(long, default_value_t = 600.0, allow_negative_numbers = true)]
        budget_s: f64,
    },
}

fn main() -> ExitCode {
    let matches = Cli::command().get_matches();
    let cli = Cli::from_arg_matches(&matches).unwrap_or_else(|e| e.exit());
    let given = given_settings(&matches);
    use autojoin::gpu::TilingMode;
    autojoin::gpu::set_default_tiling(cli.tiling.map(|t| match t {
        TilingArg::Registers => TilingMode::Registers,
        TilingArg::Workgroup => TilingMode::Staged,
        TilingArg::Auto => TilingMode::Auto,
    }));
    match run(cli, &given) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e}");
            ExitCode::FAILURE
        }
    }
}

/// The settings of the subcommand given on the command line (not defaults), by field name.
fn given_settings(matches: &clap::ArgMatches) -> Vec<String> {
    let Some((_, sub)) = matches.subcommand() else {
        return Vec::new();
    };
    sub.ids()
        .filter(|id| sub.value_source(id.as_str()) == Some(clap::parser::ValueSource::CommandLine))
        .map(|id| id.as_str().to_string())
        .collect()
}

fn run(cli: Cli, given: &[String]) -> Result<()> {
    match cli.command {
        Command::Info => info(cli.device),
        Command::Bench(BenchCommand::Kernels { json, no_cpu, tilings }) => {
            print(bench::kernels_report(cli.device, json, !no_cpu, tilings))
        }
        Command::Bench(BenchCommand::Step { json, batch_size, reps, profile, model, precision }) => {
            print(bench::step_report(cli.device, json, model, batch_size, reps, profile, &precision))
        }
        Command::Bench(BenchCommand::Perturb { json, batch_size }) => {
            print(bench::perturb_report(cli.device, json, batch_size))
        }
        Command::Bench(BenchCommand::Eval { json, frames, batch_size, suites }) => {
            let suites = autojoin::eval::Suite::parse_list(&suites)?;
            print(bench::eval_report(cli.device, json, frames, batch_size, &suites))
        }
        Command::Bench(BenchCommand::All { json, budget_s }) => {
            if cli.device == autojoin::device::DeviceChoice::Cpu {
                return Err(autojoin::Error::invalid("bench all times the GPU; run it without --device cpu"));
            }
            let report = bench::all(budget_s, &mut |name| eprintln!("bench all: {name}"))?;
            if json {
                eprint!("{}", report.table());
                println!("{}", serde_json::to_string_pretty(&report.to_json()).expect("JSON values serialise"));
            } else {
                print!("{}", report.table());
            }
            Ok(())
        }
        Command::Data(command) => data(command),
        Command::Assets { what: Asset::Frost, out } => {
            for path in autojoin::perturb::unseen::frost::write_all(&out)? {
                eprintln!("wrote {}", path.display());
            }
            Ok(())
        }
        Command::Train(args) => train(cli.device, args, given),
        Command::Eval(args) => eval(cli.device, args),
        Command::Compare(config) => compare(cli.device, &config),
        Command::Ablate { study, mut shared } => {
            if !given.iter().any(|g| g == "out") {
                let name = clap::ValueEnum::to_possible_value(&study).expect("every study has a name");
                shared.out = PathBuf::from(format!("runs/ablate-{}", name.get_name()));
            }
            ablate(cli.device, study, &shared)
        }
        Command::Attack { run, image, label, method, epsilon, pgd_steps, seed, out, json } => {
            autojoin::plot::image_format(&out)?;
            autojoin::fsutil::check_not_an_input(&out, &[&image])?;
            let a = autojoin::eval::attack_image(&run, &image, label, method, epsilon, pgd_steps, seed, cli.device)?;
            autojoin::plot::save_rgb(&out, autojoin::frame::WIDTH, autojoin::frame::HEIGHT, &a.image)?;
            if json {
                let j = serde_json::json!({"out": out.display().to_string(), "method": method.name(),
                    "epsilon": epsilon, "label": label, "before": a.before, "after": a.after});
                println!("{j}");
            } else {
                println!("{}: prediction {:.2} -> {:.2} degrees (true {label:.2})", out.display(), a.before, a.after);
            }
            Ok(())
        }
        Command::Predict { run, json, images } => predict(cli.device, &run, json, &images),
        Command::Bench(BenchCommand::Attack { json, batch_size, reps, pgd_steps }) => {
            print(bench::attack_report(cli.device, json, batch_size, reps, pgd_steps))
        }
        Command::Bench(BenchCommand::Epoch { json, data, batch_size, methods, model }) => {
            print(bench::epoch_report(cli.device, json, model, &data, batch_size, &methods))
        }
        Command::Bench(BenchCommand::Synth { count }) => {
            for ((w, h), s) in bench::synth(count) {
                println!("synthetic {w}x{h}: {:.0} frames/s ({count} frames in {s:.2} s)", count as f64 / s);
            }
            Ok(())
        }
        Command::Perturb { image, op, gallery, unseen, intensity, severity, seed, frost_textures, out } => {
            let request = PerturbRequest { op, gallery, unseen, intensity, severity, seed, frost_textures };
            perturb(cli.device, &image, &request, &out)
        }
    }
}

fn print(report: Result<String>) -> Result<()> {
    print!("{}", report?);
    Ok(())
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

struct PerturbRequest {
    op: Option<String>,
    gallery: bool,
    unseen: bool,
    intensity: Option<f32>,
    severity: Option<u32>,
    seed: u32,
    frost_textures: Option<PathBuf>,
}

/// What `perturb` applies: a training op at an intensity, or a corruption at a severity (the
/// other knob is refused with the right one named).
enum Knob {
    Training(autojoin::perturb::Named, f32),
    Unseen(Option<Corruption>, u32),
}

impl PerturbRequest {
    fn knob(&self) -> Result<Knob> {
        use autojoin::perturb::{self, Named};
        let corruption = self.op.as_deref().and_then(Corruption::by_name);
        if corruption.is_some() || self.unseen {
            if self.intensity.is_some() {
                let what = corruption.map_or("the Unseen gallery".to_string(), |c| c.name().to_string());
                return Err(Error::invalid(format!("{what} takes --severity 1..5, not --intensity")));
            }
            let severity = self.severity.unwrap_or(3);
            autojoin::perturb::unseen::check_severity(severity)?;
            return Ok(Knob::Unseen(corruption, severity));
        }
        if self.severity.is_some() {
            let what = self.op.clone().unwrap_or_else(|| "the gallery of training ops".into());
            return Err(Error::invalid(format!("{what} takes --intensity (0 ..= 1.5), not --severity")));
        }
        let intensity = self.intensity.unwrap_or(0.5);
        perturb::check_intensity(intensity)?;
        let named = match self.op.as_deref() {
            Some(op) => Named::parse(op).map_err(|e| {
                let unseen: Vec<&str> = Corruption::ALL.iter().map(|c| c.name()).collect();
                Error::invalid(format!("{e}; Unseen corruptions: {}", unseen.join(", ")))
            })?,
            None => Named::Perturbation(autojoin::perturb::Perturbation::Noise),
        };
        Ok(Knob::Training(named, intensity))
    }
}

fn perturb(device: DeviceChoice, image: &Path, request: &PerturbRequest, out: &Path) -> Result<()> {
    let knob = request.knob()?;
    autojoin::plot::image_format(out)?;
    autojoin::fsutil::check_not_an_input(out, &[image])?;
    let (width, height, pixels) = autojoin::plot::load_rgb(image)?;
    let mut backend = device.open()?;
    let seed = request.seed;
    match knob {
        Knob::Training(named, intensity) if !request.gallery => {
            let spec = named.spec(intensity)?.with_noise_key(autojoin::perturb::rng::rng_key(seed, 0, 0));
            let result = autojoin::ops::perturb::apply(&mut backend, height, width, &[&pixels], &[spec])?;
            autojoin::plot::save_rgb(out, width, height, &result[0])?;
        }
        Knob::Training(_, intensity) => {
            gallery_grid(&mut backend, height, width, &pixels, intensity, seed)?.save(out)?
        }
        Knob::Unseen(corruption, severity) => {
            let textures = autojoin::perturb::unseen::frost::Textures::load(request.frost_textures.as_deref())?;
            let corruptions = match corruption {
                Some(c) => vec![c],
                None => Corruption::ALL.to_vec(),
            };
            let images = vec![pixels.as_slice(); corruptions.len()];
            let cases: Vec<(Corruption, u32)> = corruptions.iter().map(|&c| (c, severity)).collect();
            let key = autojoin::perturb::rng::rng_key(seed, 0, 0);
            let results = autojoin::ops::corrupt::apply(&mut backend, height, width, &images, &cases, key, &textures)?;
            if request.gallery {
                let names =
                    std::iter::once("clean".to_string()).chain(corruptions.iter().map(|c| c.name().to_string()));
                let tiles: Vec<(String, &[u8])> =
                    names.zip(std::iter::once(pixels.as_slice()).chain(results.iter().map(|r| r.as_slice()))).collect();
                let title = format!("Unseen corruptions at severity {severity}");
                gallery_canvas(width, height, &title, &tiles).save(out)?;
            } else {
                autojoin::plot::save_rgb(out, width, height, &results[0])?;
            }
        }
    }
    eprintln!("wrote {}", out.display());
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
        DataCommand::Synth { out, count, seed, network_size } => {
            let size = if network_size {
                (autojoin::frame::WIDTH, autojoin::frame::HEIGHT)
            } else {
                synthetic::SULLYCHEN_SIZE
            };
            let start = std::time::Instant::now();
            data::write_synthetic(&out, count, seed, size)?;
            eprintln!("wrote {count} frames to {} in {:.1} s", out.display(), start.elapsed().as_secs_f64());
        }
        DataCommand::Preview { data, out, count, skip_bad } => {
            autojoin::plot::image_format(&out)?;
            data::preview(&load_source(&data, skip_bad)?, count).save(&out)?;
            eprintln!("wrote {}", out.display());
        }
        DataCommand::Stats { data, skip_bad } => {
            print!("{}", data::stats_text(&load_source(&data, skip_bad)?));
            if let data::Source::Synthetic { count, seed } = data::Source::parse(&data)? {
                let best = autojoin::eval::synthetic_best_possible(seed, 0..count);
                println!(
                    "best possible: MA {:.1} %, MAE {:.2} (each label depends on a lookahead of 8-14 m the image \
                     does not show)",
                    best.ma, best.mae
                );
            }
        }
    }
    Ok(())
}

/// A progress bar per epoch on a terminal; one line per epoch otherwise.
struct Bar {
    bar: Option<indicatif::ProgressBar>,
    batch: usize,
    loss: Option<f32>,
}

impl autojoin::train::Progress for Bar {
    fn epoch_start(&mut self, epoch: usize, steps: usize) {
        use std::io::IsTerminal;
        if std::io::stderr().is_terminal() {
            let bar = indicatif::ProgressBar::new((steps * self.batch) as u64);
            bar.set_style(
                indicatif::ProgressStyle::with_template("epoch {prefix} {bar:30} {pos}/{len} img, eta {eta}, {msg}")
                    .expect("valid template"),
            );
            bar.set_prefix(epoch.to_string());
            self.bar = Some(bar);
            self.loss = None;
        }
    }
    fn step(&mut self, done: usize, c: f32, loss: Option<f32>) {
        if let Some(bar) = &self.bar {
            bar.set_position((done * self.batch) as u64);
            self.loss = loss.or(self.loss);
            let rate = bar.position() as f64 / bar.elapsed().as_secs_f64().max(1e-9);
            let loss = self.loss.map_or(String::new(), |l| format!(", loss {l:.4}"));
            bar.set_message(format!("{rate:.1} img/s, c {c:.1}{loss}"));
        }
    }
    fn epoch_end(&mut self, l: &autojoin::train::EpochLog) {
        if let Some(bar) = self.bar.take() {
            bar.finish_and_clear();
        }
        let parts: Vec<String> = l.train.iter().map(|(name, v)| format!("{name} {v:.4}")).collect();
        let scale = l.loss_scale.map_or(String::new(), |(scale, skipped)| {
            format!(", loss scale {scale} ({skipped} step{} skipped)", if skipped == 1 { "" } else { "s" })
        });
        eprintln!(
            "epoch {:>3}: train {:.4} ({}), validation {:.4}{}, c {:.1}, {:.1} s, {:.*} img/s{scale}",
            l.epoch,
            l.train_total,
            parts.join(", "),
            l.validation,
            if l.new_best { " (best)" } else { "" },
            l.c,
            l.seconds,
            // Slow runs (a ResNet-50 on a CPU driver) still show a rate.
            if l.images_per_second < 10.0 { 2 } else { 0 },
            l.images_per_second
        );
    }
}

fn train(device: DeviceChoice, a: TrainArgs, given: &[String]) -> Result<()> {
    use autojoin::train::{self as t, TrainConfig};
    if a.eval_limit == 0 && !a.no_eval {
        return Err(Error::invalid("--eval-limit must be positive (or pass --no-eval)"));
    }
    let start = match (a.resume, a.force) {
        (true, _) => t::Start::Resume,
        (_, true) => t::Start::Replace,
        _ => t::Start::New,
    };
    let given: Vec<&str> = given.iter().map(String::as_str).collect();
    let config = match (a.resume, a.preset) {
        (true, _) => TrainConfig::for_resume(&a.config, &given)?,
        (false, Some(preset)) => preset.apply(&a.config, &given),
        (false, None) => a.config,
    };
    config.validate()?;
    let longer = t::TrainConfig { epochs: config.epochs + 1, ..config.clone() };
    if given.contains(&"epochs") && longer.total_epochs() == config.total_epochs() {
        return Err(Error::invalid(format!(
            "--epochs does not set how long --method {} trains; its own {} do",
            config.method.name(),
            config.method.recipe().settings().join(", ")
        )));
    }
    eprintln!(
        "training {} on {} for {} epochs, batch {}, into {}",
        config.method.name(),
        config.data,
        config.total_epochs(),
        config.batch_size,
        config.out.display()
    );
    let outcome = t::train(&config, None, device, start, &mut Bar { bar: None, batch: config.batch_size, loss: None })?;
    let memory = outcome
        .gpu_storage_bytes
        .map_or(String::new(), |b| format!(", {:.0} MiB of GPU storage (data included)", autojoin::bench::mib(b)));
    eprintln!(
        "trained on {}{memory}; best weights in {}",
        outcome.adapter,
        outcome.run_dir.join(autojoin::run::MODEL).display()
    );
    if !a.no_eval {
        let request =
            autojoin::eval::EvalRequest { limit: Some(a.eval_limit), skip_bad: config.skip_bad, ..Default::default() };
        evaluate_and_report(device, &outcome.run_dir, request, None)?;
    }
    Ok(())
}

/// Training bars as `train` shows them, an evaluation bar, and a line per stage.
struct CompareBar {
    train: Bar,
    eval: EvalBar,
}

impl autojoin::train::Progress for CompareBar {
    fn epoch_start(&mut self, epoch: usize, steps: usize) {
        self.train.epoch_start(epoch, steps)
    }
    fn step(&mut self, done: usize, c: f32, loss: Option<f32>) {
        self.train.step(done, c, loss)
    }
    fn epoch_end(&mut self, log: &autojoin::train::EpochLog) {
        self.train.epoch_end(log)
    }
}

impl autojoin::compare::Progress for CompareBar {
    fn stage(&mut self, k: usize, n: usize, method: &str, what: &str) {
        self.eval.finish();
        eprintln!("[{}/{n}] {method}: {what}", k + 1);
    }
    fn case(&mut self, k: usize, n: usize, name: &str) {
        self.eval.case(k, n, name)
    }
}

/// An evaluation's progress: a bar (case, ETA) on a terminal; otherwise a line at every tenth
/// of the cases, so that a log shows a long evaluation moving.
#[derive(Default)]
struct EvalBar {
    bar: Option<indicatif::ProgressBar>,
    started: Option<std::time::Instant>,
    next_line: usize,
}

impl EvalBar {
    /// Case `k` (from 0) of `n`, named `name`, starts.
    fn case(&mut self, k: usize, n: usize, name: &str) {
        use std::io::IsTerminal;
        if !std::io::stderr().is_terminal() {
            if k == 0 {
                (self.started, self.next_line) = (Some(std::time::Instant::now()), 0);
            }
            if k >= self.next_line {
                let seconds = self.started.map_or(0.0, |t| t.elapsed().as_secs_f64());
                eprintln!("evaluating: case {}/{n} ({name}), {seconds:.0} s in", k + 1);
                self.next_line = k + n.div_ceil(10);
            }
            return;
        }
        let bar = self.bar.get_or_insert_with(|| {
            let bar = indicatif::ProgressBar::new(n as u64);
            bar.set_style(
                indicatif::ProgressStyle::with_template("evaluating {bar:30} {pos}/{len} cases, eta {eta}: {msg}")
                    .expect("valid template"),
            );
            bar
        });
        bar.set_length(n as u64);
        bar.set_position(k as u64);
        bar.set_message(name.to_string());
    }

    fn finish(&mut self) {
        if let Some(bar) = self.bar.take() {
            bar.finish_and_clear();
        }
    }
}

fn compare(device: DeviceChoice, config: &autojoin::compare::CompareConfig) -> Result<()> {
    let mut progress = CompareBar {
        train: Bar { bar: None, batch: config.shared.batch_size(), loss: None },
        eval: EvalBar::default(),
    };
    let comparison = autojoin::compare::run(config, device, &mut progress)?;
    report_comparison(progress, &comparison, &config.shared)
}

fn ablate(
    device: DeviceChoice,
    study: autojoin::compare::ablate::Study,
    shared: &autojoin::compare::Shared,
) -> Result<()> {
    let mut progress =
        CompareBar { train: Bar { bar: None, batch: shared.batch_size(), loss: None }, eval: EvalBar::default() };
    let comparison = autojoin::compare::ablate::run(study, shared, device, &mut progress)?;
    report_comparison(progress, &comparison, shared)
}

/// Print the comparison's table and say where its files went.
fn report_comparison(
    mut progress: CompareBar,
    comparison: &autojoin::compare::Comparison,
    shared: &autojoin::compare::Shared,
) -> Result<()> {
    progress.eval.finish();
    print!("{}", autojoin::compare::render_markdown(comparison));
    let files = autojoin::compare::COMPARISON_FILES.map(|f| shared.out.join(f).display().to_string());
    eprintln!("wrote {}", files.join(", "));
    Ok(())
}

fn eval(device: DeviceChoice, a: EvalArgs) -> Result<()> {
    use autojoin::eval::{AttackSettings, EvalRequest, Suite};
    if let Some(path) = &a.json {
        let dir = path.parent().filter(|d| !d.as_os_str().is_empty()).unwrap_or(Path::new("."));
        if !dir.is_dir() {
            return Err(Error::invalid(format!(
                "--json {}: the folder {} does not exist",
                path.display(),
                dir.display()
            )));
        }
    }
    let request = EvalRequest {
        data: None,
        source: a.data,
        suites: Suite::parse_list(&a.suite)?,
        limit: a.limit,
        skip_bad: a.skip_bad,
        attacks: AttackSettings { from: a.attack_from, epsilons: a.epsilons, pgd_steps: a.pgd_steps },
        frost_textures: a.frost_textures,
    };
    request.attacks.validate()?;
    evaluate_and_report(device, &a.run, request, a.json.as_deref())
}

/// Evaluate with its progress shown (see [`EvalBar`]), write the reports, print the table.
fn evaluate_and_report(
    device: DeviceChoice,
    run: &Path,
    request: autojoin::eval::EvalRequest,
    json: Option<&Path>,
) -> Result<()> {
    use autojoin::eval;
    let mut bar = EvalBar::default();
    let report = eval::evaluate(run, request, device, &mut |k, n, name| bar.case(k, n, name))?;
    bar.finish();
    eval::write_reports(&report)?;
    if let Some(path) = json {
        autojoin::fsutil::write_json(path, &report.to_json())?;
    }
    print!("{}", eval::render_table(&report));
    eprintln!("reports: {}", autojoin::run::REPORT_FILES.map(|f| run.join(f).display().to_string()).join(", "));
    Ok(())
}

fn predict(device: DeviceChoice, run: &Path, json: bool, images: &[PathBuf]) -> Result<()> {
    let angles = autojoin::eval::predict(run, images, device)?;
    if json {
        let list: Vec<_> = images
            .iter()
            .zip(&angles)
            .map(|(i, a)| serde_json::json!({"image": i.display().to_string(), "angle": a}))
            .collect();
        println!("{}", serde_json::json!({ "predictions": list }));
    } else {
        for (i, a) in images.iter().zip(angles) {
            println!("{}\t{a:.2}", i.display());
        }
    }
    Ok(())
}

/// The paper's sample figure: the clean image and all 15 ops at `intensity`, labelled, in a
/// 4 x 4 grid.
fn gallery_grid(
    backend: &mut autojoin::ops::Backend,
    height: usize,
    width: usize,
    image: &[u8],
    intensity: f32,
    seed: u32,
) -> Result<autojoin::plot::Canvas> {
    let mut specs = vec![Spec::IDENTITY];
    specs.extend(
        Perturbation::ALL
            .iter()
            .enumerate()
            .map(|(i, op)| op.spec(intensity).with_noise_key(autojoin::perturb::rng::rng_key(seed, 0, i as u32))),
    );
    let images = vec![image; specs.len()];
    let results = autojoin::ops::perturb::apply(backend, height, width, &images, &specs)?;
    let names = std::iter::once("clean".to_string()).chain(Perturbation::ALL.iter().map(|o| o.name()));
    let tiles: Vec<(String, &[u8])> = names.zip(results.iter().map(|r| r.as_slice())).collect();
    Ok(gallery_canvas(width, height, &format!("autojoin perturbations at intensity {intensity}"), &tiles))
}

/// Labelled images, four to a row, under a title.
fn gallery_canvas(width: usize, height: usize, title: &str, tiles: &[(String, &[u8])]) -> autojoin::plot::Canvas {
    use autojoin::plot::{BLACK, CHAR_HEIGHT, Canvas, WHITE};
    let scale = if width >= 300 { 2 } else { 1 };
    let (gap, label) = (6, CHAR_HEIGHT * scale + 6);
    let top = 2 * CHAR_HEIGHT * scale + 10;
    let cols = 4;
    let rows = tiles.len().div_ceil(cols);
    let mut canvas = Canvas::new(cols * (width + gap) + gap, top + rows * (height + label + gap) + gap, WHITE);
    canvas.text(gap, 6, title, BLACK, 2 * scale);
    for (i, (name, img)) in tiles.iter().enumerate() {
        let x = gap + (i % cols) * (width + gap);
        let y = top + (i / cols) * (height + label + gap);
        canvas.blit(x, y, width, height, img);
        canvas.text(x, y + height + 3, name, BLACK, scale);
    }
    canvas
}

#[cfg(test)]
mod tests {
    use super::*;

    /// `--help` explains every flag of every command (a positional argument's name may do).
    #[test]
    fn every_flag_says_what_it_does() {
        fn undocumented(cmd: &clap::Command, path: &str, found: &mut Vec<String>) {
            for arg in cmd.get_arguments() {
                let builtin = matches!(arg.get_id().as_str(), "help" | "version");
                if arg.get_long().is_some() && !builtin && arg.get_help().is_none() {
                    found.push(format!("{path} --{}", arg.get_long().unwrap_or_default()));
                }
            }
            for sub in cmd.get_subcommands() {
                undocumented(sub, &format!("{path} {}", sub.get_name()), found);
            }
        }
        let mut found = Vec::new();
        undocumented(&Cli::command(), "autojoin", &mut found);
        assert!(found.is_empty(), "flags without help: {found:?}");
    }
}
