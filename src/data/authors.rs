//! The AutoJoin authors' layout: `labels_train.csv` and `labels_test.csv` of
//! `NAME.ext,...,LABEL` rows, images `train/NAME.jpg` and `test/clean/NAME.jpg` (the first
//! field's extension replaced by `.jpg`). The label is already in the label unit, steering-wheel
//! degrees / 15.06: Shen et al.'s `standardize_data.py`, which made the format, writes wheel /
//! 15.06, and the authors' `pipeline.py` takes `float(row[-1])` as the label as it is. Their
//! reader (`csv.reader`) knows no header, so neither does this one: every row is a frame. The
//! two indexes are the source's own train and test split.

use std::path::Path;

use super::index::{self, Entry, Listing, Role};
use super::{Format, LoadOptions, SynthSpec, synthetic, write};
use crate::error::Result;

pub const TRAIN: &str = "labels_train.csv";
pub const TEST: &str = "labels_test.csv";

pub struct Authors;

impl Format for Authors {
    fn name(&self) -> &'static str {
        "the AutoJoin authors' train and test index"
    }

    fn detects(&self, path: &Path) -> bool {
        path.join(TRAIN).is_file()
    }

    fn check(&self, path: &Path) -> Result<()> {
        index::readable(&path.join(TRAIN)).and_then(|_| index::readable(&path.join(TEST)))
    }

    fn unit(&self, _: &LoadOptions) -> String {
        "steering-wheel degrees / 15.06, as the authors' labels hold them".into()
    }

    fn list(&self, path: &Path, _: &LoadOptions) -> Result<Listing> {
        let mut listing = Listing::default();
        for (name, images, role) in
            [(TRAIN, path.join("train"), Role::Train), (TEST, path.join("test/clean"), Role::Test)]
        {
            let file = path.join(name);
            let part = parse(&index::read_text(&file)?, &file, &images, role);
            listing.entries.extend(part.entries);
            listing.problems.extend(part.problems);
        }
        Ok(listing)
    }

    fn key(&self) -> &'static str {
        "authors"
    }

    /// The first 80% of the frames into `train/`, the rest into `test/clean/`, at SullyChen's
    /// 455 x 256 unless told; each index row `NAME.jpg,LABEL`.
    fn write_synthetic(&self, spec: &SynthSpec, into: &Path) -> Result<()> {
        let train_count = spec.count * 4 / 5;
        let mut rows = [String::new(), String::new()];
        for part in ["train", "test/clean"] {
            let dir = into.join(part);
            std::fs::create_dir_all(&dir).map_err(|e| crate::Error::io(&dir, e))?;
        }
        write::each_frame(spec, spec.size.unwrap_or(synthetic::SULLYCHEN_SIZE), &[0.0], &mut |k, jpegs, label| {
            let (part, folder) = if k < train_count { (0, "train") } else { (1, "test/clean") };
            rows[part] += &format!("{k}.jpg,{label:.6}\n");
            crate::fsutil::write_atomic(&into.join(folder).join(format!("{k}.jpg")), &jpegs[0])
        })?;
        crate::fsutil::write_atomic(&into.join(TEST), rows[1].as_bytes())?;
        crate::fsutil::write_atomic(&into.join(TRAIN), rows[0].as_bytes())
    }
}

/// The entries of one index's text (its images in `dir`), each in split `role`, and each bad
/// line.
pub fn parse(text: &str, file: &Path, dir: &Path, role: Role) -> Listing {
    let mut listing = Listing::default();
    for (i, line) in text.lines().enumerate() {
        let line = line.trim();
        let parsed = if line.is_empty() {
            Ok(None)
        } else {
            line.rsplit_once(',').ok_or_else(|| "expected `NAME.ext,...,LABEL`".to_string()).and_then(
                |(rest, label)| {
                    let name = rest.split(',').next().unwrap_or("").trim().trim_matches('"');
                    if name.is_empty() {
                        return Err("no image name".into());
                    }
                    Ok(Some(Entry {
                        file: file.to_path_buf(),
                        line: i + 1,
                        image: dir.join(Path::new(name).with_extension("jpg")),
                        label: index::number("label", label)?,
                        role: Some(role),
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
