//! Comparing methods from another Rust program: Standard and AutoJoin trained alike on the
//! built-in synthetic set, evaluated on the same test frames, tabled — what `autojoin compare`
//! does, with no command line involved. A second run reads everything back.
//!
//!     cargo run --release --example compare

use autojoin::compare::{self, CompareConfig, Shared};
use autojoin::device::DeviceChoice;
use autojoin::train::{Method, Quiet};

fn main() -> autojoin::Result<()> {
    let config = CompareConfig {
        methods: vec![Method::parse("standard")?, Method::parse("autojoin")?],
        runs: Vec::new(),
        shared: Shared {
            data: Some("synthetic:400".into()),
            load: Default::default(),
            epochs: Some(2),
            batch_size: None,
            lr: None,
            seed: None,
            seeds: Vec::new(),
            model: autojoin::models::Model::Pilotnet,
            suites: "clean,single,combined".into(),
            limit: Some(64),
            preset: None,
            loss: None,
            precision: Default::default(),
            out: std::env::temp_dir().join("autojoin-compare-example"),
        },
    };
    let comparison = compare::run(&config, DeviceChoice::Auto, &mut Quiet)?;
    print!("{}", compare::render_markdown(&comparison));
    for row in &comparison.rows {
        let combined = comparison.gap_closed(row, autojoin::eval::Suite::Combined);
        println!("{}: Combined gap closed {}", row.name, combined.map_or("-".into(), |g| format!("{:.0}%", 100.0 * g)));
    }
    Ok(())
}
