//! Data sets: the built-in synthetic set, SullyChen folders and CSV indexes, all preprocessed to
//! 200 x 66 RGB u8 with labels in the label unit (steering-wheel degrees / 15.06); splits;
//! statistics; and residency on the GPU.

mod files;
pub use files::{MAX_SYNTH_FRAMES, write_synthetic};
pub mod resident;
pub mod synthetic;

use std::path::{Path, PathBuf};

use crate::error::{Error, Result};
use crate::frame::{HEIGHT, LEN as IMAGE_BYTES, WIDTH};

pub use files::{Entry, Format, Problem, Role, STEERING_RATIO, parse_index};

/// The AutoJoin authors' index files in a data folder.
pub const AUTHORS_TRAIN: &str = "labels_train.csv";
pub const AUTHORS_TEST: &str = "labels_test.csv";

/// Frames in the default synthetic set.
pub const DEFAULT_SYNTHETIC: usize = 3000;

/// Where data comes from, named by one string: `synthetic`, `synthetic:COUNT`, a folder with
/// `data.txt` (SullyChen format) or with the AutoJoin authors' `labels_train.csv` and
/// `labels_test.csv`, or a `.csv` index.
#[derive(Clone, Debug, PartialEq)]
pub enum Source {
    Synthetic { count: usize, seed: u64 },
    SullyChen(PathBuf),
    Csv(PathBuf),
    Authors(PathBuf),
}

impl Source {
    pub fn parse(s: &str) -> Result<Source> {
        if s == "synthetic" {
            return Ok(Source::Synthetic { count: DEFAULT_SYNTHETIC, seed: 0 });
        }
        if let Some(rest) = s.strip_prefix("synthetic:") {
            let count = rest
                .parse()
                .ok()
                .filter(|&c| c > 0)
                .ok_or_else(|| Error::invalid(format!("{s:?}: expected synthetic:COUNT with a positive COUNT")))?;
            return Ok(Source::Synthetic { count, seed: 0 });
        }
        let path = PathBuf::from(s);
        if path.extension().is_some_and(|e| e.eq_ignore_ascii_case("csv")) {
            return Ok(Source::Csv(path));
        }
        if path.is_dir() {
            if !path.join("data.txt").exists() && path.join(AUTHORS_TRAIN).exists() {
                return Ok(Source::Authors(path));
            }
            return Ok(Source::SullyChen(path));
        }
        Err(Error::invalid(format!(
            "{s:?} is not a data source: use synthetic, synthetic:COUNT, a folder holding data.txt (or \
             {AUTHORS_TRAIN} and {AUTHORS_TEST}), or a .csv index"
        )))
    }

    /// Check before any work that the source can be loaded: its index is readable, and a
    /// synthetic set fits in memory.
    pub fn check(&self) -> Result<()> {
        match self {
            Source::Synthetic { count, .. } => check_fits_in_memory(*count, &self.describe()),
            Source::SullyChen(dir) => readable(&dir.join("data.txt")),
            Source::Csv(path) => readable(path),
            Source::Authors(dir) => readable(&dir.join(AUTHORS_TRAIN)).and_then(|_| readable(&dir.join(AUTHORS_TEST))),
        }
    }

    pub fn describe(&self) -> String {
        match self {
            Source::Synthetic { count, seed } => format!("synthetic:{count} (seed {seed})"),
            Source::SullyChen(p) => format!("{} (SullyChen)", p.display()),
            Source::Csv(p) => format!("{} (CSV index)", p.display()),
            Source::Authors(p) => format!("{} (the authors' train and test index)", p.display()),
        }
    }
}

/// Preprocessed frames: `images` holds `len()` HWC RGB u8 frames of 200 x 66, back to back.
#[derive(Clone, Debug, Default)]
pub struct Dataset {
    pub images: Vec<u8>,
    pub labels: Vec<f32>,
    /// Where each frame came from (file name, or `synthetic #i`).
    pub names: Vec<String>,
    /// Each frame's split, where the source gives them.
    pub roles: Option<Vec<Role>>,
}

impl Dataset {
    pub fn len(&self) -> usize {
        self.labels.len()
    }
    pub fn is_empty(&self) -> bool {
        self.labels.is_empty()
    }
    pub fn image(&self, i: usize) -> &[u8] {
        &self.images[i * IMAGE_BYTES..(i + 1) * IMAGE_BYTES]
    }

