//! `autojoin train`.

use autojoin::data::LoadOptions;
use autojoin::device::DeviceChoice;
use autojoin::train::{self, Start, TrainConfig};
use autojoin::{Error, Result};

use super::progress::TrainBar;

#[derive(clap::Args, Clone)]
pub struct TrainArgs {
    #[command(flatten)]
    config: super::flags::TrainFlags,
    /// Continue the run in --out from its checkpoint, with its own settings (--epochs may extend
    /// it; any other setting given must match the run's).
    #[arg(long)]
    resume: bool,
    /// Replace the run --out holds (its model, checkpoint, log and reports are deleted).
    #[arg(long, conflicts_with = "resume")]
    force: bool,
    /// Start from a named set of settings (flags given explicitly still win): `paper` is the
    /// paper's long run (batch 128, lr 1e-4, lambda 1 and 10, 500 epochs).
    #[arg(long, value_parser = super::flags::choice::<train::Preset>(), conflicts_with = "resume")]
    preset: Option<train::Preset>,
    /// Skip the evaluation after training.
    #[arg(long)]
    no_eval: bool,
    /// Test frames the evaluation after training uses.
    #[arg(long, default_value_t = 256)]
    eval_limit: usize,
}

pub fn run(device: DeviceChoice, a: TrainArgs, given: &[String]) -> Result<()> {
    if a.eval_limit == 0 && !a.no_eval {
        return Err(Error::setting("--eval-limit", "--eval-limit must be positive (or pass --no-eval)"));
    }
    let start = match (a.resume, a.force) {
        (true, _) => Start::Resume,
        (_, true) => Start::Replace,
        _ => Start::New,
    };
    let given: Vec<&str> = given.iter().map(String::as_str).collect();
    let requested = a.config.config();
    let config = match (a.resume, a.preset) {
        (true, _) => TrainConfig::for_resume(&requested, &given)?,
        (false, Some(preset)) => preset.apply(&requested, &given),
        (false, None) => requested,
    };
    config.validate()?;
    let longer = TrainConfig { epochs: config.epochs + 1, ..config.clone() };
    if given.contains(&"--epochs") && longer.total_epochs() == config.total_epochs() {
        return Err(Error::setting(
            "--epochs",
            format!(
                "--epochs does not set how long --method {} trains; its own {} do",
                config.method.name(),
                TrainConfig::method_flags(config.method).join(", ")
            ),
        ));
    }
    eprintln!(
        "training {} on {} for {} epochs, batch {}, into {}",
        config.method.name(),
        config.data,
        config.total_epochs(),
        config.batch_size,
        config.out.display()
    );
    let outcome = train::train(&config, None, device, start, &mut TrainBar::new(config.batch_size))?;
    let memory = outcome
        .gpu_storage_bytes
        .map_or(String::new(), |b| format!(", {:.0} MiB of GPU storage (data included)", autojoin::bench::mib(b)));
    eprintln!(
        "trained on {}{memory}; best weights in {}",
        outcome.adapter,
        outcome.run_dir.join(autojoin::run::MODEL).display()
    );
    if !a.no_eval {
        let request = autojoin::eval::EvalRequest {
            limit: Some(a.eval_limit),
            load: LoadOptions::skipping_bad(config.load.skip_bad),
            ..Default::default()
        };
        super::eval::evaluate_and_report(device, &outcome.run_dir, request, None)?;
    }
    Ok(())
}
