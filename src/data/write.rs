//! Synthetic frames written as a recording in one of the [`Format`]s (`autojoin data synth`):
//! what the formats' writers share. The frames are the built-in scenes, rendered, encoded as
//! JPEG and written chunk by chunk (peak memory does not grow with the count), the index last,
//! so that an interrupted write is never mistaken for a whole recording.

use std::path::PathBuf;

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

/// Write the frames of `spec` as a recording in `format`. A folder that holds data already is
/// refused.
pub fn write_synthetic(format: &dyn Format, spec: &SynthSpec) -> Result<()> {
    if spec.count == 0 || spec.count > MAX_SYNTH_FRAMES {
        return Err(Error::invalid(format!("--count {}: write between 1 and {MAX_SYNTH_FRAMES} frames", spec.count)));
    }
    if let Some(found) = super::FORMATS.iter().find(|f| f.detects(&spec.dir)) {
        return Err(Error::invalid(format!(
            "{} holds a data set already (a {}); write to a new folder",
            spec.dir.display(),
            found.name()
        )));
    }
    let existed = spec.dir.exists();
    let before = entries(&spec.dir);
    std::fs::create_dir_all(&spec.dir).map_err(|e| Error::io(&spec.dir, e))?;
    let written = format.write_synthetic(spec);
    if written.is_err() {
        // A failed write (a full disk) takes away what it wrote: a folder of frames without an
        // index is no recording, only clutter. What the folder held before stays.
        if existed {
            for made in entries(&spec.dir).difference(&before) {
                let _ = std::fs::remove_dir_all(made).or_else(|_| std::fs::remove_file(made));
            }
        } else {
            let _ = std::fs::remove_dir_all(&spec.dir);
        }
    }
    written
}

/// The paths of the entries at the top of `dir` (none where it does not exist).
fn entries(dir: &std::path::Path) -> std::collections::BTreeSet<PathBuf> {
    std::fs::read_dir(dir).map(|d| d.flatten().map(|e| e.path()).collect()).unwrap_or_default()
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
