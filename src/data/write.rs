//! Synthetic frames written as a recording in one of the [`Format`]s (`autojoin data synth`):
//! what the formats' writers share. The frames are the built-in scenes, rendered, encoded as
//! JPEG and written chunk by chunk (peak memory does not grow with the count) into a staging
//! folder, the index last, and the folder renamed into place when whole.

use std::path::{Path, PathBuf};

use super::Format;
use super::synthetic;
use crate::error::{Error, Result};

/// The most frames `data synth` writes in one folder.
pub const MAX_SYNTH_FRAMES: usize = 10_000_000;
/// Frames rendered, encoded and written per chunk.
const SYNTH_CHUNK: usize = 256;
const JPEG_QUALITY: u8 = 92;

/// What to write: `count` frames of the scenes made from `seed`, at `size` (width, height; the
/// format's own camera size when `None`), into the folder `dir`.
#[derive(Clone, Debug)]
pub struct SynthSpec {
    pub dir: PathBuf,
    pub count: usize,
    pub seed: u64,
    pub size: Option<(usize, usize)>,
}

/// Write the frames of `spec` as a recording in `format`. Only a new or empty folder is taken
/// (a user's `0.jpg` is never overwritten). Everything is written into a staging folder beside
/// `spec.dir` and renamed into place whole, so a write that fails or is killed never leaves part
/// of a recording where it was asked for; a killed one's staging folder is removed by the next
/// `data synth` of that folder.
pub fn write_synthetic(format: &dyn Format, spec: &SynthSpec) -> Result<()> {
    if spec.count == 0 || spec.count > MAX_SYNTH_FRAMES {
        return Err(Error::setting(
            "--count",
            format!("--count {}: write between 1 and {MAX_SYNTH_FRAMES} frames", spec.count),
        ));
    }
    if let Some(found) = super::FORMATS.iter().find(|f| f.detects(&spec.dir)) {
        return Err(Error::setting(
            "--out",
            format!("{} holds a data set already (a {}); write to a new folder", spec.dir.display(), found.name()),
        ));
    }
    check_new_or_empty(&spec.dir)?;
    let staging = Staging::beside(&spec.dir)?;
    format
        .write_synthetic(spec, &staging.path)
        .map_err(|e| Error::invalid(format!("writing {}: {e}; nothing of it is kept", spec.dir.display())))?;
    staging.rename_to(&spec.dir)
}

/// Refuse a folder that holds anything, or a path that is no folder, or the working folder
/// (renaming over it would leave the shell in a removed folder).
fn check_new_or_empty(dir: &Path) -> Result<()> {
    if !dir.exists() {
        return Ok(());
    }
    if !dir.is_dir() {
        return Err(Error::setting("--out", format!("--out {}: exists and is not a folder", dir.display())));
    }
    let mut names: Vec<String> = std::fs::read_dir(dir)
        .map_err(|e| Error::io(dir, e))?
        .flatten()
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .collect();
    if !names.is_empty() {
        names.sort();
        let shown = names.iter().take(3).map(String::as_str).collect::<Vec<_>>().join(", ");
        let more = if names.len() > 3 { format!(" and {} more", names.len() - 3) } else { String::new() };
        return Err(Error::setting(
            "--out",
            format!(
                "--out {}: holds {shown}{more}; data synth writes a recording into a new or empty folder",
                dir.display()
            ),
        ));
    }
    if std::env::current_dir().ok().and_then(|c| c.canonicalize().ok()) == dir.canonicalize().ok() {
        return Err(Error::setting(
            "--out",
            format!("--out {}: is the working folder; name a folder inside it", dir.display()),
        ));
    }
    Ok(())
}

/// The folder a recording is written into before it is renamed into place: `.NAME.PID.partial`
/// beside it (the same file system, so the rename is atomic). Removed when dropped unless renamed,
/// with any parent folders made for it.
struct Staging {
    path: PathBuf,
    /// The outermost parent folder made for it, to take away again on failure.
    made: Option<PathBuf>,
    renamed: bool,
}

const PARTIAL: &str = ".partial";

impl Staging {
    fn beside(dir: &Path) -> Result<Staging> {
        let name = dir
            .file_name()
            .ok_or_else(|| Error::setting("--out", format!("--out {}: name the folder to write", dir.display())))?;
        let parent = crate::fsutil::folder_of(dir);
        let mut made = None;
        let mut ancestor = parent;
        while !ancestor.exists() {
            made = Some(ancestor.to_path_buf());
            ancestor = crate::fsutil::folder_of(ancestor);
        }
        let prefix = format!(".{}.", name.to_string_lossy());
        let path = parent.join(format!("{prefix}{}{PARTIAL}", std::process::id()));
        let staging = Staging { path, made, renamed: false };
        std::fs::create_dir_all(parent).map_err(|e| Error::io(parent, e))?;
        remove_killed_stagings(parent, &prefix)?;
        std::fs::create_dir(&staging.path).map_err(|e| Error::io(&staging.path, e))?;
        crate::fsutil::point("made the staging folder");
        Ok(staging)
    }

