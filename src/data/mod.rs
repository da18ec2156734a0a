//! Data sets: the built-in synthetic set and the file formats recordings come in, each one file
//! (a [`Format`] in [`FORMATS`]), all preprocessed to 200 x 66 RGB u8 with labels in the label
//! unit (steering-wheel degrees / 15.06); splits; statistics; and residency on the GPU.

pub mod authors;
pub mod balance;
pub mod csv_index;
pub mod donkey;
pub mod images;
mod index;
pub mod resident;
mod split;
pub mod sullychen;
pub mod synthetic;
pub mod udacity;
mod write;

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};
use crate::frame::{HEIGHT, LEN as IMAGE_BYTES, WIDTH};

pub use index::{Entry, Listing, Problem, Role};
pub use split::{SPLIT_BLOCK, SplitMode, Splits};
pub use write::{MAX_SYNTH_FRAMES, SynthSpec, write_synthetic};

/// Steering ratio of the 2014 Honda Civic that recorded SullyChen's set: wheel / road-wheel.
pub const STEERING_RATIO: f32 = 15.06;

/// Frames in the default synthetic set.
pub const DEFAULT_SYNTHETIC: usize = 3000;

/// A file format recordings come in: how it is recognised, read and labelled. Adding one is a
/// file implementing this and its line in [`FORMATS`].
pub trait Format: Sync {
    /// What it is called in messages (`data stats`, errors).
    fn name(&self) -> &'static str;
    /// Whether `path` (as `--data` names it) holds data in this format, by its files.
    fn detects(&self, path: &Path) -> bool;
    /// Check before any work that the files it needs can be read.
    fn check(&self, path: &Path) -> Result<()>;
    /// The unit its angles are recorded in and how they become labels.
    fn unit(&self, options: &LoadOptions) -> String;
    /// The wheel degrees a recorded 1.0 stands for, for formats that record steering in
    /// [-1, 1] (and take `--angle-scale`).
    fn default_angle_scale(&self) -> Option<f32> {
        None
    }
    /// Whether it records several cameras (and takes `--cameras`, `--side-offset`).
    fn takes_cameras(&self) -> bool {
        false
    }
    /// Every frame its index files name, and each line that is not one.
    fn list(&self, path: &Path, options: &LoadOptions) -> Result<Listing>;
    /// Its name for `data synth --format`.
    fn key(&self) -> &'static str;
    /// Write synthetic frames as a recording in this format into the folder `into`, recording
    /// the paths they will have once it is renamed to `spec.dir` (see [`write_synthetic`]).
    fn write_synthetic(&self, _: &SynthSpec, _into: &Path) -> Result<()> {
        Err(Error::invalid(format!("data synth does not write a {}", self.name())))
    }
}

/// The format `data synth --format` names.
pub fn format_named(key: &str) -> Result<&'static dyn Format> {
    FORMATS.iter().copied().find(|f| f.key() == key).ok_or_else(|| {
        let keys: Vec<&str> = FORMATS.iter().map(|f| f.key()).collect();
        Error::setting("--format", format!("unknown format {key:?}; one of {}", keys.join(", ")))
    })
}

/// Every file format, in the order `--data` tries them.
pub static FORMATS: &[&dyn Format] =
    &[&sullychen::SullyChen, &csv_index::CsvIndex, &authors::Authors, &udacity::Udacity, &donkey::Donkey];

/// How a source's files are read (what every command that loads data takes).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct LoadOptions {
    /// Skip missing or corrupt images and malformed lines (and say which).
    #[serde(default)]
    pub skip_bad: bool,
    /// The steering-wheel degrees a recorded steering of 1.0 stands for in sources that record
    /// steering in [-1, 1] (`None`: the format's own, 376.5 for Udacity logs and DonkeyCar tubs).
    #[serde(default)]
    pub angle_scale: Option<f32>,
    /// Udacity simulator logs: the center camera only, or all three.
    #[serde(default)]
    pub cameras: Cameras,
    /// With all cameras: the steering added to the left camera's images and taken from the
    /// right camera's, in the log's [-1, 1] unit.
    #[serde(default = "default_side_offset")]
    pub side_offset: f32,
    /// Pixels cut from each edge of a recorded frame before the resize (none: the whole frame).
    #[serde(default)]
    pub crop: Option<crate::frame::Crop>,
}

/// `--side-offset`'s default: the value most Udacity simulator projects use (5 degrees of road
/// wheel at the simulator's 25).
pub const DEFAULT_SIDE_OFFSET: f32 = 0.2;

