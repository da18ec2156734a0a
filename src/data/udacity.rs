//! The Udacity self-driving simulator's recordings: `driving_log.csv`, one row per frame,
//! `center,left,right,steering,throttle,brake,speed`, and the three cameras' JPEGs in `IMG/`.
//! The simulator writes no header (some versions and Udacity's sample data do; it is recognised
//! only as exactly those seven names), and the paths of the machine that recorded: a path that
//! does not exist here is looked up as `IMG/<its file name>` beside the log. Steering is the
//! front wheels' angle over the car's maximum (`m_SteerAngle / m_MaximumSteerAngle` in the
//! simulator's `CarController`), in [-1, 1]; `--angle-scale` says the wheel degrees 1.0 stands
//! for (default 25 degrees of road wheel, the simulator car's maximum steer angle, times the
//! steering ratio 15.06). `--cameras all` adds the left and right images, their steering moved by
//! `--side-offset` towards the centre (Nvidia's PilotNet practice for side cameras).

use std::path::{Path, PathBuf};

use super::index::{self, Entry, Listing};
use super::{CameraView, Cameras, Format, LoadOptions, STEERING_RATIO, SynthSpec, synthetic, write};
use crate::error::Result;

pub const LOG: &str = "driving_log.csv";
pub const IMAGES: &str = "IMG";
/// The header some recordings carry.
pub const COLUMNS: [&str; 7] = ["center", "left", "right", "steering", "throttle", "brake", "speed"];
/// Road-wheel degrees of the simulator car at steering 1.0.
pub const MAX_STEER_DEGREES: f32 = 25.0;
/// The simulator's camera frames.
pub const FRAME_SIZE: (usize, usize) = (320, 160);
/// Where `data synth` puts the side cameras: metres left and right of the centre one.
const SIDE_CAMERA_METRES: f32 = 0.6;

pub struct Udacity;

impl Format for Udacity {
    fn name(&self) -> &'static str {
        "Udacity simulator log"
    }

    fn detects(&self, path: &Path) -> bool {
        path.join(LOG).is_file() || (path.is_file() && path.file_name().is_some_and(|n| n == LOG))
    }

    fn check(&self, path: &Path) -> Result<()> {
        index::readable(&log_of(path))
    }

    fn unit(&self, options: &LoadOptions) -> String {
        format!(
            "steering in [-1, 1] x {} wheel degrees (--angle-scale), divided by {STEERING_RATIO}",
            options.angle_scale.unwrap_or(self.default_angle_scale().unwrap_or(0.0))
        )
    }

    fn default_angle_scale(&self) -> Option<f32> {
        Some(MAX_STEER_DEGREES * STEERING_RATIO)
    }

    fn takes_cameras(&self) -> bool {
        true
    }

    fn list(&self, path: &Path, options: &LoadOptions) -> Result<Listing> {
        let file = log_of(path);
        let dir = file.parent().unwrap_or(Path::new(".")).to_path_buf();
        Ok(parse(&index::read_text(&file)?, &file, &dir, options, &|p| p.is_file()))
    }

    fn key(&self) -> &'static str {
        "udacity"
    }

    /// As the simulator records: `IMG/center_*.jpg`, `left_*`, `right_*` (the side cameras
    /// rendered 0.6 m left and right of the centre one) at 320 x 160 unless told, and
    /// `driving_log.csv` without a header, with the images' absolute paths and the steering
    /// (the label over 25 degrees, within [-1, 1]).
    fn write_synthetic(&self, spec: &SynthSpec, into: &Path) -> Result<()> {
        let images = into.join(IMAGES);
        std::fs::create_dir_all(&images).map_err(|e| crate::Error::io(&images, e))?;
        // The paths the images will have once the staging folder is renamed to `spec.dir`.
        let recorded = spec.dir.join(IMAGES);
        let absolute = std::path::absolute(&recorded).map_err(|e| crate::Error::io(&recorded, e))?;
        let mut log = String::new();
        let laterals = [0.0, -SIDE_CAMERA_METRES, SIDE_CAMERA_METRES];
        write::each_frame(spec, spec.size.unwrap_or(FRAME_SIZE), &laterals, &mut |k, jpegs, label| {
            // The simulator's timestamps, one frame every 1/15 s from a fixed start.
            let ms = k as u64 * 1000 / 15;
            let stamp = format!("2016_12_01_13_{:02}_{:02}_{:03}", ms / 60_000 % 60, ms / 1000 % 60, ms % 1000);
            let mut paths = Vec::new();
            for (camera, jpeg) in ["center", "left", "right"].iter().zip(&jpegs) {
                let name = format!("{camera}_{stamp}.jpg");
                crate::fsutil::write_atomic(&images.join(&name), jpeg)?;
                paths.push(absolute.join(name).display().to_string());
            }
            let steering = (label / MAX_STEER_DEGREES).clamp(-1.0, 1.0);
            // The throttle a driver would give (the speed follows it), no brake.
            let throttle = synthetic::throttle(label);
            log += &format!("{},{steering},{throttle},0,{:.2}\n", paths.join(","), 50.0 * throttle);
            Ok(())
        })?;
        crate::fsutil::write_atomic(&into.join(LOG), log.as_bytes())
    }
}

