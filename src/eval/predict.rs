//! Steering angles of frames from a run's best model: a few images (`predict IMAGE...`), or a
//! whole folder, list or data source in batches on the GPU with the frames resident there,
//! timed; with a source's labels, each frame's error and the set's MA and MAE.

use std::path::{Path, PathBuf};
use std::time::Instant;

use super::load_model;
use crate::data::{self, Dataset, padded_batches};
use crate::device::DeviceChoice;
use crate::error::{Error, Result};
use crate::graph::Mode;
use crate::input::InputStage;
use crate::models::EVALUATE;

/// Steering angles (wheel degrees) of image files, preprocessed as in training (cut by the
/// run's crop).
pub fn predict(run: &Path, images: &[PathBuf], device: DeviceChoice) -> Result<Vec<f32>> {
    if images.is_empty() {
        return Err(Error::invalid("no images given"));
    }
    let options = crate::run::RunDir::new(run).settings()?.feeding(&data::LoadOptions::default())?;
    let (frames, _) = data::images::load_files(images, &options)?;
    Ok(predict_frames(run, &frames, images.len(), device)?.angles)
}

/// What [`predict_frames`] found, and how fast.
#[derive(Clone, Debug)]
pub struct Predictions {
    /// Wheel degrees, one per frame, in order.
    pub angles: Vec<f32>,
    /// The throttle, one per frame, where the model predicts one.
    pub throttle: Option<Vec<f32>>,
    pub batch: usize,
    pub adapter: String,
    /// Seconds from the first batch's start to the last prediction read back (the model's
    /// loading, the frames' upload and the pipelines' compilation before it).
    pub seconds: f64,
}

impl Predictions {
    pub fn images_per_second(&self) -> f64 {
        self.angles.len() as f64 / self.seconds.max(1e-9)
    }
}

/// The run's predictions for every frame of `frames`, `batch` at a time (the last batch padded).
pub fn predict_frames(run: &Path, frames: &Dataset, batch: usize, device: DeviceChoice) -> Result<Predictions> {
    if frames.is_empty() || batch == 0 {
        return Err(Error::invalid("no frames to predict, or a batch of 0"));
    }
    let batch = batch.min(frames.len());
    let mut session = load_model(run, batch, device)?;
    let adapter = session.backend.name();
    let input = InputStage::new(&mut session, frames, batch)?;
    let ops = [input.ops(&session, false), session.forward_ops(Mode::Eval)].concat();
    session.compile(EVALUATE, &ops)?;
    let all: Vec<usize> = (0..frames.len()).collect();
    let start = Instant::now();
    let mut angles = Vec::with_capacity(frames.len());
    let mut throttle = session.net.throttle.map(|_| Vec::with_capacity(frames.len()));
    for (indices, real) in padded_batches(&all, batch) {
        input.set_batch(&mut session, &indices)?;
        session.evaluate()?;
        angles.extend(session.read(session.net.angle)?[..real].iter().map(|a| a * data::STEERING_RATIO));
        if let (Some(t), Some(out)) = (session.net.throttle, throttle.as_mut()) {
            out.extend_from_slice(&session.read(t)?[..real]);
        }
    }
    Ok(Predictions { angles, throttle, batch, adapter, seconds: start.elapsed().as_secs_f64() })
}

/// Where `predict`'s frames come from.
#[derive(Clone, Debug)]
pub enum PredictionInput {
    /// Image files (named one by one, or a folder's).
    Files(Vec<PathBuf>),
    /// A list file of image paths, one a line.
    List(PathBuf),
    /// A data source (`--data`), with its labels.
    Source(String),
}

impl PredictionInput {
    /// The frames, read by `options` and cut as `run`'s own were, and what `--skip-bad`
    /// skipped.
    pub fn load(&self, run: &Path, options: &data::LoadOptions) -> Result<(Dataset, data::LoadReport)> {
        let options = &crate::run::RunDir::new(run).settings()?.feeding(options)?;
        match self {
            PredictionInput::Files(paths) => data::images::load_files(paths, options),
            PredictionInput::List(list) => data::images::load_list(list, options),
            PredictionInput::Source(s) => data::load(&data::Source::parse(s)?, options),
        }
    }

    /// The files it reads (a source's path, where it is one).
    pub fn paths(&self) -> Vec<PathBuf> {
        match self {
            PredictionInput::Files(paths) => paths.clone(),
            PredictionInput::List(list) => vec![list.clone()],
            PredictionInput::Source(s) => vec![PathBuf::from(s)],
        }
    }

    pub fn has_labels(&self) -> bool {
        matches!(self, PredictionInput::Source(_))
    }
}

/// How predictions are written: by the output file's extension.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum PredictionFormat {
    Csv,
    Json,
}

