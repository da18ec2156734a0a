//! `autojoin compare` and `autojoin ablate`.

use std::path::PathBuf;

use autojoin::Result;
use autojoin::compare::{self, Comparison, Shared, ablate::Study};
use autojoin::device::DeviceChoice;
use autojoin::named::Named;

use super::progress::CompareBar;

#[derive(clap::Args)]
pub struct AblateArgs {
    /// The study to run.
    #[arg(long, value_parser = super::flags::choice::<Study>())]
    study: Study,
    #[command(flatten)]
    shared: super::flags::SharedFlags,
}

pub fn compare(device: DeviceChoice, flags: &super::flags::CompareFlags) -> Result<()> {
    let config = &flags.config();
    let mut progress = CompareBar::new(config.shared.batch_size());
    let comparison = compare::run(config, device, &mut progress)?;
    report(progress, &comparison, &config.shared)
}

pub fn ablate(device: DeviceChoice, a: AblateArgs, given: &[String]) -> Result<()> {
    let mut shared = a.shared.shared();
    if !given.iter().any(|g| g == "--out") {
        shared.out = PathBuf::from(format!("runs/ablate-{}", a.study.name()));
    }
    let mut progress = CompareBar::new(shared.batch_size());
    let comparison = compare::ablate::run(a.study, &shared, device, &mut progress)?;
    report(progress, &comparison, &shared)
}

/// Print the comparison's table and say where its files went.
fn report(mut progress: CompareBar, comparison: &Comparison, shared: &Shared) -> Result<()> {
    progress.eval.finish();
    print!("{}", compare::render_markdown(comparison));
    let files = compare::COMPARISON_FILES.map(|f| shared.out.join(f).display().to_string());
    eprintln!("wrote {}", files.join(", "));
    Ok(())
}
