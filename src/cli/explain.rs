//! `autojoin explain`: VisualBackProp saliency of runs' models on images, clean and perturbed.

use std::path::PathBuf;

use autojoin::Result;
use autojoin::device::DeviceChoice;
use autojoin::eval::ExplainRequest;
use autojoin::perturb::choice::Choice;

#[derive(clap::Args)]
pub struct ExplainArgs {
    /// A run folder (`train --out`) whose best model is explained; repeat it to put several
    /// runs' maps one above the other (Standard's beside AutoJoin's).
    #[arg(long, required = true)]
    run: Vec<PathBuf>,
    /// The folder for the figures, one `NAME.png` per image (made if missing).
    #[arg(long)]
    out: PathBuf,
    /// Also show each image perturbed by this training op (or combined_N), or this Unseen
    /// corruption, beside the clean one.
    #[arg(long)]
    op: Option<String>,
    /// The training op's intensity (0 ..= 1.5; default 0.5).
    #[arg(long, requires = "op", allow_negative_numbers = true)]
    intensity: Option<f32>,
    /// The corruption's severity (1..5; default 3).
    #[arg(long, requires = "op")]
    severity: Option<u32>,
    /// Key of the perturbation's noise or draws.
    #[arg(long, default_value_t = 0)]
    seed: u32,
    /// ImageNet-C's frost textures (frost1.png .. frost6.jpg) instead of the project's own.
    #[arg(long)]
    frost_textures: Option<PathBuf>,
    /// Replace figures already in --out.
    #[arg(long)]
    force: bool,
    /// The images (PNG, JPEG, ...; resized to 200x66 as in training).
    #[arg(required = true)]
    images: Vec<PathBuf>,
}

pub fn run(device: DeviceChoice, a: ExplainArgs) -> Result<()> {
    let perturbation = match &a.op {
        Some(op) => Some(Choice::from_flags(Some(op), a.intensity, a.severity, false)?),
        None => None,
    };
    let request =
        ExplainRequest { runs: a.run, images: a.images, perturbation, seed: a.seed, frost_textures: a.frost_textures };
    for out in request.write(&a.out, a.force, device)? {
        eprintln!("wrote {}", out.display());
    }
    Ok(())
}
