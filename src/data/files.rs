//! SullyChen folders (`data.txt` of `NAME.jpg ANGLE` or `NAME.jpg ANGLE,DATE TIME`), CSV
//! indexes (`path,angle`, optional header, paths relative to the index; with a header naming
//! `path`, `angle` and `split`, each frame's split given) and the AutoJoin authors' layout
//! (`labels_train.csv` and `labels_test.csv` of `NAME.ext,...,ANGLE`, images `train/NAME.jpg`
//! and `test/clean/NAME.jpg`). Angles are steering-wheel degrees; frames are decoded with `image`
//! and resized to 200 x 66 by area averaging, on all cores.

use std::fmt;
use std::path::{Path, PathBuf};

use super::{Dataset, LoadReport};
use crate::error::{Error, Result};
use crate::frame::LEN;

/// Steering ratio of the 2014 Honda Civic that recorded SullyChen's set: wheel / road-wheel.
pub const STEERING_RATIO: f32 = 15.06;

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Format {
    SullyChen,
    Csv,
    /// The authors' `labels_*.csv`: the first field names the image (its extension replaced by
    /// `.jpg`), the last is the angle.
    Authors,
}

/// Which split a source puts a frame in.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Role {
    Train,
    Validation,
    Test,
}

impl Role {
    fn parse(text: &str) -> std::result::Result<Role, String> {
        match text.trim().to_ascii_lowercase().as_str() {
            "train" => Ok(Role::Train),
            "val" | "validation" => Ok(Role::Validation),
            "test" => Ok(Role::Test),
            other => Err(format!("split {other:?}: expected train, val or test")),
        }
    }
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

/// One line of an index: its number, the image it names, the angle (wheel degrees) and the
/// split the index puts it in, if it says.
#[derive(Clone, Debug, PartialEq)]
pub struct Entry {
    pub line: usize,
    pub image: PathBuf,
    pub angle: f32,
    pub role: Option<Role>,
}

/// A CSV header's `path`, `angle` and `split` columns (a header naming `split`).
#[derive(Clone, Copy, Debug)]
struct Columns {
    path: usize,
    angle: usize,
    split: usize,
    count: usize,
}

impl Columns {
    fn of_header(line: &str) -> Option<std::result::Result<Columns, String>> {
        let names: Vec<String> = line.split(',').map(|n| n.trim().trim_matches('"').to_ascii_lowercase()).collect();
        let split = names.iter().position(|n| n == "split")?;
        let find = |name: &str| {
            names.iter().position(|n| n == name).ok_or(format!("a header with a split column names `{name}` too"))
        };
        Some(find("path").and_then(|path| Ok(Columns { path, angle: find("angle")?, split, count: names.len() })))
    }

    fn parse(&self, line: &str, dir: &Path) -> std::result::Result<(PathBuf, f32, Option<Role>), String> {
        let fields: Vec<&str> = line.split(',').collect();
        if fields.len() != self.count {
            return Err(format!("{} fields, the header has {}", fields.len(), self.count));
        }
        let name = fields[self.path].trim().trim_matches('"');
        if name.is_empty() {
            return Err("no image name".into());
        }
        Ok((dir.join(name), parse_angle(fields[self.angle])?, Some(Role::parse(fields[self.split])?)))
    }
}

/// The entries of an index file's text, and each line that is not one as a problem naming
/// `index:line`. Image paths are relative to `dir`.
pub fn parse_index(text: &str, format: Format, index: &Path, dir: &Path) -> (Vec<Entry>, Vec<Problem>) {
    let mut entries = Vec::new();
    let mut problems = Vec::new();
    let mut columns = None;
    for (i, line) in text.lines().enumerate() {
        let problem = |what| Problem { file: index.to_path_buf(), line: i + 1, what };
        if i == 0 && format == Format::Csv {
            match Columns::of_header(line) {
                Some(Ok(c)) => {
                    columns = Some(c);
                    continue;
                }
                Some(Err(what)) => {
                    problems.push(problem(what));
                    return (entries, problems);
                }
                None => {}
            }
        }
        let parsed = match columns {
            _ if line.trim().is_empty() => Ok(None),
            Some(c) => c.parse(line.trim(), dir).map(Some),
            None => parse_line(format, line, i == 0, dir).map(|e| e.map(|(image, angle)| (image, angle, None))),
        };
        match parsed {
            Ok(Some((image, angle, role))) => entries.push(Entry { line: i + 1, image, angle, role }),
            Ok(None) => {}
            Err(what) => problems.push(problem(what)),
        }
    }
    (entries, problems)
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
        Format::Csv | Format::Authors => {
            let (path, angle) = line.rsplit_once(',').ok_or("expected `path,angle`")?;
            // A first line whose angle is not a number is a header.
            if first && angle.trim().parse::<f32>().is_err() {
                return Ok(None);
            }
            let path = path.trim().trim_matches('"');
            if format == Format::Authors {
                let name = path.split(',').next().unwrap_or("").trim().trim_matches('"');
                if name.is_empty() {
                    return Err("no image name".into());
                }
                return Ok(Some((dir.join(Path::new(name).with_extension("jpg")), parse_angle(angle)?)));
            }
            (path, angle)
        }
    };
    if name.is_empty() {
        return Err("no image name".into());
    }
    Ok(Some((dir.join(name), parse_angle(angle)?)))
}

fn decode(path: &Path) -> std::result::Result<Vec<u8>, String> {
    crate::frame::load(path).map_err(|e| e.to_string())
}