    /// The frames at `indices`, in that order.
    pub fn subset(&self, indices: &[usize]) -> Dataset {
        let mut d = Dataset::default();
        for &i in indices {
            d.images.extend_from_slice(self.image(i));
            d.labels.push(self.labels[i]);
            d.names.push(self.names[i].clone());
        }
        d.roles = self.roles.as_ref().map(|r| indices.iter().map(|&i| r[i]).collect());
        d
    }
}

/// What loading skipped (with `--skip-bad`).
#[derive(Clone, Debug, Default)]
pub struct LoadReport {
    pub skipped: Vec<Problem>,
}

impl LoadReport {
    /// "skipped N bad entries: first few", or nothing.
    pub fn summary(&self) -> Option<String> {
        if self.skipped.is_empty() {
            return None;
        }
        let first: Vec<String> = self.skipped.iter().take(3).map(|p| p.to_string()).collect();
        Some(format!("skipped {} bad entries, first: {}", self.skipped.len(), first.join("; ")))
    }
}

fn readable(path: &Path) -> Result<()> {
    std::fs::File::open(path).map(|_| ()).map_err(|e| Error::io(path, e))
}

/// Memory the system can still give, in bytes (Linux's MemAvailable; `None` elsewhere).
fn available_memory() -> Option<u64> {
    let info = std::fs::read_to_string("/proc/meminfo").ok()?;
    let line = info.lines().find(|l| l.starts_with("MemAvailable:"))?;
    line.split_whitespace().nth(1)?.parse::<u64>().ok().map(|kb| kb * 1024)
}

/// Refuse `frames` frames that would not fit in the memory this machine has free.
pub fn check_fits_in_memory(frames: usize, what: &str) -> Result<()> {
    let needed = (frames as u64).saturating_mul(IMAGE_BYTES as u64);
    match available_memory() {
        Some(free) if needed > free => Err(Error::invalid(format!(
            "{what} needs {:.1} GB for its frames; this machine has {:.1} GB free, enough for about {} frames",
            needed as f64 / 1e9,
            free as f64 / 1e9,
            free / IMAGE_BYTES as u64
        ))),
        _ => Ok(()),
    }
}

/// Load and preprocess a whole source. Bad entries stop loading with an error naming the file
/// and line, unless `skip_bad`, when they are skipped and reported.
pub fn load(source: &Source, skip_bad: bool) -> Result<(Dataset, LoadReport)> {
    let (data, report) = match source {
        Source::Synthetic { count, seed } => {
            check_fits_in_memory(*count, &source.describe())?;
            let (images, labels) = synthetic::render_many(*seed, *count, WIDTH, HEIGHT);
            let names = (0..*count).map(|i| format!("synthetic #{i}")).collect();
            (Dataset { images, labels, names, roles: None }, LoadReport::default())
        }
        Source::SullyChen(dir) => {
            files::load_index(&dir.join("data.txt"), dir, files::Format::SullyChen, None, skip_bad)?
        }
        Source::Csv(path) => {
            let dir = path.parent().map_or(PathBuf::from("."), Path::to_path_buf);
            files::load_index(path, &dir, files::Format::Csv, None, skip_bad)?
        }
        Source::Authors(dir) => {
            let load = |index: &str, images: PathBuf, role| {
                files::load_index(&dir.join(index), &images, files::Format::Authors, Some(role), skip_bad)
            };
            let (mut train, mut report) = load(AUTHORS_TRAIN, dir.join("train"), Role::Train)?;
            let (test, test_report) = load(AUTHORS_TEST, dir.join("test").join("clean"), Role::Test)?;
            train.images.extend(test.images);
            train.labels.extend(test.labels);
            train.names.extend(test.names);
            let roles = [train.roles.take(), test.roles].into_iter().flatten().flatten().collect();
            train.roles = Some(roles);
            report.skipped.extend(test_report.skipped);
            (train, report)
        }
    };
    if data.is_empty() {
        return Err(Error::invalid(format!("{} holds no usable frames", source.describe())));
    }
    Ok((data, report))
}

