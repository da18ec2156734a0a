//! `autojoin bench`: throughput of kernels, steps, epochs, perturbation, evaluation, attacks.

use autojoin::Result;
use autojoin::bench;
use autojoin::device::DeviceChoice;
use autojoin::named::Named;

use super::print;

#[derive(clap::Subcommand)]
pub enum BenchCommand {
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
        #[arg(long, value_parser = super::flags::choice::<autojoin::models::Model>(), default_value = autojoin::models::Model::Pilotnet.name())]
        model: autojoin::models::Model,
        /// Comma-separated activation precisions to time (default: f32, and f16 where the
        /// adapter has SHADER_F16).
        #[arg(long, value_parser = super::flags::choice::<autojoin::graph::Precision>(), value_delimiter = ',')]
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
        #[arg(long, value_parser = super::flags::choice::<autojoin::train::Method>(), value_delimiter = ',', default_value = "autojoin")]
        methods: Vec<autojoin::train::Method>,
        /// The backbone.
        #[arg(long, value_parser = super::flags::choice::<autojoin::models::Model>(), default_value = autojoin::models::Model::Pilotnet.name())]
        model: autojoin::models::Model,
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
    /// by the training ops, by the Unseen corruptions and by the lighting changes.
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
        /// Comma-separated: clean, single, combined, unseen, rain, lighting, fgsm, pgd.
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

pub fn run(device: DeviceChoice, command: BenchCommand) -> Result<()> {
    match command {
        BenchCommand::Kernels { json, no_cpu, tilings } => print(bench::kernels_report(device, json, !no_cpu, tilings)),
        BenchCommand::Step { json, batch_size, reps, profile, model, precision } => {
            print(bench::step_report(device, json, model, batch_size, reps, profile, &precision))
        }
        BenchCommand::Perturb { json, batch_size } => print(bench::perturb_report(device, json, batch_size)),
        BenchCommand::Eval { json, frames, batch_size, suites } => {
            let suites = autojoin::eval::Suite::parse_list(&suites)?;
            print(bench::eval_report(device, json, frames, batch_size, &suites))
        }
        BenchCommand::Attack { json, batch_size, reps, pgd_steps } => {
            print(bench::attack_report(device, json, batch_size, reps, pgd_steps))
        }
        BenchCommand::Epoch { json, data, batch_size, methods, model } => {
            print(bench::epoch_report(device, json, model, &data, batch_size, &methods))
        }
        BenchCommand::Synth { count } => {
            for ((w, h), s) in bench::synth(count) {
                println!("synthetic {w}x{h}: {:.0} frames/s ({count} frames in {s:.2} s)", count as f64 / s);
            }
            Ok(())
        }
        BenchCommand::All { json, budget_s } => {
            let report = bench::all(device, budget_s, &mut |name| eprintln!("bench all: {name}"))?;
            if json {
                eprint!("{}", report.table());
                println!("{}", serde_json::to_string_pretty(&report.to_json()).expect("JSON values serialise"));
            } else {
                print!("{}", report.table());
            }
            Ok(())
        }
    }
}
