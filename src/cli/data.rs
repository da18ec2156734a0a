//! `autojoin data`: make, look at and summarise data sets.

use std::path::PathBuf;

use autojoin::Result;
use autojoin::data::{self, LoadOptions, Source, SynthSpec};

#[derive(clap::Subcommand)]
pub enum DataCommand {
    /// Write synthetic scenes as a recording: a SullyChen folder (455x256 JPEG frames and
    /// data.txt), a Udacity simulator log, a DonkeyCar tub or the AutoJoin authors' layout.
    Synth {
        /// The folder to write.
        #[arg(long)]
        out: PathBuf,
        /// Frames to write.
        #[arg(long, default_value_t = 1000)]
        count: usize,
        /// Seed of the scenes.
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// The recording's format: sullychen, udacity (three cameras at 320x160), donkey (a v2
        /// tub at 160x120) or authors.
        #[arg(long, default_value = "sullychen")]
        format: String,
        /// Frames at the network's 200x66 instead of the format's camera size.
        #[arg(long)]
        network_size: bool,
    },
    /// Write a grid of frames labelled with their angles (with --crop, each recorded frame with
    /// the rectangle the crop keeps, beside the cut frame the network sees).
    Preview {
        /// Any data source (see `train --data`).
        #[arg(long, default_value = "synthetic:16")]
        data: String,
        /// Output PNG.
        #[arg(long)]
        out: PathBuf,
        /// Frames in the grid.
        #[arg(long, default_value_t = 16)]
        count: usize,
        /// Replace --out if it exists.
        #[arg(long)]
        force: bool,
        #[command(flatten)]
        load: super::flags::LoadFlags,
    },
    /// Count, label statistics and a histogram, with the source's format and unit.
    Stats {
        /// Any data source (see `train --data`).
        #[arg(long, default_value = "synthetic")]
        data: String,
        #[command(flatten)]
        load: super::flags::LoadFlags,
        /// Also the histogram of one epoch drawn by `train --balance BINS`, beside the
        /// recorded one.
        #[arg(long)]
        balance: Option<usize>,
        /// With --balance: as `train --balance-repeat`.
        #[arg(long, default_value_t = autojoin::train::DEFAULT_BALANCE_REPEAT)]
        balance_repeat: f32,
        /// Also the histogram `train --flip P` makes (each bin's expected count), with or
        /// without --balance.
        #[arg(long, default_value_t = 0.0)]
        flip: f32,
    },
}

pub fn run(command: DataCommand) -> Result<()> {
    match command {
        DataCommand::Synth { out, count, seed, format, network_size } => {
            let size = network_size.then_some((autojoin::frame::WIDTH, autojoin::frame::HEIGHT));
            let start = std::time::Instant::now();
            let format = data::format_named(&format)?;
            data::write_synthetic(format, &SynthSpec { dir: out.clone(), count, seed, size })?;
            let seconds = start.elapsed().as_secs_f64();
            eprintln!("wrote {count} frames as a {} to {} in {seconds:.1} s", format.name(), out.display());
        }
        DataCommand::Preview { data, out, count, force, load } => {
            autojoin::plot::image_format(&out)?;
            autojoin::fsutil::check_replaceable(&out, force)?;
            let options = load.options();
            let whole = LoadOptions { crop: None, ..options.clone() };
            let (set, _) = self::load(&data, &whole)?;
            let cut = match options.crop {
                Some(crop) => Some((self::load(&data, &options)?.0, crop)),
                None => None,
            };
            // Even with --force, never over one of the source's own files.
            let inputs: Vec<&std::path::Path> = std::iter::once(data.as_str())
                .chain(set.names.iter().map(String::as_str))
                .map(std::path::Path::new)
                .collect();
            autojoin::fsutil::check_not_an_input(&out, &inputs)?;
            data::preview(&set, count, cut.as_ref().map(|(frames, crop)| (frames, *crop))).save(&out)?;
            eprintln!("wrote {}", out.display());
        }
        DataCommand::Stats { data, load, balance, balance_repeat, flip } => {
            let check = autojoin::train::TrainConfig { balance, balance_repeat, flip, ..Default::default() };
            check.validate_sampling()?;
            let (set, source) = self::load(&data, &load.options())?;
            print!("{}", data::stats_text(&set, &source, &load.options()));
            if balance.is_some() || flip > 0.0 {
                let balance = balance.map(|bins| (bins, balance_repeat));
                print!("{}", data::balance::histograms_text(&set.labels, balance, flip));
            }
            if let Source::Synthetic { count, seed } = source {
                let best = autojoin::metrics::synthetic_best_possible(seed, 0..count);
                println!(
                    "best possible: MA {:.1} %, MAE {:.2} (each label depends on a lookahead of 8-14 m the image \
                     does not show)",
                    best.ma, best.mae
                );
            }
        }
    }
    Ok(())
}

/// A data source loaded, with a warning for what `--skip-bad` skipped.
fn load(data: &str, options: &LoadOptions) -> Result<(data::Dataset, Source)> {
    let source = Source::parse(data)?;
    let (dataset, report) = data::load(&source, options)?;
    if let Some(summary) = report.summary() {
        eprintln!("warning: {summary}");
    }
    Ok((dataset, source))
}
