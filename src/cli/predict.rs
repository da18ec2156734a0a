//! `autojoin predict` and `autojoin attack`: a run's model on given images.

use std::path::PathBuf;

use autojoin::Result;
use autojoin::data;
use autojoin::device::DeviceChoice;
use autojoin::eval::{self, AttackMethod};
use autojoin::named::Named;

#[derive(clap::Args)]
pub struct PredictArgs {
    /// The run whose best model predicts (`--run`), or a model from elsewhere (`--model
    /// onnx:PATH`).
    #[command(flatten)]
    model: super::flags::ModelFlags,
    /// Every .jpg, .jpeg and .png image in this folder, in name order.
    #[arg(long, conflicts_with_all = ["images", "list", "data"])]
    folder: Option<PathBuf>,
    /// A file of image paths, one a line (relative to the file's folder).
    #[arg(long, conflicts_with_all = ["images", "data"])]
    list: Option<PathBuf>,
    /// Any data source (see `train --data`): its frames with their labels, so each frame's
    /// error and the set's MA and MAE are reported too.
    #[arg(long, conflicts_with = "images")]
    data: Option<String>,
    #[command(flatten)]
    load: super::flags::LoadFlags,
    /// Frames per batch on the GPU.
    #[arg(long, default_value_t = 128)]
    batch_size: usize,
    /// Write the predictions here (.csv: path,angle[,label,error]; .json) instead of to the
    /// standard output.
    #[arg(long)]
    out: Option<PathBuf>,
    /// Replace --out if it exists.
    #[arg(long, requires = "out")]
    force: bool,
    /// Print JSON instead of CSV (without --out).
    #[arg(long, conflicts_with = "out")]
    json: bool,
    /// Images to predict.
    #[arg(required_unless_present_any = ["folder", "list", "data"])]
    images: Vec<PathBuf>,
}

#[derive(clap::Args)]
pub struct AttackArgs {
    /// The run whose model crafts the image (`--run`), or a model from elsewhere (`--model
    /// onnx:PATH`).
    #[command(flatten)]
    model: super::flags::ModelFlags,
    /// The clean image to attack (PNG, JPEG, ...; resized to 200x66).
    #[arg(long)]
    image: PathBuf,
    /// The image's true steering-wheel angle in degrees (what the attack moves away from).
    #[arg(long, allow_negative_numbers = true)]
    label: f32,
    /// FGSM (one signed-gradient step of epsilon) or PGD (--pgd-steps projected steps from a
    /// random start).
    #[arg(long, value_parser = super::flags::choice::<AttackMethod>())]
    method: AttackMethod,
    /// L-infinity radius, pixels in [0, 1].
    #[arg(long, allow_negative_numbers = true)]
    epsilon: f32,
    /// PGD's steps, each of 2.5 epsilon / steps.
    #[arg(long, default_value_t = eval::PGD_STEPS)]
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
}

pub fn predict(device: DeviceChoice, a: PredictArgs) -> Result<()> {
    let format = match &a.out {
        Some(out) => Some(eval::PredictionFormat::of(out, a.force)?),
        None => None,
    };
    let started = std::time::Instant::now();
    let frames = match (&a.folder, &a.list, &a.data) {
        (Some(folder), _, _) => eval::PredictionInput::Files(data::images::in_folder(folder)?),
        (_, Some(list), _) => eval::PredictionInput::List(list.clone()),
        (_, _, Some(source)) => eval::PredictionInput::Source(source.clone()),
        _ => eval::PredictionInput::Files(a.images.clone()),
    };
    if let Some(out) = &a.out {
        let inputs = frames.paths();
        autojoin::fsutil::check_not_an_input(out, &inputs.iter().map(|p| p.as_path()).collect::<Vec<_>>())?;
    }
    let run = a.model.run_folder(None, &a.load.options())?;
    let (set, report) = frames.load(&run, &a.load.options())?;
    if let Some(summary) = report.summary() {
        eprintln!("warning: {summary}");
    }
    let loaded = started.elapsed().as_secs_f64();
    let predictions = eval::predict_frames(&run, &set, a.batch_size, device)?;
    let table = eval::PredictionTable::new(&set, &predictions, frames.has_labels());
    match (&a.out, format) {
        (Some(out), Some(format)) => table.write(out, format)?,
        _ => print!("{}", if a.json { table.json().to_string() + "\n" } else { table.csv() }),
    }
    eprintln!(
        "predicted {} frames in {:.1} s: loading {:.0} frames/s, {:.1} images/s on {} at batch {}",
        set.len(),
        started.elapsed().as_secs_f64(),
        set.len() as f64 / loaded.max(1e-9),
        predictions.images_per_second(),
        predictions.adapter,
        predictions.batch
    );
    if let Some((ma, mae)) = table.scores() {
        eprintln!("against the labels: MA {ma:.2} %, MAE {mae:.2}");
    }
    Ok(())
}

pub fn attack(device: DeviceChoice, a: AttackArgs) -> Result<()> {
    autojoin::plot::image_format(&a.out)?;
    autojoin::fsutil::check_not_an_input(&a.out, &[&a.image])?;
    let run = a.model.run_folder(None, &autojoin::data::LoadOptions::default())?;
    let attacked = eval::attack_image(&run, &a.image, a.label, a.method, a.epsilon, a.pgd_steps, a.seed, device)?;
    autojoin::plot::save_rgb(&a.out, autojoin::frame::WIDTH, autojoin::frame::HEIGHT, &attacked.image)?;
    let (before, after) = (attacked.before, attacked.after);
    if a.json {
        let j = serde_json::json!({"out": a.out.display().to_string(), "method": a.method.name(),
            "epsilon": a.epsilon, "label": a.label, "before": before, "after": after});
        println!("{j}");
    } else {
        println!("{}: prediction {before:.2} -> {after:.2} degrees (true {:.2})", a.out.display(), a.label);
    }
    Ok(())
}
