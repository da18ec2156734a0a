//! SullyChen folders (`data.txt` of `NAME.jpg ANGLE` or `NAME.jpg ANGLE,DATE TIME`) and CSV
//! indexes (`path,angle`, optional header, paths relative to the index). Angles are
//! steering-wheel degrees; frames are decoded with `image` and resized to 200 x 66 by area
//! averaging, on all cores.

use std::fmt;
use std::path::{Path, PathBuf};

use super::{Dataset, LoadReport};
use crate::error::{Error, Result};
use crate::frame::{HEIGHT, WIDTH};

/// Steering ratio of the 2014 Honda Civic that recorded SullyChen's set: wheel / road-wheel.
pub const STEERING_RATIO: f32 = 15.06;

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Format {
    SullyChen,
    Csv,
}

/// A bad entry: where it is and what is wrong.
#[derive(Clone, Debug)]
pub struct Problem {
    pub file: PathBuf,
    pub line: usize,
    pub what: String,
}

impl fmt::Display for Problem {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}:{}: {}", self.file.display(), self.line, self.what)
    }
}

struct Entry {
    line: usize,
    image: PathBuf,
    angle: f32,
}

fn parse_angle(text: &str) -> std::result::Result<f32, String> {
    let v: f32 = text.trim().parse().map_err(|_| format!("angle {:?} is not a number", text.trim()))?;
    if !v.is_finite() {
        return Err(format!("angle {v} is not finite"));
    }
    Ok(v)
}

fn parse_line(
    format: Format,
    line: &str,
    first: bool,
    dir: &Path,
) -> std::result::Result<Option<(PathBuf, f32)>, String> {
    let line = line.trim();
    if line.is_empty() {
        return Ok(None);
    }
    let (name, angle) = match format {
        // `NAME.jpg ANGLE` or `NAME.jpg ANGLE,YYYY-MM-DD HH:MM:SS:MS`
        Format::SullyChen => {
            let (name, rest) = line.split_once(char::is_whitespace).ok_or("expected `NAME.jpg ANGLE`")?;
            let angle = rest.trim().split(',').next().unwrap_or("");
            (name, angle)
        }
        Format::Csv => {
            let (path, angle) = line.rsplit_once(',').ok_or("expected `path,angle`")?;
            // A first line whose angle is not a number is a header.
            if first && angle.trim().parse::<f32>().is_err() {
                return Ok(None);
            }
            (path.trim().trim_matches('"'), angle)
        }
    };
    Ok(Some((dir.join(name), parse_angle(angle)?)))
}

fn decode(path: &Path) -> std::result::Result<Vec<u8>, String> {
    let img = image::ImageReader::open(path)
        .map_err(|e| format!("cannot open {}: {e}", path.display()))?
        .with_guessed_format()
        .map_err(|e| format!("cannot read {}: {e}", path.display()))?
        .decode()
        .map_err(|e| format!("cannot decode {}: {e}", path.display()))?
        .to_rgb8();
    let small = if (img.width(), img.height()) == (WIDTH as u32, HEIGHT as u32) {
        img
    } else {
        // thumbnail() averages the source pixels each target pixel covers: an area filter.
        image::imageops::thumbnail(&img, WIDTH as u32, HEIGHT as u32)
    };
    Ok(small.into_raw())
}

pub fn load_index(index: &Path, dir: &Path, format: Format, skip_bad: bool) -> Result<(Dataset, LoadReport)> {
    let text = std::fs::read_to_string(index).map_err(|e| Error::io(index, e))?;
    let mut entries = Vec::new();
    let mut report = LoadReport::default();
    let fail = |report: &mut LoadReport, problem: Problem| -> Result<()> {
        if skip_bad {
            report.skipped.push(problem);
            Ok(())
        } else {
            Err(Error::invalid(format!("{problem} (use --skip-bad to skip bad entries)")))
        }
    };
    for (i, line) in text.lines().enumerate() {
        match parse_line(format, line, i == 0, dir) {
            Ok(Some((image, angle))) => entries.push(Entry { line: i + 1, image, angle }),
            Ok(None) => {}
            Err(what) => fail(&mut report, Problem { file: index.to_path_buf(), line: i + 1, what })?,
        }
    }
    let decoded = decode_all(&entries);
    let mut data = Dataset::default();
    for (entry, result) in entries.iter().zip(decoded) {
        match result {
            Ok(pixels) => {
                data.images.extend_from_slice(&pixels);
                data.labels.push(entry.angle / STEERING_RATIO);
                data.names.push(entry.image.display().to_string());
            }
            Err(what) => fail(&mut report, Problem { file: index.to_path_buf(), line: entry.line, what })?,
        }
    }
    Ok((data, report))
}

/// Decode every entry's image on all cores, with a progress bar on a terminal.
fn decode_all(entries: &[Entry]) -> Vec<std::result::Result<Vec<u8>, String>> {
    let bar = indicatif::ProgressBar::new(entries.len() as u64);
    bar.set_style(
        indicatif::ProgressStyle::with_template("decoding {pos}/{len} frames {bar:40} eta {eta}")
            .expect("valid template"),
    );
    if entries.len() < 500 {
        bar.set_draw_target(indicatif::ProgressDrawTarget::hidden());
    }
    let threads = std::thread::available_parallelism().map_or(1, |n| n.get());
    let per = entries.len().div_ceil(threads).max(1);
    let mut results = Vec::with_capacity(entries.len());
    std::thread::scope(|s| {
        let handles: Vec<_> = entries
            .chunks(per)
            .map(|chunk| {
                let bar = bar.clone();
                s.spawn(move || {
                    chunk
                        .iter()
                        .map(|e| {
                            bar.inc(1);
                            decode(&e.image)
                        })
                        .collect::<Vec<_>>()
                })
            })
            .collect();
        for h in handles {
            results.extend(h.join().expect("decoding threads do not panic"));
        }
    });
    bar.finish_and_clear();
    results
}

/// Write a SullyChen-format folder: `0.jpg`, `1.jpg`, ... and `data.txt` (`NAME.jpg ANGLE`,
/// angles in steering-wheel degrees).
pub fn write_sullychen(dir: &Path, frames: &[Vec<u8>], width: usize, height: usize, labels: &[f32]) -> Result<()> {
    std::fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
    let mut index = String::new();
    for (i, (frame, label)) in frames.iter().zip(labels).enumerate() {
        let name = format!("{i}.jpg");
        let path = dir.join(&name);
        let mut data = Vec::new();
        let encoder = image::codecs::jpeg::JpegEncoder::new_with_quality(&mut data, 92);
        image::ImageEncoder::write_image(encoder, frame, width as u32, height as u32, image::ExtendedColorType::Rgb8)
            .map_err(|e| Error::invalid(format!("{}: {e}", path.display())))?;
        crate::fsutil::write_atomic(&path, &data)?;
        index += &format!("{name} {:.6}\n", label * STEERING_RATIO);
    }
    crate::fsutil::write_atomic(&dir.join("data.txt"), index.as_bytes())
}
