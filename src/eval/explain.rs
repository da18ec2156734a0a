//! VisualBackProp saliency (Bojarski et al. 2016, the method Nvidia used to show what PilotNet
//! attends to) of a run's model, on either backend: after the forward pass, each tapped layer's
//! feature maps are averaged over channels; the deepest average is spread up to the size of the
//! one below it (a transposed convolution of all-1 weights through that layer's window) and
//! multiplied with it, and so on down to the frame, where the map is scaled to [0, 1]. The
//! taps are the backbone's (`nn::saliency`); the figures put each map over its frame.

use std::path::{Path, PathBuf};

use super::regression_net;
use crate::device::DeviceChoice;
use crate::error::{Error, Result};
use crate::frame::{self, HEIGHT, WIDTH};
use crate::gallery::{self, Image};
use crate::graph::Mode;
use crate::ops::saliency::vbp::{ChannelMean, Normalize, Spread};
use crate::ops::{DType, Op, View};
use crate::perturb::choice::Choice;
use crate::plot::{BLACK, CHAR_HEIGHT, CHAR_WIDTH, Canvas, Rgb, WHITE};
use crate::run::RunDir;

/// The program of the forward pass and VisualBackProp.
const EXPLAIN: &str = "explain";
/// Frames one pass takes (more are explained in several passes).
const MAX_BATCH: usize = 8;

/// A run's saliency maps and predictions for some frames.
#[derive(Clone, Debug)]
pub struct Saliency {
    /// Per frame, HEIGHT x WIDTH values in [0, 1], row by row.
    pub maps: Vec<Vec<f32>>,
    /// Per frame, the model's prediction (wheel degrees).
    pub angles: Vec<f32>,
}

/// VisualBackProp of `run`'s best model on `frames` (each a 200 x 66 HWC RGB frame).
pub fn saliency(run: &Path, frames: &[Vec<u8>], device: DeviceChoice) -> Result<Saliency> {
    if frames.is_empty() {
        return Err(Error::invalid("no frames to explain"));
    }
    let batch = frames.len().min(MAX_BATCH);
    let net = regression_net(run, batch)?;
    let taps = RunDir::new(run).settings()?.backbone().saliency_taps(&net.graph)?;
    let sizes: Vec<[usize; 3]> = taps
        .iter()
        .map(|t| {
            net.graph
                .shape(t.tensor)
                .try_into()
                .map_err(|_| Error::invalid("VisualBackProp taps a map that is not [C, H, W]"))
        })
        .collect::<Result<_>>()?;
    let mut session = super::load_net(run, net, device)?;

    let mut means = Vec::new();
    for (i, &[_, h, w]) in sizes.iter().enumerate() {
        means.push(View::whole(session.scratch(&format!("vbp mean {i}"), batch * h * w, DType::F32)?));
    }
    let mut ops: Vec<Op> = session.forward_ops(Mode::Eval);
    for ((tap, &[channels, h, w]), &out) in taps.iter().zip(&sizes).zip(&means) {
        let x = session.built.value(tap.tensor);
        ops.push(ChannelMean { x, out, batch, channels, plane: h * w }.op());
    }
    // From the deepest map down: spread, multiply with the map below; last, onto the frame.
    let mut deep = *means.last().expect("every backbone has taps");
    for i in (0..taps.len()).rev() {
        let [_, dh, dw] = sizes[i];
        let (shallow, out_size) = match i {
            0 => (None, [HEIGHT, WIDTH]),
            _ => (Some(means[i - 1]), [sizes[i - 1][1], sizes[i - 1][2]]),
        };
        let out =
            View::whole(session.scratch(&format!("vbp product {i}"), batch * out_size[0] * out_size[1], DType::F32)?);
        ops.push(Spread { deep, deep_size: [dh, dw], shallow, out, out_size, window: taps[i].window, batch }.op());
        deep = out;
    }
    ops.push(Normalize { map: deep, batch, plane: HEIGHT * WIDTH }.op());
    session.compile(EXPLAIN, &ops)?;

    let mut result = Saliency { maps: Vec::new(), angles: Vec::new() };
    for chunk in frames.chunks(batch) {
        // A short last chunk is padded with its first frame; the padding is not reported.
        let mut pixels: Vec<u8> = chunk.concat();
        pixels.extend(std::iter::repeat_n(&chunk[0], batch - chunk.len()).flatten());
        session.set_images(&frame::to_network(&pixels), None)?;
        session.run(EXPLAIN)?;
        let maps = session.backend.read_f32(deep.buf)?;
        result.maps.extend(maps.chunks(HEIGHT * WIDTH).take(chunk.len()).map(<[f32]>::to_vec));
        let angles = session.read(session.net.angle)?;
        result.angles.extend(angles[..chunk.len()].iter().map(|a| a * crate::data::STEERING_RATIO));
    }
    Ok(result)
}