/// How frames are split (`--split`). A recorded drive has near-identical neighbouring frames, so
/// a random split leaks the training set into the test set; contiguous blocks do not.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum SplitMode {
    /// The source's own split where it has one; else blocks for a SullyChen folder or CSV index,
    /// random for the synthetic set (independent frames).
    Auto,
    /// Contiguous blocks of up to `SPLIT_BLOCK` frames, whole blocks to each split.
    Blocks,
    /// Frames at random (how runs split before `--split` existed).
    Random,
    /// The source's own (the authors' `labels_train.csv`/`labels_test.csv`, or a CSV index's
    /// `split` column); validation is 10% of the given training frames, at random, unless the
    /// source names validation frames too. What `auto` uses when a source gives one.
    Given,
}

/// Frames per block of a block split (5 s of SullyChen's 20 fps); fewer on a small source, so
/// that it has at least 20 blocks.
pub const SPLIT_BLOCK: usize = 100;

impl SplitMode {
    /// The mode `Auto` stands for on the source `data` (as `--data` names it), `given` when the
    /// source splits its frames itself.
    pub fn resolve(self, data: &str, given: bool) -> SplitMode {
        match self {
            SplitMode::Auto if given => SplitMode::Given,
            SplitMode::Auto if data.starts_with("synthetic") => SplitMode::Random,
            SplitMode::Auto => SplitMode::Blocks,
            other => other,
        }
    }
}

/// Indices of the train, validation and test splits, deterministic from `seed`: the test split
/// is 20% of the source, the validation split 10% of the rest (DESIGN §4).
#[derive(Clone, Debug, PartialEq)]
pub struct Splits {
    pub train: Vec<usize>,
    pub validation: Vec<usize>,
    pub test: Vec<usize>,
}

impl Splits {
    /// A random split of `len` frames.
    pub fn new(len: usize, seed: u64) -> Splits {
        Splits::of_units(&(0..len).map(|i| i..i + 1).collect::<Vec<_>>(), seed)
    }

    /// The split `mode` (resolved for the source `data`) of `len` frames that carry no split
    /// of their own.
    pub fn with_mode(len: usize, seed: u64, mode: SplitMode, data: &str) -> Splits {
        match mode.resolve(data, false) {
            SplitMode::Blocks => {
                let block = SPLIT_BLOCK.min((len / 20).max(1));
                Splits::of_units(&(0..len).step_by(block).map(|s| s..(s + block).min(len)).collect::<Vec<_>>(), seed)
            }
            _ => Splits::new(len, seed),
        }
    }

    /// The split `mode` of `frames`, loaded from the source `data`: its own split where it has
    /// one and the mode allows (`auto` or `given`).
    pub fn of(frames: &Dataset, seed: u64, mode: SplitMode, data: &str) -> Result<Splits> {
        let Some(roles) = &frames.roles else {
            if mode == SplitMode::Given {
                return Err(Error::invalid(format!(
                    "--split given: {data} has no split of its own (a folder with {AUTHORS_TRAIN} and \
                     {AUTHORS_TEST}, or a CSV index with a split column)"
                )));
            }
            return Ok(Splits::with_mode(frames.len(), seed, mode, data));
        };
        if mode.resolve(data, true) != SplitMode::Given {
            return Ok(Splits::with_mode(frames.len(), seed, mode, data));
        }
        let with = |role: Role| (0..roles.len()).filter(|&i| roles[i] == role).collect::<Vec<usize>>();
        let (mut train, mut validation, test) = (with(Role::Train), with(Role::Validation), with(Role::Test));
        if validation.is_empty() {
            // 10% of the training frames at random (as the authors' train_test_split).
            use rand::SeedableRng;
            use rand::seq::SliceRandom;
            let count = (train.len() / 10).max((train.len() > 2) as usize);
            let mut order = train.clone();
            order.shuffle(&mut rand::rngs::StdRng::seed_from_u64(seed ^ 0x7a11_da7e));
            validation = order[..count].to_vec();
            validation.sort_unstable();
            train.retain(|i| validation.binary_search(i).is_err());
        }
        if train.is_empty() || test.is_empty() {
            return Err(Error::invalid(format!(
                "{data}: its own split gives {} training and {} test frames; both need some",
                train.len(),
                test.len()
            )));
        }
        Ok(Splits { train, validation, test })
    }