fn default_side_offset() -> f32 {
    DEFAULT_SIDE_OFFSET
}

impl Default for LoadOptions {
    fn default() -> Self {
        LoadOptions {
            skip_bad: false,
            angle_scale: None,
            cameras: Cameras::Center,
            side_offset: DEFAULT_SIDE_OFFSET,
            crop: None,
        }
    }
}

impl LoadOptions {
    pub fn skipping_bad(skip_bad: bool) -> LoadOptions {
        LoadOptions { skip_bad, ..LoadOptions::default() }
    }
}

/// `--cameras`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Cameras {
    #[default]
    Center,
    All,
}

crate::named::impl_named!(Cameras {
    Center = "center": "the center camera only",
    All = "all": "all three cameras (the side images' steering moved by --side-offset)",
});

/// Which recorded row (a moment of the drive, every camera's image of it) an image belongs to,
/// and whether it is a side camera's.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct CameraView {
    pub row: usize,
    pub side: bool,
}

impl CameraView {
    pub fn center(row: usize) -> CameraView {
        CameraView { row, side: false }
    }
}

/// Where data comes from, named by one string: `synthetic`, `synthetic:COUNT`, or a path that
/// one of the [`FORMATS`] recognises.
#[derive(Clone)]
pub enum Source {
    Synthetic { count: usize, seed: u64 },
    Files { format: &'static dyn Format, path: PathBuf },
}

impl PartialEq for Source {
    fn eq(&self, other: &Source) -> bool {
        match (self, other) {
            (Source::Synthetic { count: a, seed: s }, Source::Synthetic { count: b, seed: t }) => a == b && s == t,
            (Source::Files { format: f, path: p }, Source::Files { format: g, path: q }) => {
                f.name() == g.name() && p == q
            }
            _ => false,
        }
    }
}

impl std::fmt::Debug for Source {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.describe())
    }
}

impl Source {
    pub fn parse(s: &str) -> Result<Source> {
        if s == "synthetic" {
            return Ok(Source::Synthetic { count: DEFAULT_SYNTHETIC, seed: 0 });
        }
        if let Some(rest) = s.strip_prefix("synthetic:") {
            let count = rest.parse().ok().filter(|&c| c > 0).ok_or_else(|| {
                Error::setting("--data", format!("{s:?}: expected synthetic:COUNT with a positive COUNT"))
            })?;
            return Ok(Source::Synthetic { count, seed: 0 });
        }
        let path = PathBuf::from(s);
        let found: Vec<&'static dyn Format> = FORMATS.iter().copied().filter(|f| f.detects(&path)).collect();
        match found[..] {
            [format] => Ok(Source::Files { format, path }),
            [] => Err(Error::setting(
                "--data",
                format!(
                    "{s:?} is not a data source: use synthetic, synthetic:COUNT, a folder holding {} (SullyChen), {} and \
                 {} (the AutoJoin authors' layout), {} (a Udacity simulator log) or {} (a DonkeyCar tub), or a .csv \
                 index",
                    sullychen::INDEX,
                    authors::TRAIN,
                    authors::TEST,
                    udacity::LOG,
                    donkey::MANIFEST
                ),
            )),
            _ => {
                let names: Vec<&str> = found.iter().map(|f| f.name()).collect();
                Err(Error::setting(
                    "--data",
                    format!(
                        "{s:?} holds data in more than one format ({}); name the index file itself, or move one away",
                        names.join(", ")
                    ),
                ))
            }
        }
    }

    /// Check before any work that the source can be loaded with `options`: its index is
    /// readable, the options are ones its format takes, and a synthetic set fits in memory.
    pub fn check(&self, options: &LoadOptions) -> Result<()> {
        let format = match self {
            Source::Synthetic { count, .. } => {
                check_fits_in_memory(*count, &self.describe())?;
                None
            }
            Source::Files { format, path } => {
                format.check(path)?;
                Some(*format)
            }
        };
        let what = || format.map_or("the synthetic set".to_string(), |f| format!("a {}", f.name()));
        if options.angle_scale.is_some() && format.and_then(|f| f.default_angle_scale()).is_none() {
            return Err(Error::setting(
                "--angle-scale",
                format!(
                    "--angle-scale applies to sources that record steering in [-1, 1] (Udacity logs, DonkeyCar tubs), not \
                 to {}",
                    what()
                ),
            ));
        }
        if let Some(scale) = options.angle_scale.filter(|s| !(s.is_finite() && *s > 0.0)) {
            return Err(Error::setting(
                "--angle-scale",
                format!("--angle-scale {scale}: give the positive wheel degrees 1.0 stands for"),
            ));
        }
        if options.cameras == Cameras::All && !format.is_some_and(|f| f.takes_cameras()) {
            return Err(Error::setting(
                "--cameras",
                format!("--cameras all applies to Udacity simulator logs, not to {}", what()),
            ));
        }
        if !options.side_offset.is_finite() || options.side_offset.abs() > 1.0 {
            return Err(Error::setting(
                "--side-offset",
                format!("--side-offset {}: a steering in [-1, 1]", options.side_offset),
            ));
        }
        Ok(())
    }