/// Load the frames of an index; each frame's split is `role`, or the index's own where it gives
/// one.
pub fn load_index(
    index: &Path,
    dir: &Path,
    format: Format,
    role: Option<Role>,
    skip_bad: bool,
) -> Result<(Dataset, LoadReport)> {
    let text = std::fs::read_to_string(index).map_err(|e| Error::io(index, e))?;
    let mut report = LoadReport::default();
    let fail = |report: &mut LoadReport, problem: Problem| -> Result<()> {
        if skip_bad {
            report.skipped.push(problem);
            Ok(())
        } else {
            Err(Error::invalid(format!("{problem} (use --skip-bad to skip bad entries)")))
        }
    };
    let (entries, problems) = parse_index(&text, format, index, dir);
    for problem in problems {
        fail(&mut report, problem)?;
    }
    let (mut images, errors) = decode_all(&entries);
    let mut data = Dataset::default();
    let mut roles = Vec::new();
    // Keep the frames that decoded, moving each down into place (the buffer is never copied).
    let mut kept = 0;
    for (i, (entry, error)) in entries.iter().zip(errors).enumerate() {
        match error {
            None => {
                images.copy_within(i * LEN..(i + 1) * LEN, kept * LEN);
                kept += 1;
                data.labels.push(entry.angle / STEERING_RATIO);
                data.names.push(entry.image.display().to_string());
                roles.push(entry.role.or(role));
            }
            Some(what) => fail(&mut report, Problem { file: index.to_path_buf(), line: entry.line, what })?,
        }
    }
    images.truncate(kept * LEN);
    data.images = images;
    if roles.iter().any(Option::is_some) {
        data.roles = Some(roles.into_iter().map(|r| r.unwrap_or(Role::Train)).collect());
    }
    Ok((data, report))
}

/// Decode every entry's image on all cores straight into one frame buffer (so loading needs
/// little more than the frames' own size), with a progress bar on a terminal. Returns the
/// buffer and, per entry, what went wrong if it did.
fn decode_all(entries: &[Entry]) -> (Vec<u8>, Vec<Option<String>>) {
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
    let mut images = vec![0u8; entries.len() * LEN];
    let mut errors = Vec::with_capacity(entries.len());
    std::thread::scope(|s| {
        let handles: Vec<_> = entries
            .chunks(per)
            .zip(images.chunks_mut(per * LEN))
            .map(|(chunk, slots)| {
                let bar = bar.clone();
                s.spawn(move || {
                    chunk
                        .iter()
                        .zip(slots.chunks_exact_mut(LEN))
                        .map(|(e, slot)| {
                            bar.inc(1);
                            decode(&e.image).map(|pixels| slot.copy_from_slice(&pixels)).err()
                        })
                        .collect::<Vec<_>>()
                })
            })
            .collect();
        for h in handles {
            errors.extend(h.join().expect("decoding threads do not panic"));
        }
    });
    bar.finish_and_clear();
    (images, errors)
}

/// The most frames `data synth` writes in one folder.
pub const MAX_SYNTH_FRAMES: usize = 10_000_000;
/// Frames rendered, encoded and written per chunk (peak memory does not grow with the count).
const SYNTH_CHUNK: usize = 256;
const JPEG_QUALITY: u8 = 92;

/// Write a SullyChen-format folder of `count` synthetic frames of `width` x `height`: `0.jpg`,
/// `1.jpg`, ... and `data.txt` (`NAME.jpg ANGLE`, angles in steering-wheel degrees), streamed to
/// disk chunk by chunk. A folder that holds a data set already is refused.
pub fn write_synthetic(dir: &Path, count: usize, seed: u64, (width, height): (usize, usize)) -> Result<()> {
    if count == 0 || count > MAX_SYNTH_FRAMES {
        return Err(Error::invalid(format!("--count {count}: write between 1 and {MAX_SYNTH_FRAMES} frames")));
    }
    let index_path = dir.join("data.txt");
    if index_path.exists() {
        return Err(Error::invalid(format!(
            "{} holds a data set already ({}); write to a new folder",
            dir.display(),
            index_path.display()
        )));
    }
    std::fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
    let bar = indicatif::ProgressBar::new(count as u64);
    bar.set_style(
        indicatif::ProgressStyle::with_template("writing {pos}/{len} frames {bar:40} eta {eta}")
            .expect("valid template"),
    );
    if count < 500 {
        bar.set_draw_target(indicatif::ProgressDrawTarget::hidden());
    }
    let mut index = String::new();
    for first in (0..count).step_by(SYNTH_CHUNK) {
        let n = SYNTH_CHUNK.min(count - first);
        let (pixels, labels) = super::synthetic::render_range(seed, first, n, width, height);
        for (k, (frame, label)) in pixels.chunks_exact(width * height * 3).zip(labels).enumerate() {
            let name = format!("{}.jpg", first + k);
            let path = dir.join(&name);
            let mut data = Vec::new();
            let encoder = image::codecs::jpeg::JpegEncoder::new_with_quality(&mut data, JPEG_QUALITY);
            image::ImageEncoder::write_image(
                encoder,
                frame,
                width as u32,
                height as u32,
                image::ExtendedColorType::Rgb8,
            )
            .map_err(|e| Error::invalid(format!("{}: {e}", path.display())))?;
            crate::fsutil::write_atomic(&path, &data)?;
            index += &format!("{name} {:.6}\n", label * STEERING_RATIO);
        }
        bar.inc(n as u64);
    }
    bar.finish_and_clear();
    // The index last: a folder without data.txt is not a data set, so an interrupted write is
    // never mistaken for a whole one.
    crate::fsutil::write_atomic(&index_path, index.as_bytes())
}
