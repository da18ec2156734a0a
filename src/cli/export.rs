//! `autojoin export`: a run's model as ONNX.

use std::path::PathBuf;

use autojoin::Result;

#[derive(clap::Args)]
pub struct ExportArgs {
    /// The run folder (`train --out`) whose best model is exported.
    #[arg(long)]
    run: PathBuf,
    /// The ONNX file to write (.onnx).
    #[arg(long)]
    out: PathBuf,
    /// Replace --out if it exists.
    #[arg(long)]
    force: bool,
}

pub fn run(a: ExportArgs) -> Result<()> {
    let done = autojoin::export::onnx(&a.run, &a.out, a.force)?;
    eprintln!(
        "wrote {} ({} ONNX nodes, {} parameters, {:.1} MiB): input {}; output {}",
        a.out.display(),
        done.nodes,
        done.parameters,
        done.bytes as f64 / (1u64 << 20) as f64,
        done.input,
        done.output
    );
    if done.throttle {
        eprintln!("and output `{}`: the throttle, in the recording's unit", autojoin::export::THROTTLE_OUTPUT);
    }
    if done.speed {
        eprintln!(
            "and input `{}` N x 1: the recorded speed (mph) over {}",
            autojoin::export::SPEED_INPUT,
            autojoin::models::SPEED_SCALE
        );
    }
    Ok(())
}