    pub fn describe(&self) -> String {
        match self {
            Source::Synthetic { count, seed } => format!("synthetic:{count} (seed {seed})"),
            Source::Files { format, path } => format!("{} ({})", path.display(), format.name()),
        }
    }

    /// What its labels are made from.
    pub fn unit(&self, options: &LoadOptions) -> String {
        match self {
            Source::Synthetic { .. } => "the synthetic scenes' road-wheel degrees (the label unit)".into(),
            Source::Files { format, .. } => format.unit(options),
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
    /// Each frame's recorded row and camera, where the source has several cameras in use.
    pub views: Option<Vec<CameraView>>,
    /// Each frame's recorded throttle, where the source records one (Udacity logs, DonkeyCar
    /// tubs, a CSV index's `throttle` column, the synthetic scenes).
    pub throttle: Option<Vec<f32>>,
    /// Each frame's recorded speed, where the source records one (Udacity logs, in mph).
    pub speed: Option<Vec<f32>>,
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
        d.views = self.views.as_ref().map(|v| indices.iter().map(|&i| v[i]).collect());
        d.throttle = self.throttle.as_ref().map(|t| indices.iter().map(|&i| t[i]).collect());
        d.speed = self.speed.as_ref().map(|s| indices.iter().map(|&i| s[i]).collect());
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

/// Refuse `frames` frames that would not fit in the memory this machine has free.
pub fn check_fits_in_memory(frames: usize, what: &str) -> Result<()> {
    let needed = (frames as u64).saturating_mul(IMAGE_BYTES as u64);
    match crate::host::available_memory() {
        Some(free) if needed > free => Err(Error::out_of_memory(
            format!(
                "{what} needs {:.1} GB for its frames; this machine has {:.1} GB free, enough for about {} frames",
                needed as f64 / 1e9,
                free as f64 / 1e9,
                free / IMAGE_BYTES as u64
            ),
            None,
        )),
        _ => Ok(()),
    }
}

/// Load and preprocess a whole source. Bad entries stop loading with an error naming the file
/// and line, unless `options.skip_bad`, when they are skipped and reported.
pub fn load(source: &Source, options: &LoadOptions) -> Result<(Dataset, LoadReport)> {
    source.check(options)?;
    let (data, report) = match source {
        Source::Synthetic { count, seed } => {
            let (mut images, labels) = synthetic::render_many(*seed, *count, WIDTH, HEIGHT);
            if let Some(crop) = options.crop {
                // The built-in scenes' recorded frame is the network's own size.
                for frame in images.chunks_exact_mut(IMAGE_BYTES) {
                    let fitted = crate::frame::fit(WIDTH, HEIGHT, frame.to_vec(), Some(crop));
                    frame.copy_from_slice(&fitted.map_err(|e| Error::setting("--crop", e))?);
                }
            }
            let names = (0..*count).map(|i| format!("synthetic #{i}")).collect();
            let throttle = Some(labels.iter().map(|&l| synthetic::throttle(l)).collect());
            let data = Dataset { images, labels, names, roles: None, views: None, throttle, speed: None };
            (data, LoadReport::default())
        }
        Source::Files { format, path } => index::load(format.list(path, options)?, options.skip_bad, options.crop)?,
    };
    if data.is_empty() {
        let path = match source {
            Source::Files { path, .. } => path.clone(),
            Source::Synthetic { .. } => PathBuf::from(source.describe()),
        };
        return Err(Error::data(path, None, format!("{} holds no usable frames", source.describe())));
    }
    Ok((data, report))
}

/// The source and its unit, the count, label mean/std/min/max and a text histogram (`autojoin
/// data stats`).
pub fn stats_text(data: &Dataset, source: &Source, options: &LoadOptions) -> String {
    let n = data.len();
    let l = &data.labels;
    let mean = l.iter().map(|&v| v as f64).sum::<f64>() / n as f64;
    let std = (l.iter().map(|&v| (v as f64 - mean).powi(2)).sum::<f64>() / n as f64).sqrt();
    let (min, max) = l.iter().fold((f32::INFINITY, f32::NEG_INFINITY), |(a, b), &v| (a.min(v), b.max(v)));
    let side = data.views.as_ref().map_or(0, |v| v.iter().filter(|v| v.side).count());
    let sides = if side > 0 { format!(" ({side} of them side cameras', for training only)") } else { String::new() };
    let mut s = format!(
        "source: {}\nlabels from: {}\nframes: {n}{sides}\nlabel (wheel degrees / {STEERING_RATIO}): mean {mean:.3}, std {std:.3}, min {min:.3}, max {max:.3}\n",
        source.describe(),
        source.unit(options)
    );
    if let Some(t) = &data.throttle {
        let mean = t.iter().map(|&v| v as f64).sum::<f64>() / n as f64;
        let (lo, hi) = t.iter().fold((f32::INFINITY, f32::NEG_INFINITY), |(a, b), &v| (a.min(v), b.max(v)));
        s += &format!("throttle (as recorded): mean {mean:.3}, min {lo:.3}, max {hi:.3}\n");
    }
    let grid = balance::Bins::over(l.iter().copied(), balance::STATS_BINS);
    let counts = grid.histogram(l.iter().copied());
    let peak = *counts.iter().max().unwrap_or(&1);
    for (i, &c) in counts.iter().enumerate() {
        let lo = grid.min + i as f32 * grid.width;
        let bar = "#".repeat((c * 50).div_ceil(peak.max(1)));
        s += &format!("{:>9.2} .. {:>9.2} {:>7} {bar}\n", lo, lo + grid.width, c);
    }
    s
}

/// A grid of frames labelled with their angles (`autojoin data preview`). With `cut` (the same
/// frames loaded cut by a crop, `data` then holding them whole), each whole frame has the
/// rectangle the crop keeps drawn on it, and the cut frame the network sees beside it.
pub fn preview(data: &Dataset, count: usize, cut: Option<(&Dataset, crate::frame::Crop)>) -> crate::plot::Canvas {
    use crate::plot::{BLACK, CHAR_HEIGHT, Canvas, WHITE};
    let count = count.min(data.len()).max(1);
    let (cols, per_frame) = if cut.is_some() { (2, 2) } else { (4, 1) };
    let rows = count.div_ceil(cols);
    let (gap, label) = (6, CHAR_HEIGHT + 6);
    let cell = per_frame * (WIDTH + gap);
    let mut canvas = Canvas::new(cols * cell + gap, rows * (HEIGHT + label + gap) + gap, WHITE);
    let step = (data.len() / count).max(1);
    for k in 0..count.min(data.len()) {
        let i = k * step;
        let (x, y) = (gap + (k % cols) * cell, gap + (k / cols) * (HEIGHT + label + gap));
        canvas.blit(x, y, WIDTH, HEIGHT, data.image(i));
        let mut text = format!("{:+.2} deg ({:+.0} wheel)", data.labels[i], data.labels[i] * STEERING_RATIO);
        if let Some((frames, crop)) = cut {
            let (w, h) =
                image::image_dimensions(&data.names[i]).map_or((WIDTH, HEIGHT), |(w, h)| (w as usize, h as usize));
            if let Ok((kx, ky, kw, kh)) = crop.kept(w, h) {
                // The kept rectangle, scaled from the recorded frame to the shown one.
                let sx = |v: usize| (v * WIDTH / w).min(WIDTH - 1);
                let sy = |v: usize| (v * HEIGHT / h).min(HEIGHT - 1);
                let (x0, y0, x1, y1) = (sx(kx), sy(ky), sx(kx + kw - 1), sy(ky + kh - 1));
                let red = [230, 30, 30];
                canvas.fill_rect(x + x0, y + y0, x1 - x0 + 1, 1, red);
                canvas.fill_rect(x + x0, y + y1, x1 - x0 + 1, 1, red);
                canvas.fill_rect(x + x0, y + y0, 1, y1 - y0 + 1, red);
                canvas.fill_rect(x + x1, y + y0, 1, y1 - y0 + 1, red);
            }
            canvas.blit(x + WIDTH + gap, y, WIDTH, HEIGHT, frames.image(i));
            text += &format!("   whole {w} x {h} | cut {crop}");
        }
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
