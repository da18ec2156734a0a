//! DonkeyCar tubs. Version 2 (DonkeyCar 4 and later): `manifest.json`, five JSON lines (inputs,
//! types, metadata, manifest metadata, and the catalogs: `paths`, `deleted_indexes`), then each
//! catalog `catalog_N.catalog` of one JSON record per line with `cam/image_array` (a file in
//! `images/`) and `user/angle`; records whose `_index` is deleted are not frames. Version 1:
//! one `record_N.json` per frame beside its image, in the order of N. The angle is the servo's
//! share of its full throw, in [-1, 1]; `--angle-scale` says the wheel degrees 1.0 stands for
//! (default: the Udacity simulator's, 25 degrees of road wheel times 15.06; a car's own depends
//! on its steering linkage and calibration, so set it to yours).

use std::path::{Path, PathBuf};

use super::index::{self, Entry, Listing};
use super::{Format, LoadOptions, STEERING_RATIO, SynthSpec, synthetic, udacity, write};
use crate::error::{Error, Result};

pub const MANIFEST: &str = "manifest.json";
pub const IMAGES: &str = "images";
pub const IMAGE_KEY: &str = "cam/image_array";
pub const ANGLE_KEY: &str = "user/angle";
/// The record's throttle, in [-1, 1].
pub const THROTTLE_KEY: &str = "user/throttle";
/// A DonkeyCar camera's frames.
pub const FRAME_SIZE: (usize, usize) = (160, 120);
/// Records per catalog file, as DonkeyCar writes them.
const CATALOG_RECORDS: usize = 1000;

pub struct Donkey;

impl Format for Donkey {
    fn name(&self) -> &'static str {
        "DonkeyCar tub"
    }

    fn detects(&self, path: &Path) -> bool {
        path.join(MANIFEST).is_file() || !v1_records(path).is_empty()
    }

    fn check(&self, path: &Path) -> Result<()> {
        if path.join(MANIFEST).is_file() { index::readable(&path.join(MANIFEST)) } else { Ok(()) }
    }

    fn unit(&self, options: &LoadOptions) -> String {
        format!(
            "{ANGLE_KEY} in [-1, 1] x {} wheel degrees (--angle-scale), divided by {STEERING_RATIO}",
            options.angle_scale.unwrap_or(self.default_angle_scale().unwrap_or(0.0))
        )
    }

    fn default_angle_scale(&self) -> Option<f32> {
        udacity::Udacity.default_angle_scale()
    }

    fn list(&self, path: &Path, options: &LoadOptions) -> Result<Listing> {
        let scale = options.angle_scale.or(self.default_angle_scale()).unwrap_or(1.0) / STEERING_RATIO;
        if path.join(MANIFEST).is_file() {
            return list_v2(path, scale);
        }
        let mut listing = Listing::default();
        for file in v1_records(path) {
            let parsed = index::read_text(&file)
                .map_err(|e| e.to_string())
                .and_then(|text| json(&text))
                .and_then(|r| record(&r, &file, 1, path, scale));
            listing.push(&file, 1, parsed.map(Some));
        }
        Ok(listing)
    }

    fn key(&self) -> &'static str {
        "donkey"
    }

    /// A v2 tub as DonkeyCar writes one: `images/N_cam_image_array_.jpg` at 160 x 120 unless
    /// told, catalogs of 1000 records, `manifest.json` last (the angle: the label over the
    /// default scale's 25 degrees, within [-1, 1]).
    fn write_synthetic(&self, spec: &SynthSpec, into: &Path) -> Result<()> {
        let images = into.join(IMAGES);
        std::fs::create_dir_all(&images).map_err(|e| Error::io(&images, e))?;
        let mut catalogs: Vec<String> = Vec::new();
        write::each_frame(spec, spec.size.unwrap_or(FRAME_SIZE), &[0.0], &mut |k, jpegs, label| {
            let name = format!("{k}_cam_image_array_.jpg");
            crate::fsutil::write_atomic(&images.join(&name), &jpegs[0])?;
            let angle = (label / udacity::MAX_STEER_DEGREES).clamp(-1.0, 1.0);
            let record = serde_json::json!({"_index": k, "_session_id": "synthetic", "_timestamp_ms": k * 50,
                IMAGE_KEY: name, ANGLE_KEY: angle, "user/mode": "user", THROTTLE_KEY: synthetic::throttle(label)});
            if k % CATALOG_RECORDS == 0 {
                catalogs.push(String::new());
            }
            *catalogs.last_mut().expect("a catalog was started") += &format!("{record}\n");
            Ok(())
        })?;
        let mut paths = Vec::new();
        for (c, text) in catalogs.iter().enumerate() {
            let name = format!("catalog_{c}.catalog");
            crate::fsutil::write_atomic(&into.join(&name), text.as_bytes())?;
            paths.push(name);
        }
        let lines = [
            serde_json::json!([IMAGE_KEY, ANGLE_KEY, THROTTLE_KEY, "user/mode"]),
            serde_json::json!(["image_array", "float", "float", "str"]),
            serde_json::json!({}),
            serde_json::json!({"created_at": 0.0, "sessions": {"all_full_ids": ["synthetic"], "last_id": 0}}),
            serde_json::json!({"paths": paths, "current_index": spec.count, "max_len": CATALOG_RECORDS,
                "deleted_indexes": []}),
        ];
        let manifest: String = lines.iter().map(|l| format!("{l}\n")).collect();
        crate::fsutil::write_atomic(&into.join(MANIFEST), manifest.as_bytes())
    }
}

