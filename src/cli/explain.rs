//! `autojoin explain`: VisualBackProp saliency of runs' models on images, clean and perturbed.

use std::path::PathBuf;

use autojoin::Result;
use autojoin::device::DeviceChoice;
use autojoin::eval::ExplainRequest;
use autojoin::perturb::choice::Choice;

use super::perturb::Knobs;

#[derive(clap::Args)]
pub struct ExplainArgs {
    /// A run folder (`train --out`) whose best model is explained; repeat it to put several
    /// runs' maps one above the other (Standard's beside AutoJoin's).
    #[arg(long, required_unless_present = "model")]
    run: Vec<PathBuf>,
    /// A model from elsewhere (`--model onnx:PATH`), explained below the runs.
    #[command(flatten)]
    imported: super::flags::ImportFlags,
    /// The folder for the figures, one `NAME.png` per image (made if missing).
    #[arg(long)]
    out: PathBuf,
    /// Also show each image perturbed by this training op (or combined_N), or this Unseen
    /// corruption, beside the clean one.
    #[arg(long)]
    op: Option<String>,
    #[command(flatten)]
    knobs: Knobs,
    /// Replace figures already in --out.
    #[arg(long)]
    force: bool,
    /// The images (PNG, JPEG, ...; resized to 200x66 as in training).
    #[arg(required = true)]
    images: Vec<PathBuf>,
}

pub fn run(device: DeviceChoice, a: ExplainArgs) -> Result<()> {
    let Knobs { intensity, severity, seed, frost_textures } = a.knobs;
    let perturbation = match &a.op {
        Some(op) => Some(Choice::from_flags(Some(op), intensity, severity, false)?),
        None if intensity.is_some() || severity.is_some() => {
            return Err(autojoin::Error::setting(
                "--intensity",
                "--intensity and --severity need an --op to perturb with",
            ));
        }
        None => None,
    };
    let mut runs = a.run;
    runs.extend(a.imported.run_folder(None, &autojoin::data::LoadOptions::default())?);
    let request = ExplainRequest { runs, images: a.images, perturbation, seed, frost_textures };
    for out in request.write(&a.out, a.force, device)? {
        eprintln!("wrote {}", out.display());
    }
    Ok(())
}
