//! The run folder: what a training run leaves behind and every reader of a run relies on.
//!
//! `config.json` (every setting, the adapter, the version, the split sizes), `log.csv` (one row
//! per epoch), `model.safetensors` (the best-validation weights, PyTorch names) and
//! `checkpoint.safetensors` (parameters, Adam moments and the loop state). Every file is
//! written to a temporary file and renamed into place, so a crash or Ctrl-C leaves the last
//! good one.

use std::collections::HashMap;
use std::path::PathBuf;

use serde::{Deserialize, Serialize};

use crate::error::Result;
use crate::fsutil;
use crate::graph::ParamSet;
use crate::nn::{self, Session};

pub const CONFIG: &str = "config.json";
pub const LOG: &str = "log.csv";
pub const MODEL: &str = "model.safetensors";
pub const CHECKPOINT: &str = "checkpoint.safetensors";

/// The settings every reader of a run needs (evaluation, prediction), as `config.json` holds
/// them beside the trainer's own.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RunSettings {
    pub data: String,
    pub method: String,
    pub batch_size: usize,
    pub seed: u64,
    pub skip_bad: bool,
}

/// A run folder.
#[derive(Clone, Debug)]
pub struct RunDir {
    pub path: PathBuf,
}

impl RunDir {
    pub fn new(path: impl Into<PathBuf>) -> RunDir {
        RunDir { path: path.into() }
    }

    pub fn file(&self, name: &str) -> PathBuf {
        self.path.join(name)
    }

    pub fn create(&self) -> Result<()> {
        std::fs::create_dir_all(&self.path).map_err(|e| crate::Error::io(&self.path, e))
    }

    pub fn write_config(&self, config: &impl Serialize) -> Result<()> {
        fsutil::write_json(&self.file(CONFIG), config)
    }

    /// `config.json` as `T` (the trainer's config, or [`RunSettings`]).
    pub fn read_config<T: serde::de::DeserializeOwned>(&self) -> Result<T> {
        fsutil::read_json(&self.file(CONFIG))
    }

    pub fn settings(&self) -> Result<RunSettings> {
        self.read_config()
    }

    pub fn write_log(&self, csv: &str) -> Result<()> {
        fsutil::write_atomic(&self.file(LOG), csv.as_bytes())
    }

    pub fn save_model(&self, params: &ParamSet, values: &[f32]) -> Result<()> {
        nn::save_safetensors(&self.file(MODEL), params, values)
    }

    /// The best weights for a network with `params` (tensors it lacks, such as a decoder's, are
    /// ignored).
    pub fn load_model(&self, params: &ParamSet) -> Result<Vec<f32>> {
        nn::load_safetensors_subset(&self.file(MODEL), params)
    }

    /// Save the session's parameters and Adam moments with the loop's `state` as metadata.
    pub fn save_checkpoint(&self, session: &Session, state: HashMap<String, String>) -> Result<()> {
        let b = session.built.buffers;
        let tensors = [
            ("parameters", session.backend.read_f32(b.params)?),
            ("adam.m", session.backend.read_f32(b.m)?),
            ("adam.v", session.backend.read_f32(b.v)?),
        ];
        let flat: Vec<(&str, Vec<usize>, &[f32])> = tensors.iter().map(|(n, v)| (*n, vec![v.len()], &v[..])).collect();
        nn::save_tensors(&self.file(CHECKPOINT), &flat, Some(state))
    }

    /// Restore parameters and Adam moments into `session`; returns the loop state.
    pub fn load_checkpoint(&self, session: &mut Session) -> Result<HashMap<String, String>> {
        let path = self.file(CHECKPOINT);
        let (tensors, meta) = nn::load_tensors(&path)?;
        let bad = |what: String| crate::Error::invalid(format!("{}: {what}; cannot resume", path.display()));
        let b = session.built.buffers;
        for (name, buf) in [("parameters", b.params), ("adam.m", b.m), ("adam.v", b.v)] {
            let values = tensors.get(name).ok_or_else(|| bad(format!("no tensor {name}")))?;
            let expected = session.backend.len(buf);
            if values.len() != expected {
                return Err(bad(format!("{name} has {} values; this network has {expected}", values.len())));
            }
            session.backend.write_f32(buf, 0, values)?;
        }
        meta.ok_or_else(|| bad("no loop state".into()))
    }
}