/// A v1 tub's `record_N.json` files, in the order of N.
fn v1_records(dir: &Path) -> Vec<PathBuf> {
    let Ok(entries) = std::fs::read_dir(dir) else { return Vec::new() };
    let mut records: Vec<(u64, PathBuf)> = entries
        .flatten()
        .filter_map(|e| {
            let name = e.file_name().to_string_lossy().into_owned();
            let n = name.strip_prefix("record_")?.strip_suffix(".json")?.parse().ok()?;
            Some((n, e.path()))
        })
        .collect();
    records.sort();
    records.into_iter().map(|(_, p)| p).collect()
}

/// The catalogs a v2 manifest lists and the record indexes it marks deleted.
fn manifest(path: &Path) -> Result<(Vec<String>, Vec<u64>)> {
    let text = index::read_text(path)?;
    let bad = |what: String| Error::data(path, None, format!("{}: {what}", path.display()));
    // DonkeyCar writes five JSON lines; a line more or less, or one that is not JSON, is a
    // manifest of something else or a torn write.
    let lines: Vec<serde_json::Value> = text
        .lines()
        .enumerate()
        .filter(|(_, l)| !l.trim().is_empty())
        .map(|(i, l)| serde_json::from_str(l).map_err(|e| bad(format!("line {} is not JSON: {e}", i + 1))))
        .collect::<Result<_>>()?;
    if lines.len() != 5 {
        return Err(bad(format!("{} JSON lines; a v2 manifest has five, the last listing the catalogs", lines.len())));
    }
    let catalogs = &lines[4];
    let paths = catalogs["paths"]
        .as_array()
        .and_then(|a| a.iter().map(|p| p.as_str().map(String::from)).collect::<Option<Vec<_>>>())
        .ok_or_else(|| bad("line 5 has no list of catalog `paths`".into()))?;
    let deleted = match &catalogs["deleted_indexes"] {
        serde_json::Value::Null => Vec::new(),
        list => list
            .as_array()
            .and_then(|a| a.iter().map(serde_json::Value::as_u64).collect::<Option<Vec<_>>>())
            .ok_or_else(|| bad("line 5's `deleted_indexes` is not a list of record indexes".into()))?,
    };
    Ok((paths, deleted))
}

fn list_v2(dir: &Path, scale: f32) -> Result<Listing> {
    let (catalogs, deleted) = manifest(&dir.join(MANIFEST))?;
    let mut listing = Listing::default();
    let images = dir.join(IMAGES);
    for catalog in catalogs {
        let file = dir.join(&catalog);
        for (i, line) in index::read_text(&file)?.lines().enumerate() {
            if line.trim().is_empty() {
                continue;
            }
            let parsed = json(line).and_then(|r| match r["_index"].as_u64() {
                Some(k) if deleted.contains(&k) => Ok(None),
                _ => record(&r, &file, i + 1, &images, scale).map(Some),
            });
            listing.push(&file, i + 1, parsed);
        }
    }
    Ok(listing)
}

fn json(text: &str) -> std::result::Result<serde_json::Value, String> {
    serde_json::from_str(text).map_err(|e| format!("not a JSON record: {e}"))
}

/// The frame of one record (`line` of `file`), its image in `images`.
fn record(
    r: &serde_json::Value,
    file: &Path,
    line: usize,
    images: &Path,
    scale: f32,
) -> std::result::Result<Entry, String> {
    let image = r[IMAGE_KEY].as_str().ok_or(format!("no `{IMAGE_KEY}` file name"))?;
    let angle = r[ANGLE_KEY].as_f64().ok_or(format!("no `{ANGLE_KEY}` number"))? as f32;
    if !angle.is_finite() || angle.abs() > 1.0 {
        return Err(format!("{ANGLE_KEY} {angle} is outside [-1, 1]"));
    }
    // The throttle where the tub records one (every DonkeyCar does; a tub without is a frame
    // without).
    let throttle = match &r[THROTTLE_KEY] {
        serde_json::Value::Null => None,
        v => match v.as_f64().map(|t| t as f32) {
            Some(t) if t.is_finite() && t.abs() <= 1.0 => Some(t),
            _ => return Err(format!("{THROTTLE_KEY} {v} is not a number in [-1, 1]")),
        },
    };
    Ok(Entry {
        file: file.to_path_buf(),
        line,
        image: images.join(image),
        label: angle * scale,
        role: None,
        view: None,
        throttle,
        speed: None,
    })
}
