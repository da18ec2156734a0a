//! Handling autojoin's errors by kind, as a program that embeds the library would: a run whose
//! batch does not fit the device's memory is retried with the largest batch that does, and a
//! run folder that holds a run already is resumed instead of replaced. Any other error is
//! reported as the CLI would.
//!
//!     AUTOJOIN_GPU_MEMORY_MIB=64 cargo run --release --example errors -- --device gpu
//!
//! (the memory figure makes batch 480 too large on any adapter, so the retry is seen).

use autojoin::Error;
use autojoin::device::DeviceChoice;
use autojoin::train::{self, Method, Quiet, Start, TrainConfig};

fn main() {
    let device = match std::env::args().skip_while(|a| a != "--device").nth(1) {
        Some(name) => name.parse().unwrap_or_else(|e| exit(e)),
        None => DeviceChoice::Auto,
    };
    let mut config = TrainConfig {
        data: "synthetic:700".into(),
        method: Method::parse("standard").unwrap_or_else(|e| exit(e)),
        epochs: 1,
        batch_size: 480,
        out: std::env::temp_dir().join("autojoin-errors-example"),
        ..TrainConfig::default()
    };
    let mut start = Start::New;
    for _attempt in 0..3 {
        match train::train(&config, None, device, start, &mut Quiet) {
            Ok(outcome) => {
                let last = outcome.epochs.last().map_or(f32::NAN, |e| e.validation);
                println!("trained at batch {} on {}: validation loss {last:.4}", config.batch_size, outcome.adapter);
                return;
            }
            // The kind under a stopped run, or the error itself: what to do depends on it.
            Err(e) => match e.root() {
                Error::OutOfMemory { largest_batch: Some(fits), .. } if *fits > 0 => {
                    println!("batch {} does not fit; retrying with {fits}", config.batch_size);
                    config.batch_size = *fits;
                }
                Error::RunFolder { path, .. } if start == Start::New => {
                    println!("{} holds a run; continuing it for one more epoch", path.display());
                    // The run's own settings, with the one asked to change.
                    let longer = TrainConfig { epochs: config.epochs + 1, ..config.clone() };
                    config = TrainConfig::for_resume(&longer, &["--epochs"]).unwrap_or_else(|e| exit(e));
                    start = Start::Resume;
                }
                _ => exit(e),
            },
        }
    }
    exit(Error::invalid("gave up after three attempts"));
}

fn exit(e: Error) -> ! {
    eprintln!("error: {e}");
    std::process::exit(1)
}