    /// Whole units (ranges of frames) shuffled by `seed`, then dealt out: 20% of them to test,
    /// 10% of the rest to validation (at least one each when there are three or more).
    fn of_units(units: &[std::ops::Range<usize>], seed: u64) -> Splits {
        use rand::SeedableRng;
        use rand::seq::SliceRandom;
        let n = units.len();
        let mut order: Vec<usize> = (0..n).collect();
        order.shuffle(&mut rand::rngs::StdRng::seed_from_u64(seed ^ 0x0051_7175));
        let test_len = (n / 5).max((n > 2) as usize);
        let rest = n - test_len;
        let validation_len = (rest / 10).max((rest > 2) as usize);
        let frames = |picked: &[usize]| {
            let mut v: Vec<usize> = picked.iter().flat_map(|&u| units[u].clone()).collect();
            v.sort_unstable();
            v
        };
        Splits {
            test: frames(&order[..test_len]),
            validation: frames(&order[test_len..test_len + validation_len]),
            train: frames(&order[test_len + validation_len..]),
        }
    }
}

/// Count, label mean/std/min/max and a text histogram (`autojoin data stats`).
pub fn stats_text(data: &Dataset) -> String {
    let n = data.len();
    let l = &data.labels;
    let mean = l.iter().map(|&v| v as f64).sum::<f64>() / n as f64;
    let std = (l.iter().map(|&v| (v as f64 - mean).powi(2)).sum::<f64>() / n as f64).sqrt();
    let (min, max) = l.iter().fold((f32::INFINITY, f32::NEG_INFINITY), |(a, b), &v| (a.min(v), b.max(v)));
    let mut s = format!(
        "frames: {n}\nlabel (wheel degrees / {STEERING_RATIO}): mean {mean:.3}, std {std:.3}, min {min:.3}, max {max:.3}\n"
    );
    let bins = 15;
    let width = ((max - min) / bins as f32).max(1e-6);
    let mut counts = vec![0usize; bins];
    for &v in l {
        counts[(((v - min) / width) as usize).min(bins - 1)] += 1;
    }
    let peak = *counts.iter().max().unwrap_or(&1);
    for (i, &c) in counts.iter().enumerate() {
        let lo = min + i as f32 * width;
        let bar = "#".repeat((c * 50).div_ceil(peak.max(1)));
        s += &format!("{:>9.2} .. {:>9.2} {:>7} {bar}\n", lo, lo + width, c);
    }
    s
}

/// A grid of frames labelled with their angles (`autojoin data preview`).
pub fn preview(data: &Dataset, count: usize) -> crate::plot::Canvas {
    use crate::plot::{BLACK, CHAR_HEIGHT, Canvas, WHITE};
    let count = count.min(data.len()).max(1);
    let cols = 4;
    let rows = count.div_ceil(cols);
    let (gap, label) = (6, CHAR_HEIGHT + 6);
    let mut canvas = Canvas::new(cols * (WIDTH + gap) + gap, rows * (HEIGHT + label + gap) + gap, WHITE);
    let step = (data.len() / count).max(1);
    for k in 0..count.min(data.len()) {
        let i = k * step;
        let (x, y) = (gap + (k % cols) * (WIDTH + gap), gap + (k / cols) * (HEIGHT + label + gap));
        canvas.blit(x, y, WIDTH, HEIGHT, data.image(i));
        let text = format!("{:+.2} deg ({:+.0} wheel)", data.labels[i], data.labels[i] * STEERING_RATIO);
        canvas.text(x, y + HEIGHT + 3, &text, BLACK, 1);
    }
    canvas
}

/// `indices` in batches of exactly `batch`, the last one padded by wrapping around (static
/// shapes); each batch comes with how many of its positions are real.
pub fn padded_batches(indices: &[usize], batch: usize) -> Vec<(Vec<usize>, usize)> {
    indices
        .chunks(batch)
        .map(|c| {
            let mut b = c.to_vec();
            let real = b.len();
            let mut k = 0;
            while b.len() < batch {
                b.push(indices[k % indices.len()]);
                k += 1;
            }
            (b, real)
        })
        .collect()
}
