//! `autojoin eval`, and the evaluation `train` runs after training.

use std::path::{Path, PathBuf};

use autojoin::device::DeviceChoice;
use autojoin::eval::{self, AttackSettings, EvalRequest, Suite};
use autojoin::{Error, Result};

use super::progress::EvalBar;

/// `autojoin eval` flags.
#[derive(clap::Args)]
pub struct EvalArgs {
    /// The run whose best model is evaluated (`--run`), or a model from elsewhere (`--model
    /// onnx:PATH`).
    #[command(flatten)]
    model: super::flags::ModelFlags,
    /// Evaluate on all of this source instead of the run's own test split (with --model: on
    /// this source's test split, the frames `train --init-from onnx:PATH --data` tests on).
    #[arg(long)]
    data: Option<String>,
    /// Comma-separated: clean, single, combined, unseen, rain, lighting, fgsm, pgd.
    #[arg(long, default_value = Suite::DEFAULT)]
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
    #[command(flatten)]
    load: super::flags::LoadFlags,
    /// Craft the FGSM/PGD images on this run's model (transfer); without it, on the model under
    /// test (white-box).
    #[arg(long)]
    attack_from: Option<PathBuf>,
    /// FGSM/PGD radii (L-infinity, pixels in [0, 1]).
    #[arg(long, value_delimiter = ',', default_values_t = eval::EPSILONS)]
    epsilons: Vec<f32>,
    /// PGD's steps, each of 2.5 epsilon / steps.
    #[arg(long, default_value_t = eval::PGD_STEPS)]
    pgd_steps: usize,
}

pub fn run(device: DeviceChoice, a: EvalArgs) -> Result<()> {
    if let Some(path) = &a.json {
        let dir = autojoin::fsutil::folder_of(path);
        if !dir.is_dir() {
            return Err(Error::setting(
                "--json",
                format!("--json {}: the folder {} does not exist", path.display(), dir.display()),
            ));
        }
    }
    let imported = a.model.imports();
    let run = a.model.run_folder(a.data.as_deref(), &a.load.options())?;
    let request = EvalRequest {
        data: None,
        source: if imported { None } else { a.data },
        suites: Suite::parse_list(&a.suite)?,
        limit: a.limit,
        load: a.load.options(),
        attacks: AttackSettings { from: a.attack_from, epsilons: a.epsilons, pgd_steps: a.pgd_steps },
        frost_textures: a.frost_textures,
    };
    request.attacks.validate()?;
    evaluate_and_report(device, &run, request, a.json.as_deref())
}

/// Evaluate with its progress shown (see [`EvalBar`]), write the reports, print the table.
pub fn evaluate_and_report(device: DeviceChoice, run: &Path, request: EvalRequest, json: Option<&Path>) -> Result<()> {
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