impl PredictionFormat {
    /// The format `out` names, checked before any work: `.csv` or `.json`, and not a file that
    /// exists unless `replace`.
    pub fn of(out: &Path, replace: bool) -> Result<PredictionFormat> {
        let format = match out.extension().and_then(|e| e.to_str()).map(str::to_ascii_lowercase).as_deref() {
            Some("csv") => PredictionFormat::Csv,
            Some("json") => PredictionFormat::Json,
            _ => {
                return Err(Error::setting(
                    "--out",
                    format!("{}: write predictions to a .csv or .json file", out.display()),
                ));
            }
        };
        crate::fsutil::check_replaceable(out, replace)?;
        crate::fsutil::check_writable_folder(crate::fsutil::folder_of(out))?;
        Ok(format)
    }
}

/// One frame's prediction: its name, the angle and, where the source has labels, the label
/// (both wheel degrees) and MA's error e = 15 |prediction - label| in the label unit.
#[derive(Clone, Debug)]
pub struct PredictionRow {
    pub path: String,
    pub angle: f32,
    /// Where the model predicts one.
    pub throttle: Option<f32>,
    pub label: Option<(f32, f64)>,
}

/// Every frame's prediction.
#[derive(Clone, Debug)]
pub struct PredictionTable {
    pub rows: Vec<PredictionRow>,
}

impl PredictionTable {
    pub fn new(frames: &Dataset, predictions: &Predictions, labelled: bool) -> PredictionTable {
        let rows = frames
            .names
            .iter()
            .zip(&predictions.angles)
            .zip(&frames.labels)
            .enumerate()
            .map(|(i, ((path, &angle), &label))| {
                let error = crate::metrics::ERROR_SCALE
                    * ((angle - label * data::STEERING_RATIO) / data::STEERING_RATIO).abs() as f64;
                PredictionRow {
                    path: path.clone(),
                    angle,
                    throttle: predictions.throttle.as_ref().map(|t| t[i]),
                    label: labelled.then_some((label * data::STEERING_RATIO, error)),
                }
            })
            .collect();
        PredictionTable { rows }
    }

    /// MA and MAE against the labels, where there are some.
    pub fn scores(&self) -> Option<(f64, f64)> {
        let (predicted, labels): (Vec<f32>, Vec<f32>) = self
            .rows
            .iter()
            .map(|r| r.label.map(|(l, _)| (r.angle / data::STEERING_RATIO, l / data::STEERING_RATIO)))
            .collect::<Option<Vec<_>>>()?
            .into_iter()
            .unzip();
        Some(crate::metrics::metrics(&predicted, &labels))
    }

    /// `path,angle` (then `throttle` where the model predicts one, and `label,error` where the
    /// frames have labels) with a header; paths quoted where they hold a comma.
    pub fn csv(&self) -> String {
        let labelled = self.rows.first().is_some_and(|r| r.label.is_some());
        let throttle = self.rows.first().is_some_and(|r| r.throttle.is_some());
        let mut out = format!(
            "path,angle{}{}\n",
            if throttle { ",throttle" } else { "" },
            if labelled { ",label,error" } else { "" }
        );
        for r in &self.rows {
            let path = if r.path.contains(',') || r.path.contains('"') {
                format!("\"{}\"", r.path.replace('"', "\"\""))
            } else {
                r.path.clone()
            };
            let throttle = r.throttle.map_or(String::new(), |t| format!(",{t:.4}"));
            out += &match r.label {
                Some((label, error)) => format!("{path},{:.4}{throttle},{label:.4},{error:.4}\n", r.angle),
                None => format!("{path},{:.4}{throttle}\n", r.angle),
            };
        }
        out
    }

    pub fn json(&self) -> serde_json::Value {
        let rows: Vec<serde_json::Value> = self
            .rows
            .iter()
            .map(|r| {
                let mut row = serde_json::json!({"image": r.path, "angle": r.angle});
                if let Some(t) = r.throttle {
                    row["throttle"] = t.into();
                }
                if let Some((label, error)) = r.label {
                    row["label"] = label.into();
                    row["error"] = error.into();
                }
                row
            })
            .collect();
        let mut doc = serde_json::json!({ "predictions": rows, "unit": "steering-wheel degrees" });
        if let Some((ma, mae)) = self.scores() {
            doc["ma"] = ma.into();
            doc["mae"] = mae.into();
        }
        doc
    }

    /// Write the table to `out` in `format`, atomically.
    pub fn write(&self, out: &Path, format: PredictionFormat) -> Result<()> {
        crate::fsutil::remove_killed_temporaries(out)?;
        match format {
            PredictionFormat::Csv => crate::fsutil::write_atomic(out, self.csv().as_bytes()),
            PredictionFormat::Json => crate::fsutil::write_json(out, &self.json()),
        }
    }
}
