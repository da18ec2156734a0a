//! Headless training from another Rust program: train AutoJoin on the built-in synthetic set,
//! then evaluate it, with no command line involved.
//!
//!     cargo run --release --example headless

use autojoin::device::DeviceChoice;
use autojoin::eval::{self, Suite};
use autojoin::train::{self, Method, Quiet, TrainConfig};

fn main() -> autojoin::Result<()> {
    let config = TrainConfig {
        data: "synthetic:400".into(),
        method: Method::parse("autojoin")?,
        epochs: 2,
        batch_size: 32,
        out: std::env::temp_dir().join("autojoin-headless"),
        ..TrainConfig::default()
    };
    let outcome = train::train(&config, None, DeviceChoice::Auto, train::Start::Replace, &mut Quiet)?;
    for e in &outcome.epochs {
        println!("epoch {}: validation loss {:.4}, c {:.1}", e.epoch, e.validation, e.c);
    }
    let request =
        eval::EvalRequest { suites: vec![Suite::Clean, Suite::Combined], limit: Some(64), ..Default::default() };
    let report = eval::evaluate(&outcome.run_dir, request, DeviceChoice::Auto, &mut |_, _, _| {})?;
    print!("{}", eval::render_table(&report));
    Ok(())
}
