//! What every file format shares: entries (an image, its label, where the format named it),
//! problems that name file, line and field, and loading a listing of entries into frames:
//! decoded on all cores and resized to 200 x 66 by area averaging.

use std::fmt;
use std::path::{Path, PathBuf};

use super::{CameraView, Dataset, LoadReport};
use crate::error::{Error, Result};
use crate::frame::{Crop, LEN};

/// Which split a source puts a frame in.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Role {
    Train,
    Validation,
    Test,
}

impl Role {
    pub(super) fn parse(text: &str) -> std::result::Result<Role, String> {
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
        // Line 0: the entry is the file itself (an image named on the command line).
        let file = self.file.display().to_string();
        match self.line {
            0 if self.what.starts_with(&file) => f.write_str(&self.what),
            0 => write!(f, "{file}: {}", self.what),
            line => write!(f, "{file}:{line}: {}", self.what),
        }
    }
}

/// One frame a format names: the file and line that name it, its image, its label (in the
/// label unit, wheel degrees / 15.06), the split the source puts it in if it says, and for a
/// side camera's image the recorded row it belongs to.
#[derive(Clone, Debug, PartialEq)]
pub struct Entry {
    pub file: PathBuf,
    pub line: usize,
    pub image: PathBuf,
    pub label: f32,
    pub role: Option<Role>,
    /// The recorded row (a frame of every camera) and whether this image is a side camera's.
    pub view: Option<CameraView>,
    /// The throttle recorded with the frame, where the format records one.
    pub throttle: Option<f32>,
    /// The car's speed when the frame was recorded, where the format records it.
    pub speed: Option<f32>,
}

/// What a format's index files list: the entries, and every line that is not one.
#[derive(Clone, Debug, Default)]
pub struct Listing {
    pub entries: Vec<Entry>,
    pub problems: Vec<Problem>,
}

impl Listing {
    /// Record what line `line` of `file` gave: an entry, or a problem.
    pub fn push(&mut self, file: &Path, line: usize, parsed: std::result::Result<Option<Entry>, String>) {
        match parsed {
            Ok(Some(entry)) => self.entries.push(entry),
            Ok(None) => {}
            Err(what) => self.problems.push(Problem { file: file.to_path_buf(), line, what }),
        }
    }
}

/// A number field `name`: finite, or what is wrong with it.
pub fn number(name: &str, text: &str) -> std::result::Result<f32, String> {
    let t = text.trim();
    let v: f32 = t.parse().map_err(|_| format!("{name} {t:?} is not a number"))?;
    if !v.is_finite() {
        return Err(format!("{name} {v} is not finite"));
    }
    Ok(v)
}

/// A file's text, with the error naming it.
/// An index file's text, without the UTF-8 byte order mark spreadsheet programs put first (it
/// is the encoding's mark, not part of the first field).
pub fn read_text(path: &Path) -> Result<String> {
    let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
    Ok(match text.strip_prefix('\u{feff}') {
        Some(rest) => rest.to_string(),
        None => text,
    })
}

/// Whether `path` can be opened for reading (checked before any work).
pub fn readable(path: &Path) -> Result<()> {
    std::fs::File::open(path).map(|_| ()).map_err(|e| Error::io(path, e))
}

/// The frames of a listing. Its problems, and entries whose image does not decode, stop
/// loading with an error naming file and line, unless `skip_bad`, when they are skipped and
/// reported. Each image is cut by `crop` before its resize.
pub fn load(listing: Listing, skip_bad: bool, crop: Option<Crop>) -> Result<(Dataset, LoadReport)> {
    let mut report = LoadReport::default();
    let fail = |report: &mut LoadReport, problem: Problem| -> Result<()> {
        if skip_bad {
            report.skipped.push(problem);
            Ok(())
        } else {
            Err(Error::data(
                &problem.file,
                (problem.line > 0).then_some(problem.line),
                format!("{problem} (use --skip-bad to skip bad entries)"),
            ))
        }
    };
    for problem in listing.problems {
        fail(&mut report, problem)?;
    }
    let entries = listing.entries;
    let (mut images, errors) = decode_all(&entries, crop);
    let mut data = Dataset::default();
    let (mut roles, mut views, mut throttles, mut speeds) = (Vec::new(), Vec::new(), Vec::new(), Vec::new());
    // Keep the frames that decoded, moving each down into place (the buffer is never copied).
    let mut kept = 0;
    for (i, (entry, error)) in entries.iter().zip(errors).enumerate() {
        match error {
            None => {
                images.copy_within(i * LEN..(i + 1) * LEN, kept * LEN);
                kept += 1;
                data.labels.push(entry.label);
                data.names.push(entry.image.display().to_string());
                roles.push(entry.role);
                views.push(entry.view);
                throttles.push(entry.throttle);
                speeds.push(entry.speed);
            }
            Some(what) => {
                fail(&mut report, Problem { file: entry.file.clone(), line: entry.line, what })?;
            }
        }
    }
    images.truncate(kept * LEN);
    data.images = images;
    if roles.iter().any(Option::is_some) {
        data.roles = Some(roles.into_iter().map(|r| r.unwrap_or(Role::Train)).collect());
    }
    // A throttle only where every frame has one (a format records it for all or none).
    data.throttle = throttles.into_iter().collect();
    data.speed = speeds.into_iter().collect();
    if views.iter().any(Option::is_some) {
        data.views = Some(views.into_iter().enumerate().map(|(i, v)| v.unwrap_or(CameraView::center(i))).collect());
    }
    Ok((data, report))
}

/// Decode every entry's image on all cores straight into one frame buffer (so loading needs
/// little more than the frames' own size), with a progress bar on a terminal. Returns the
/// buffer and, per entry, what went wrong if it did.
fn decode_all(entries: &[Entry], crop: Option<Crop>) -> (Vec<u8>, Vec<Option<String>>) {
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
                            crate::frame::load(&e.image, crop)
                                .map(|pixels| slot.copy_from_slice(&pixels))
                                .err()
                                .map(|err| err.to_string())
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