/// What `explain` shows: images, each clean and (with a perturbation) perturbed, through the
/// eyes of one or more runs.
#[derive(Clone, Debug, Default)]
pub struct ExplainRequest {
    pub runs: Vec<PathBuf>,
    pub images: Vec<PathBuf>,
    pub perturbation: Option<Choice>,
    /// Key of the perturbation's noise or draws.
    pub seed: u32,
    /// ImageNet-C's frost textures instead of the project's own.
    pub frost_textures: Option<PathBuf>,
}

impl ExplainRequest {
    /// Where each image's figure goes in `dir` (`NAME.png` for `NAME.jpg`), checked before any
    /// work: two images of one name, or a figure already there without `replace`, are refused.
    pub fn outputs(&self, dir: &Path, replace: bool) -> Result<Vec<PathBuf>> {
        if self.runs.is_empty() || self.images.is_empty() {
            return Err(Error::invalid("explain needs a --run and at least one image"));
        }
        let mut outputs: Vec<PathBuf> = Vec::new();
        for image in &self.images {
            let stem = image.file_stem().ok_or_else(|| Error::bad_file(image, "not an image file"))?;
            let out = dir.join(stem).with_extension("png");
            if outputs.contains(&out) {
                return Err(Error::invalid(format!(
                    "two images would both be explained in {}; rename one",
                    out.display()
                )));
            }
            crate::fsutil::check_replaceable(&out, replace)?;
            crate::fsutil::check_not_an_input(&out, &self.images.iter().map(PathBuf::as_path).collect::<Vec<_>>())?;
            outputs.push(out);
        }
        Ok(outputs)
    }

    /// Make the figures and write them into `dir` (made if missing), refusing before any work
    /// what `outputs` refuses; returns the files written.
    pub fn write(&self, dir: &Path, replace: bool, device: DeviceChoice) -> Result<Vec<PathBuf>> {
        let outputs = self.outputs(dir, replace)?;
        crate::fsutil::check_writable_folder(dir)?;
        let figures = self.figures(device)?;
        std::fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
        for (figure, out) in figures.iter().zip(&outputs) {
            figure.save(out)?;
        }
        Ok(outputs)
    }

    /// The crop every run's frames were cut by (each run's model is fed them so); runs cut
    /// differently are refused, since their rows would show different frames.
    fn crop(&self) -> Result<Option<frame::Crop>> {
        let mut crops = Vec::new();
        for run in &self.runs {
            crops.push((run, RunDir::new(run).settings()?.load.crop));
        }
        if let Some((first, crop)) = crops.first().copied()
            && let Some((other, theirs)) = crops.iter().find(|(_, c)| *c != crop)
        {
            let text = |c: &Option<frame::Crop>| c.map_or("no crop".to_string(), |c| format!("--crop {c}"));
            let message = format!(
                "{} was trained with {} and {} with {}: explain runs whose frames are cut alike",
                first.display(),
                text(&crop),
                other.display(),
                text(theirs)
            );
            return Err(Error::setting("--run", message));
        }
        Ok(crops.first().and_then(|(_, c)| *c))
    }

    /// One figure per image: a row per run, the clean frame and its map, then (with a
    /// perturbation) the perturbed frame and its map.
    pub fn figures(&self, device: DeviceChoice) -> Result<Vec<Canvas>> {
        let crop = self.crop()?;
        let mut clean = Vec::new();
        for image in &self.images {
            clean.push(frame::load(image, crop)?);
        }
        let perturbed = match &self.perturbation {
            Some(choice) => {
                let mut backend = device.open()?;
                let mut frames = Vec::new();
                for pixels in &clean {
                    let image = Image { width: WIDTH, height: HEIGHT, pixels };
                    frames.push(gallery::perturbed(
                        &mut backend,
                        &image,
                        choice,
                        self.seed,
                        self.frost_textures.as_deref(),
                    )?);
                }
                frames
            }
            None => Vec::new(),
        };
        let frames: Vec<Vec<u8>> = clean.iter().chain(&perturbed).cloned().collect();
        let mut rows_per_run = Vec::new();
        for run in &self.runs {
            let settings = RunDir::new(run).settings()?;
            let label = format!(
                "{} ({})",
                settings.method,
                run.file_name().map_or(run.display().to_string(), |n| n.to_string_lossy().into())
            );
            rows_per_run.push((label, saliency(run, &frames, device)?));
        }
        let mut columns = vec!["clean".to_string()];
        columns.extend(self.perturbation.map(|c| c.label()));
        let n = self.images.len();
        Ok((0..n)
            .map(|i| {
                let rows: Vec<FigureRow> = rows_per_run
                    .iter()
                    .map(|(label, s)| FigureRow {
                        label: label.clone(),
                        cells: (0..columns.len())
                            .map(|c| (frames[c * n + i].clone(), s.maps[c * n + i].clone(), s.angles[c * n + i]))
                            .collect(),
                    })
                    .collect();
                let name = self.images[i].file_name().map_or(String::new(), |f| f.to_string_lossy().into());
                figure(&format!("What the network looks at: {name}"), &columns, &rows)
            })
            .collect())
    }
}

