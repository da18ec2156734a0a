//! The `autojoin` command line: parses arguments and calls the library, nothing more. Each
//! command's flags and code are one file in `cli/`.

mod cli;

use std::process::ExitCode;

use clap::{CommandFactory, FromArgMatches, Parser, Subcommand};

use autojoin::device::DeviceChoice;

#[derive(Parser)]
#[command(name = "autojoin", version, about = "AutoJoin robust steering models on the GPU")]
struct Cli {
    /// auto (a real GPU, else native CPU), gpu (any adapter, lavapipe too), cpu (native) or reference
    #[arg(long, global = true, default_value = "auto")]
    device: DeviceChoice,
    /// GEMM kernels' layout: register-blocked (fastest on lavapipe), staged through workgroup
    /// memory (64x64 tiles, for discrete GPUs), or auto: per kernel shape by a short timed
    /// trial, cached in $XDG_CACHE_HOME/autojoin/tilings.json. Default: auto on GPUs,
    /// registers on CPU drivers.
    #[arg(long, global = true, value_enum)]
    tiling: Option<cli::TilingArg>,
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// List GPU adapters and say which one autojoin uses.
    Info,
    /// Measure throughput.
    #[command(subcommand)]
    Bench(cli::bench::BenchCommand),
    /// Train a model (default: AutoJoin on the built-in synthetic set, then evaluate it).
    Train(cli::train::TrainArgs),
    /// Evaluate a run's best model: MA and MAE on each case of the suites (default Clean, Single,
    /// Combined and Unseen).
    Eval(cli::eval::EvalArgs),
    /// Train several methods alike (into OUT/<method>/), evaluate each on the same test frames,
    /// and write one table of them (comparison.md, .json, .csv, .png). A rerun trains and
    /// evaluates only what is missing.
    Compare(cli::flags::CompareFlags),
    /// One of the paper's ablation studies: AutoJoin variants trained and evaluated alike, in one
    /// table (default --out runs/ablate-STUDY).
    Ablate(cli::compare::AblateArgs),
    /// Write one adversarial image (FGSM or PGD, at the network's 200x66) crafted on a run's best
    /// model, and print that model's prediction before and after.
    Attack(cli::predict::AttackArgs),
    /// Steering angles (wheel degrees) of images, from a run's best model.
    Predict(cli::predict::PredictArgs),
    /// Write a run's best model as ONNX (input N x 3 x 66 x 200 in [0, 1], output wheel degrees).
    Export(cli::export::ExportArgs),
    /// Make, look at and summarise data sets.
    #[command(subcommand)]
    Data(cli::data::DataCommand),
    /// Make what the project ships besides code (`frost`: our five frost textures for the
    /// Unseen suite, as committed in assets/frost/).
    Assets(cli::perturb::AssetsArgs),
    /// Perturb an image with one op (or write the gallery of all 15 or of the 8 Unseen ones).
    Perturb(cli::perturb::PerturbArgs),
    /// What a run's network looks at (VisualBackProp), over clean and perturbed images.
    Explain(cli::explain::ExplainArgs),
}

fn main() -> ExitCode {
    let matches = Cli::command().get_matches();
    let cli = Cli::from_arg_matches(&matches).unwrap_or_else(|e| e.exit());
    cli::init(cli.tiling);
    let given = cli::given_settings(&matches);
    let device = cli.device;
    let done = match cli.command {
        Command::Info => cli::info::run(device),
        Command::Bench(command) => cli::bench::run(device, command),
        Command::Train(args) => cli::train::run(device, args, &given),
        Command::Eval(args) => cli::eval::run(device, args),
        Command::Compare(config) => cli::compare::compare(device, &config),
        Command::Ablate(args) => cli::compare::ablate(device, args, &given),
        Command::Attack(args) => cli::predict::attack(device, args),
        Command::Predict(args) => cli::predict::predict(device, args),
        Command::Export(args) => cli::export::run(args),
        Command::Data(command) => cli::data::run(command),
        Command::Assets(args) => cli::perturb::assets(args),
        Command::Perturb(args) => cli::perturb::run(device, args),
        Command::Explain(args) => cli::explain::run(device, args),
    };
    if let Err(e) = done {
        eprintln!("error: {e}");
        return ExitCode::FAILURE;
    }
    ExitCode::SUCCESS
}

#[cfg(test)]
#[test]
fn every_flag_is_explained_in_help_and_in_the_docs() {
    let problems = cli::flag_problems(&<Cli as CommandFactory>::command());
    assert!(problems.is_empty(), "{problems:#?}");
}