/// The log itself, whether `path` names it or its folder.
fn log_of(path: &Path) -> PathBuf {
    if path.is_dir() { path.join(LOG) } else { path.to_path_buf() }
}

/// Where a recorded image path is here: as recorded if it exists (relative to the log's folder
/// `dir`), else `IMG/<file name>` beside the log, else nowhere (both named).
fn locate(recorded: &str, dir: &Path, exists: &dyn Fn(&Path) -> bool) -> std::result::Result<PathBuf, String> {
    let as_recorded = dir.join(recorded);
    if exists(&as_recorded) {
        return Ok(as_recorded);
    }
    let name = recorded.rsplit(['/', '\\']).next().unwrap_or(recorded);
    let beside = dir.join(IMAGES).join(name);
    if exists(&beside) {
        return Ok(beside);
    }
    Err(format!("image {recorded} not found, nor {}", beside.display()))
}

/// The entries of a log's text (recorded paths looked up from the log's folder `dir` with
/// `exists`) and each bad line.
pub fn parse(text: &str, file: &Path, dir: &Path, options: &LoadOptions, exists: &dyn Fn(&Path) -> bool) -> Listing {
    let scale = options.angle_scale.unwrap_or(MAX_STEER_DEGREES * STEERING_RATIO) / STEERING_RATIO;
    let all = options.cameras == Cameras::All;
    let mut listing = Listing::default();
    for (i, line) in text.lines().enumerate() {
        let fields: Vec<&str> = line.split(',').map(str::trim).collect();
        if i == 0 && fields == COLUMNS {
            continue;
        }
        if line.trim().is_empty() {
            continue;
        }
        let parsed = (|| {
            if fields.len() != COLUMNS.len() {
                return Err(format!("{} fields, expected 7 ({})", fields.len(), COLUMNS.join(",")));
            }
            let steering = index::number("steering", fields[3])?;
            for (name, value) in COLUMNS[4..].iter().zip(&fields[4..]) {
                index::number(name, value)?;
            }
            if steering.abs() > 1.0 {
                return Err(format!("steering {steering} is outside [-1, 1], the simulator's range"));
            }
            let throttle = index::number("throttle", fields[4])?;
            if throttle.abs() > 1.0 {
                return Err(format!("throttle {throttle} is outside [-1, 1], the simulator's range"));
            }
            let speed = index::number("speed", fields[6])?;
            if speed < 0.0 {
                return Err(format!("speed {speed} is negative"));
            }
            let mut views = vec![(fields[0], steering, false)];
            if all {
                views.push((fields[1], steering + options.side_offset, true));
                views.push((fields[2], steering - options.side_offset, true));
            }
            views
                .into_iter()
                .map(|(recorded, steer, side)| {
                    if recorded.is_empty() {
                        return Err(format!(
                            "no image in the {} column",
                            if side { "left or right" } else { "center" }
                        ));
                    }
                    Ok(Entry {
                        file: file.to_path_buf(),
                        line: i + 1,
                        image: locate(recorded, dir, exists)?,
                        label: steer * scale,
                        role: None,
                        view: all.then_some(CameraView { row: i, side }),
                        throttle: Some(throttle),
                        speed: Some(speed),
                    })
                })
                .collect::<std::result::Result<Vec<Entry>, String>>()
        })();
        match parsed {
            Ok(entries) => listing.entries.extend(entries),
            Err(what) => listing.push(file, i + 1, Err(what)),
        }
    }
    listing
}