/// A map over its frame: the frame dimmed to grey, the map's heat (black, red, yellow, white)
/// added where it is high.
pub fn overlay(frame: &[u8], map: &[f32]) -> Vec<u8> {
    let mut out = Vec::with_capacity(frame.len());
    for (px, &m) in frame.chunks_exact(3).zip(map) {
        let grey = (px[0] as f32 * 0.299 + px[1] as f32 * 0.587 + px[2] as f32 * 0.114) * 0.45;
        let heat = heat(m);
        out.extend((0..3).map(|c| (grey * (1.0 - m) + heat[c] as f32 * m).round().clamp(0.0, 255.0) as u8));
    }
    out
}

/// The heat colour of a value in [0, 1].
fn heat(m: f32) -> Rgb {
    let m = m.clamp(0.0, 1.0);
    let ramp = |from: f32| ((m - from) * 3.0).clamp(0.0, 1.0);
    [(255.0 * ramp(0.0)) as u8, (255.0 * ramp(1.0 / 3.0)) as u8, (255.0 * ramp(2.0 / 3.0)) as u8]
}

/// One row of a figure: whose maps (a run's method and folder), and per column a frame, its
/// map and the prediction.
pub struct FigureRow {
    pub label: String,
    pub cells: Vec<(Vec<u8>, Vec<f32>, f32)>,
}

/// Rows of frames with their maps beside them, twice the frame's size, the column titles
/// (`clean`, the perturbation) above and each prediction below.
pub fn figure(title: &str, columns: &[String], rows: &[FigureRow]) -> Canvas {
    let (w, h, gap) = (2 * WIDTH, 2 * HEIGHT, 8);
    let label_w = rows.iter().map(|r| r.label.len()).max().unwrap_or(0) * CHAR_WIDTH + 2 * gap;
    let line = CHAR_HEIGHT + 6;
    let top = 2 * CHAR_HEIGHT + 12 + line;
    let cols = columns.len() * 2;
    let row_h = h + line + gap;
    let mut canvas = Canvas::new(label_w + cols * (w + gap) + gap, top + rows.len() * row_h + gap, WHITE);
    canvas.text(gap, 6, title, BLACK, 2);
    for (c, name) in columns.iter().enumerate() {
        let x = label_w + 2 * c * (w + gap);
        canvas.text(x, top - line, name, BLACK, 1);
        canvas.text(x + w + gap, top - line, "VisualBackProp", BLACK, 1);
    }
    for (r, row) in rows.iter().enumerate() {
        let y = top + r * row_h;
        canvas.text(gap, y + h / 2 - CHAR_HEIGHT / 2, &row.label, BLACK, 1);
        for (c, (frame_px, map, angle)) in row.cells.iter().enumerate() {
            let x = label_w + 2 * c * (w + gap);
            canvas.blit(x, y, w, h, &doubled(frame_px));
            canvas.blit(x + w + gap, y, w, h, &doubled(&overlay(frame_px, map)));
            canvas.text(x, y + h + 3, &format!("predicts {angle:.2} deg"), BLACK, 1);
        }
    }
    canvas
}

/// A 200 x 66 frame at twice its size (each pixel 2 x 2).
fn doubled(frame: &[u8]) -> Vec<u8> {
    let mut out = Vec::with_capacity(frame.len() * 4);
    for row in frame.chunks_exact(3 * WIDTH) {
        let wide: Vec<u8> = row.chunks_exact(3).flat_map(|px| [px, px].concat()).collect();
        out.extend_from_slice(&wide);
        out.extend_from_slice(&wide);
    }
    out
}