    /// Rename the finished recording to `dir` (an empty folder there is replaced, keeping its
    /// permissions).
    fn rename_to(mut self, dir: &Path) -> Result<()> {
        let empty = std::fs::metadata(dir).ok();
        if let Some(meta) = &empty {
            std::fs::set_permissions(&self.path, meta.permissions()).map_err(|e| Error::io(&self.path, e))?;
        }
        let mut renamed = std::fs::rename(&self.path, dir);
        if renamed.is_err() && empty.is_some() {
            // Where a rename does not replace an empty folder (not on Linux), make way for it; a
            // folder another process filled meanwhile is not empty and stays.
            std::fs::remove_dir(dir).map_err(|e| Error::io(dir, e))?;
            renamed = std::fs::rename(&self.path, dir);
        }
        renamed.map_err(|e| Error::io(dir, e))?;
        self.renamed = true;
        crate::fsutil::point("renamed the recording");
        Ok(())
    }
}

impl Drop for Staging {
    fn drop(&mut self) {
        if !self.renamed {
            let _ = std::fs::remove_dir_all(self.made.as_ref().unwrap_or(&self.path));
        }
    }
}

/// Remove the staging folders `PREFIX.PID.partial` in `parent` whose process no longer runs.
fn remove_killed_stagings(parent: &Path, prefix: &str) -> Result<()> {
    for entry in std::fs::read_dir(parent).map_err(|e| Error::io(parent, e))?.flatten() {
        let name = entry.file_name().to_string_lossy().into_owned();
        let pid = name.strip_prefix(prefix).and_then(|rest| rest.strip_suffix(PARTIAL)).and_then(|p| p.parse().ok());
        if pid.is_some_and(|pid| !crate::fsutil::process_alive(pid)) {
            std::fs::remove_dir_all(entry.path()).map_err(|e| Error::io(entry.path(), e))?;
        }
    }
    Ok(())
}

/// Render the frames of `spec` at `size`, each from cameras `lateral` metres right of the car's
/// centre, and hand each frame's index, JPEGs (one per camera) and label (the label unit) to
/// `each`, in order, with a progress bar on a terminal.
pub(super) fn each_frame(
    spec: &SynthSpec,
    size: (usize, usize),
    lateral: &[f32],
    each: &mut dyn FnMut(usize, Vec<Vec<u8>>, f32) -> Result<()>,
) -> Result<()> {
    let bar = indicatif::ProgressBar::new(spec.count as u64);
    bar.set_style(
        indicatif::ProgressStyle::with_template("writing {pos}/{len} frames {bar:40} eta {eta}")
            .expect("valid template"),
    );
    if spec.count < 500 {
        bar.set_draw_target(indicatif::ProgressDrawTarget::hidden());
    }
    let (width, height) = size;
    for first in (0..spec.count).step_by(SYNTH_CHUNK) {
        let n = SYNTH_CHUNK.min(spec.count - first);
        let views: Vec<(Vec<u8>, Vec<f32>)> =
            lateral.iter().map(|&l| synthetic::render_range_from(spec.seed, first, n, size, l)).collect();
        for k in 0..n {
            let frame = |pixels: &[u8]| jpeg(&pixels[k * width * height * 3..(k + 1) * width * height * 3], size);
            let jpegs = views.iter().map(|(pixels, _)| frame(pixels)).collect::<Result<Vec<_>>>()?;
            each(first + k, jpegs, views[0].1[k])?;
        }
        bar.inc(n as u64);
    }
    bar.finish_and_clear();
    Ok(())
}

/// An HWC RGB frame as JPEG.
fn jpeg(frame: &[u8], (width, height): (usize, usize)) -> Result<Vec<u8>> {
    let mut data = Vec::new();
    let encoder = image::codecs::jpeg::JpegEncoder::new_with_quality(&mut data, JPEG_QUALITY);
    image::ImageEncoder::write_image(encoder, frame, width as u32, height as u32, image::ExtendedColorType::Rgb8)
        .map_err(|e| Error::invalid(format!("encoding a synthetic frame: {e}")))?;
    Ok(data)
}
