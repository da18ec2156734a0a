//! `autojoin perturb` (one op, or a gallery of them) and `autojoin assets`.

use std::path::{Path, PathBuf};

use autojoin::Result;
use autojoin::device::DeviceChoice;
use autojoin::gallery::{self, Image};
use autojoin::perturb::choice::Choice;
use autojoin::perturb::unseen::frost;

#[derive(clap::Args)]
pub struct PerturbArgs {
    /// Input image (PNG, JPEG, ...).
    #[arg(long)]
    image: PathBuf,
    /// A training op (r_darker ... v_lighter, noise, blur, distort), combined_1 ...
    /// combined_6, a lighting change (shadow, glare, night, overexposure: --severity or
    /// --intensity), or an Unseen corruption (jpeg, pixelate, fog, frost, snow, motion_blur,
    /// zoom_blur, rain).
    #[arg(long, required_unless_present = "gallery")]
    op: Option<String>,
    /// Write one labelled grid of the clean image and the paper's 15 ops (with --unseen: the
    /// eight Unseen corruptions at --severity; with --lighting: each lighting change at every
    /// severity).
    #[arg(long, conflicts_with = "op")]
    gallery: bool,
    /// The gallery shows the Unseen corruptions.
    #[arg(long, requires = "gallery")]
    unseen: bool,
    /// The gallery shows the four lighting changes, a row each, at severities 1 to 5.
    #[arg(long, requires = "gallery", conflicts_with_all = ["unseen", "intensity", "severity"])]
    lighting: bool,
    #[command(flatten)]
    knobs: Knobs,
    /// Output PNG.
    #[arg(long)]
    out: PathBuf,
    /// Replace --out if it exists.
    #[arg(long)]
    force: bool,
}

/// How strongly and with which draws an op perturbs (`perturb`, `explain`).
#[derive(clap::Args)]
pub struct Knobs {
    /// Intensity of a training op, in [0, 1.5] (the training range is [0, 1]; default 0.5).
    #[arg(long, allow_negative_numbers = true)]
    pub intensity: Option<f32>,
    /// Severity of an Unseen corruption, 1 ..= 5 (default 3).
    #[arg(long)]
    pub severity: Option<u32>,
    /// Seed of the random draws (noise, fog, frost, snow, motion, rain).
    #[arg(long, default_value_t = 0)]
    pub seed: u32,
    /// ImageNet-C's frost textures folder instead of the project's own.
    #[arg(long)]
    pub frost_textures: Option<PathBuf>,
}

#[derive(clap::Args)]
pub struct AssetsArgs {
    #[arg(value_enum)]
    what: Asset,
    /// The folder to write.
    #[arg(long, default_value = "assets/frost")]
    out: PathBuf,
}

#[derive(clap::ValueEnum, Clone, Copy)]
enum Asset {
    Frost,
}

pub fn assets(a: AssetsArgs) -> Result<()> {
    match a.what {
        Asset::Frost => {
            for path in frost::write_all(&a.out)? {
                eprintln!("wrote {}", path.display());
            }
        }
    }
    Ok(())
}

/// One op's result, or a gallery; the flags checked (the wrong knob for the op refused by
/// name) before the image is read.
pub fn run(device: DeviceChoice, a: PerturbArgs) -> Result<()> {
    let Knobs { intensity, severity, seed, frost_textures } = a.knobs;
    let choice = Choice::from_flags(a.op.as_deref(), intensity, severity, a.unseen)?;
    let out: &Path = &a.out;
    autojoin::plot::image_format(out)?;
    autojoin::fsutil::check_not_an_input(out, &[&a.image])?;
    autojoin::fsutil::check_replaceable(out, a.force)?;
    let (width, height, pixels) = autojoin::plot::load_rgb(&a.image)?;
    let image = Image { width, height, pixels: &pixels };
    let mut backend = device.open()?;
    match choice {
        _ if a.lighting => gallery::lighting(&mut backend, &image, seed)?.save(out)?,
        Choice::Training(_, intensity) if a.gallery => {
            gallery::training_ops(&mut backend, &image, intensity, seed)?.save(out)?
        }
        Choice::Unseen(None, severity) => {
            let textures = frost::Textures::load(frost_textures.as_deref())?;
            gallery::unseen_corruptions(&mut backend, &image, severity, seed, &textures)?.save(out)?
        }
        _ => {
            let result = gallery::perturbed(&mut backend, &image, &choice, seed, frost_textures.as_deref())?;
            autojoin::plot::save_rgb(out, width, height, &result)?;
        }
    }
    eprintln!("wrote {}", out.display());
    Ok(())
}
