//! SullyChen's driving set: a folder of JPEG frames and `data.txt`, one line per frame,
//! `NAME.jpg ANGLE` or `NAME.jpg ANGLE,YYYY-MM-DD HH:MM:SS:MS`, the angle in steering-wheel
//! degrees. The format has no header: every line that is not blank is a frame.

use std::path::Path;

use super::index::{self, Entry, Listing};
use super::{Format, LoadOptions, STEERING_RATIO, SynthSpec, synthetic, write};
use crate::error::Result;

pub const INDEX: &str = "data.txt";

pub struct SullyChen;

impl Format for SullyChen {
    fn name(&self) -> &'static str {
        "SullyChen folder"
    }

    fn detects(&self, path: &Path) -> bool {
        path.join(INDEX).is_file()
    }

    fn check(&self, path: &Path) -> Result<()> {
        index::readable(&path.join(INDEX))
    }

    fn unit(&self, _: &LoadOptions) -> String {
        format!("steering-wheel degrees ({INDEX}), divided by {STEERING_RATIO}")
    }

    fn list(&self, path: &Path, _: &LoadOptions) -> Result<Listing> {
        let file = path.join(INDEX);
        Ok(parse(&index::read_text(&file)?, &file, path))
    }

    fn key(&self) -> &'static str {
        "sullychen"
    }

    /// `0.jpg`, `1.jpg`, ... at SullyChen's 455 x 256 unless told, and `data.txt`.
    fn write_synthetic(&self, spec: &SynthSpec, into: &Path) -> Result<()> {
        let mut lines = String::new();
        write::each_frame(spec, spec.size.unwrap_or(synthetic::SULLYCHEN_SIZE), &[0.0], &mut |k, jpegs, label| {
            let name = format!("{k}.jpg");
            lines += &format!("{name} {:.6}\n", label * STEERING_RATIO);
            crate::fsutil::write_atomic(&into.join(name), &jpegs[0])
        })?;
        crate::fsutil::write_atomic(&into.join(INDEX), lines.as_bytes())
    }
}

/// The entries of `data.txt`'s text (its images relative to `dir`) and each bad line.
pub fn parse(text: &str, file: &Path, dir: &Path) -> Listing {
    let mut listing = Listing::default();
    for (i, line) in text.lines().enumerate() {
        let line = line.trim();
        let parsed = if line.is_empty() {
            Ok(None)
        } else {
            line.split_once(char::is_whitespace).ok_or_else(|| "expected `NAME.jpg ANGLE`".to_string()).and_then(
                |(name, rest)| {
                    let angle = index::number("angle", rest.trim().split(',').next().unwrap_or(""))?;
                    Ok(Some(Entry {
                        file: file.to_path_buf(),
                        line: i + 1,
                        image: dir.join(name),
                        label: angle / STEERING_RATIO,
                        role: None,
                        view: None,
                        throttle: None,
                        speed: None,
                    }))
                },
            )
        };
        listing.push(file, i + 1, parsed);
    }
    listing
}
