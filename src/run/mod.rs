//! The run folder: what a training run leaves behind and every reader of a run relies on.
//!
//! `config.json` (every setting, the adapter, the version, the split sizes), `log.csv` (one row
//! per epoch), `model.safetensors` (the best-validation weights, PyTorch names) and
//! `checkpoint.safetensors` (parameters, Adam moments and the loop state). Every file is
//! written to a temporary file and renamed into place, so a crash or Ctrl-C leaves the last
//! good one.

mod contract;

use std::collections::HashMap;
use std::path::PathBuf;

use serde::{Deserialize, Serialize};

use crate::error::Result;
use crate::fsutil;
use crate::graph::ParamSet;
use crate::models::{self, Session};
use crate::named::Named;

pub use contract::{AngleUnit, Contract};

pub const CONFIG: &str = "config.json";
pub const LOG: &str = "log.csv";
pub const MODEL: &str = "model.safetensors";
pub const CHECKPOINT: &str = "checkpoint.safetensors";
/// A copy of the ONNX file a run's model was read from (its layers; `model.safetensors` holds
/// the weights).
pub const SOURCE_ONNX: &str = "source.onnx";
/// The checkpoint metadata key of the loss scale's state (`--precision f16`).
const LOSS_SCALE_KEY: &str = "loss_scale";
/// Held by the one process that writes the run; holds its pid.
pub const LOCK: &str = "lock";
/// Files a finished or interrupted run leaves (a folder holding any of them holds a run).
/// The losses (and c) per epoch as a chart, redrawn after every epoch.
pub const CURVES: &str = "curves.png";
pub const RUN_FILES: [&str; 6] = [CONFIG, LOG, MODEL, CHECKPOINT, CURVES, SOURCE_ONNX];
/// The folder of TensorBoard's event files (one per training process; see `train`).
pub const BOARD: &str = "tb";
/// What evaluation adds.
pub const REPORT_FILES: [&str; 3] = ["report.md", "report.json", "report.png"];

/// Every key a run's `config.json` may hold, with the shape of its value: the trainer's
/// settings (a test in `train` checks that these are `TrainConfig`'s, shapes included; a
/// method's own settings as `section.key`) and the facts `train` adds about the run. Every
/// reader checks every key's shape, not only those it uses, so a file a resume would refuse is
/// not evaluated either.
pub const CONFIG_KEYS: [(&str, Shape); 49] = [
    ("data", Shape::Text),
    ("method", Shape::Text),
    ("model", Shape::Text),
    ("epochs", Shape::Count),
    ("batch_size", Shape::Count),
    ("lr", Shape::Number),
    ("seed", Shape::Count),
    ("out", Shape::Text),
    ("skip_bad", Shape::Flag),
    ("angle_scale", Shape::Number.or_null()),
    ("cameras", Shape::Text),
    ("side_offset", Shape::Number),
    ("crop", Shape::Text.or_null()),
    ("outputs", Shape::Texts),
    ("lambda_throttle", Shape::Number),
    ("speed_input", Shape::Flag),
    ("flip", Shape::Number),
    ("balance", Shape::Count.or_null()),
    ("balance_repeat", Shape::Number),
    ("ops", Shape::Texts),
    ("intensity_min", Shape::Number),
    ("intensity_max", Shape::Number.or_null()),
    ("curriculum_min_delta", Shape::Number),
    ("curriculum_round", Shape::Count.or_null()),
    ("no_fs", Shape::Flag),
    ("no_ri", Shape::Flag),
    ("split", Shape::Text),
    ("loss", Shape::Text.or_null()),
    ("precision", Shape::Text),
    ("joint.lambda1", Shape::Number),
    ("joint.lambda2", Shape::Number),
    ("joint.lambda3", Shape::Number),
    ("augmix.jsd", Shape::Flag),
    ("shen.rounds", Shape::Count),
    ("shen.round_epochs", Shape::Count),
    ("advbn.pretrain", Shape::Count),
    ("advbn.epochs", Shape::Count),
    ("advbn.init_from", Shape::Text.or_null()),
    ("onnx.path", Shape::Text.or_null()),
    ("onnx.input_scale", Shape::Number),
    ("onnx.input_mean", Shape::Numbers),
    ("onnx.input_std", Shape::Numbers),
    ("onnx.angle_unit", Shape::Text),
    ("onnx.angle_max", Shape::Number.or_null()),
    ("onnx.encoder_output", Shape::Text.or_null()),
    ("backbone", Shape::Text),
    ("adapter", Shape::Text),
    ("version", Shape::Text),
    ("frames", Shape::Object),
];

/// The JSON shape of a `config.json` value.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Shape {
    Text,
    Number,
    /// A whole number >= 0.
    Count,
    Flag,
    /// A list of strings.
    Texts,
    /// A list of numbers.
    Numbers,
    Object,
    /// The shape, or `null` (a setting not given).
    OrNull(&'static Shape),
}

impl Shape {
    const fn or_null(self) -> Shape {
        match self {
            Shape::Text => Shape::OrNull(&Shape::Text),
            Shape::Number => Shape::OrNull(&Shape::Number),
            Shape::Count => Shape::OrNull(&Shape::Count),
            _ => panic!("only texts and numbers are nullable"),
        }
    }

    /// Whether `value` has this shape.
    pub fn holds(self, value: &serde_json::Value) -> bool {
        use serde_json::Value;
        match (self, value) {
            (Shape::OrNull(_), Value::Null) => true,
            (Shape::OrNull(shape), v) => shape.holds(v),
            (Shape::Text, Value::String(_)) | (Shape::Flag, Value::Bool(_)) | (Shape::Object, Value::Object(_)) => true,
            (Shape::Number, Value::Number(_)) => true,
            (Shape::Count, Value::Number(n)) => n.is_u64(),
            (Shape::Texts, Value::Array(items)) => items.iter().all(Value::is_string),
            (Shape::Numbers, Value::Array(items)) => items.iter().all(Value::is_number),
            _ => false,
        }
    }

    fn describe(self) -> String {
        match self {
            Shape::Text => "a string".into(),
            Shape::Number => "a number".into(),
            Shape::Count => "a whole number >= 0".into(),
            Shape::Flag => "true or false".into(),
            Shape::Texts => "a list of strings".into(),
            Shape::Numbers => "a list of numbers".into(),
            Shape::Object => "an object".into(),
            Shape::OrNull(shape) => format!("{} or null", shape.describe()),
        }
    }
}

/// Where runs written before method settings had sections (December 2026) kept them, and
/// where they are now: such a `config.json` is read as if it held them there.
const MOVED_KEYS: [(&str, &str); 9] = [
    ("lambda1", "joint.lambda1"),
    ("lambda2", "joint.lambda2"),
    ("lambda3", "joint.lambda3"),
    ("augmix_jsd", "augmix.jsd"),
    ("rounds", "shen.rounds"),
    ("round_epochs", "shen.round_epochs"),
    ("advbn_pretrain", "advbn.pretrain"),
    ("advbn_epochs", "advbn.epochs"),
    ("init_from", "advbn.init_from"),
];

/// The keys of a `config.json` object as [`CONFIG_KEYS`] names them (a section's fields as
/// `section.key`), with their values.
fn config_keys_of(object: &serde_json::Map<String, serde_json::Value>) -> Vec<(String, &serde_json::Value)> {
    let is_section =
        |key: &str| CONFIG_KEYS.iter().any(|(k, _)| k.strip_prefix(key).is_some_and(|r| r.starts_with('.')));
    let mut keys = Vec::new();
    for (key, value) in object {
        match value.as_object() {
            Some(fields) if is_section(key) => keys.extend(fields.iter().map(|(f, v)| (format!("{key}.{f}"), v))),
            _ => keys.push((key.clone(), value)),
        }
    }
    keys
}

/// What a folder holds, for a command that writes a run into it.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum FolderState {
    /// No folder, an empty one, or one holding only what a start killed before it wrote the
    /// run's settings left (the lock, temporary files): a run may start there.
    Free,
    /// A run (its `config.json`), and whether an epoch finished (its checkpoint).
    Run { checkpoint: bool },
    /// Anything else, by the names it holds: no command writes a run there or deletes them.
    Foreign(Vec<String>),
}

impl FolderState {
    /// The refusal of a folder that holds `names` and no run.
    pub fn refusal(path: &std::path::Path, names: &[String]) -> crate::Error {
        let message = format!(
            "{} holds {} and no run (a run folder has its config.json); a run goes into a new or empty folder, or \
             one that holds a run: choose another --out",
            path.display(),
            listing(names)
        );
        crate::Error::run_folder(path, message)
    }
}

/// A few of `names`, and how many more.
pub fn listing(names: &[String]) -> String {
    let shown = names.iter().take(3).cloned().collect::<Vec<_>>().join(", ");
    let more = if names.len() > 3 { format!(" and {} more", names.len() - 3) } else { String::new() };
    format!("{shown}{more}")
}

/// The key names of [`CONFIG_KEYS`].
pub fn config_key_names() -> Vec<&'static str> {
    CONFIG_KEYS.iter().map(|(k, _)| *k).collect()
}
/// The keys of [`CONFIG_KEYS`] that are facts about the run rather than settings.
pub const RUN_FACTS: [&str; 4] = ["backbone", "adapter", "version", "frames"];

/// The settings every reader of a run needs (evaluation, prediction), as `config.json` holds
/// them beside the trainer's own.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RunSettings {
    pub data: String,
    pub method: String,
    /// The backbone (PilotNet for runs from before `--model`).
    #[serde(default)]
    pub model: models::Model,
    pub batch_size: usize,
    pub seed: u64,
    /// How its source's files were read.
    #[serde(flatten)]
    pub load: crate::data::LoadOptions,
    /// How its frames were split (random for runs from before `--split`).
    #[serde(default = "random_split")]
    pub split: crate::data::SplitMode,
    /// What its model predicts (steering alone for runs from before `--outputs`).
    #[serde(default = "models::steering_only")]
    pub outputs: Vec<models::Output>,
    /// Whether its throttle head takes the recorded speed as an input.
    #[serde(default)]
    pub speed_input: bool,
    /// The layers of the model (see [`RunSettings::backbone`]); absent from runs made before
    /// autojoin recorded it (December 2026).
    #[serde(default, rename = "backbone")]
    pub recorded_backbone: Option<models::Backbone>,
    /// How an imported model reads images and writes angles.
    #[serde(default)]
    pub onnx: Contract,
}

pub(crate) fn random_split() -> crate::data::SplitMode {
    crate::data::SplitMode::Random
}

impl RunSettings {
    /// How frames are read for this run's model: `given`, cut as the run's own frames were (a
    /// model is always fed the frames it was trained on); a `--crop` that differs is refused.
    pub fn feeding(&self, given: &crate::data::LoadOptions) -> Result<crate::data::LoadOptions> {
        let trained = match self.load.crop {
            Some(c) => format!("frames cut by --crop {c}"),
            None => "whole frames (no --crop)".to_string(),
        };
        match given.crop {
            Some(asked) if Some(asked) != self.load.crop => Err(crate::Error::setting(
                "--crop",
                format!(
                    "--crop {asked}: this run's model was trained on {trained} and is always fed them so; drop --crop"
                ),
            )),
            _ => Ok(crate::data::LoadOptions { crop: self.load.crop, ..given.clone() }),
        }
    }

    /// Whether its model predicts throttle beside steering.
    pub fn throttle(&self) -> bool {
        self.outputs.contains(&models::Output::Throttle)
    }

    /// The network that evaluates this run's model at `batch`: its backbone's, with the
    /// throttle head where the model has one.
    pub fn inference_net(&self, batch: usize) -> Result<models::Net> {
        self.backbone().inference_net(batch, self.throttle(), self.speed_input)
    }

    /// The model these settings describe.
    pub fn identity(&self) -> Identity {
        Identity { method: self.method.clone(), model: self.model, backbone: self.backbone() }
    }

    /// The layers of the run's model, which evaluation builds: as `config.json` records them,
    /// or for a run from before it did, what those versions trained: the model's own layers,
    /// but for AdvBN's PilotNet (BatchNorm after each convolution) and AugMax's ResNet-50
    /// (DuBIN).
    pub fn backbone(&self) -> models::Backbone {
        use models::{Backbone, Model, resnet};
        self.recorded_backbone.unwrap_or(match (self.method.as_str(), self.model) {
            ("advbn", Model::Pilotnet) => Backbone::PilotNetBn,
            ("augmax", Model::Resnet50) => Backbone::ResNet(resnet::RESNET50_DUBIN),
            (_, model) => model.backbone(),
        })
    }

    /// The run's train, validation and test splits of its source's `frames`.
    pub fn splits(&self, frames: &crate::data::Dataset) -> crate::Result<crate::data::Splits> {
        crate::data::Splits::of(frames, self.seed, self.split, &self.data)
    }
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
        if !self.path.exists() {
            std::fs::create_dir_all(&self.path).map_err(|e| crate::Error::io(&self.path, e))?;
            fsutil::point("made folder");
        }
        Ok(())
    }

    /// What the folder holds, as a command that would write a run there sees it. A run is
    /// recognised by its `config.json`, never by other file names alone.
    pub fn state(&self) -> Result<FolderState> {
        if !self.path.exists() {
            return Ok(FolderState::Free);
        }
        if !self.path.is_dir() {
            return Ok(FolderState::Foreign(vec![format!("{} is a file", self.path.display())]));
        }
        if self.file(CONFIG).exists() {
            return Ok(FolderState::Run { checkpoint: self.file(CHECKPOINT).exists() });
        }
        let entries = std::fs::read_dir(&self.path).map_err(|e| crate::Error::io(&self.path, e))?;
        let mut names: Vec<String> = entries
            .flatten()
            .map(|e| e.file_name().to_string_lossy().into_owned())
            .filter(|n| n != LOCK && !fsutil::is_temporary(n))
            .collect();
        names.sort();
        Ok(if names.is_empty() { FolderState::Free } else { FolderState::Foreign(names) })
    }

    /// Remove a run's own files (and its reports), for `--force`: the files by their names,
    /// TensorBoard's by theirs, never a folder that holds anything else.
    pub fn clear(&self) -> Result<()> {
        for f in RUN_FILES.iter().chain(&REPORT_FILES) {
            let path = self.file(f);
            if path.exists() {
                std::fs::remove_file(&path).map_err(|e| crate::Error::io(&path, e))?;
                fsutil::point(&format!("removed {f}"));
            }
        }
        self.clear_board()
    }

    /// Remove the run's TensorBoard event files, and `tb/` itself once nothing else is in it.
    pub fn clear_board(&self) -> Result<()> {
        let board = self.file(BOARD);
        let entries = match std::fs::read_dir(&board) {
            Ok(entries) => entries,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(()),
            Err(e) => return Err(crate::Error::io(&board, e)),
        };
        for entry in entries.flatten() {
            if crate::tensorboard::is_ours(&entry.file_name().to_string_lossy()) {
                std::fs::remove_file(entry.path()).map_err(|e| crate::Error::io(entry.path(), e))?;
                fsutil::point("removed an event file");
            }
        }
        // A folder that still holds someone's files stays.
        let _ = std::fs::remove_dir(&board);
        Ok(())
    }

    /// Remove temporary files an interrupted write left (the caller holds the lock, so no other
    /// process is writing them).
    pub fn remove_stale_temporaries(&self) -> Result<usize> {
        let mut removed = 0;
        let entries = std::fs::read_dir(&self.path).map_err(|e| crate::Error::io(&self.path, e))?;
        for entry in entries.flatten() {
            let name = entry.file_name().to_string_lossy().into_owned();
            if fsutil::is_temporary(&name) {
                std::fs::remove_file(entry.path()).map_err(|e| crate::Error::io(entry.path(), e))?;
                fsutil::point("removed a temporary file");
                removed += 1;
            }
        }
        Ok(removed)
    }

    /// Take the folder's lock: one writer at a time. A lock left by a process that no longer
    /// runs is taken over.
    pub fn lock(&self) -> Result<Lock> {
        let path = self.file(LOCK);
        for _ in 0..2 {
            match std::fs::OpenOptions::new().write(true).create_new(true).open(&path) {
                Ok(mut f) => {
                    use std::io::Write;
                    writeln!(f, "{}", std::process::id()).map_err(|e| crate::Error::io(&path, e))?;
                    fsutil::point("locked");
                    return Ok(Lock { path });
                }
                Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => {
                    let owner = std::fs::read_to_string(&path).ok().and_then(|t| t.trim().parse::<u32>().ok());
                    match owner {
                        Some(pid) if fsutil::process_alive(pid) => {
                            return Err(crate::Error::run_folder(
                                &self.path,
                                format!(
                                    "{} is in use by process {pid} (its lock is {}); wait for it or stop it",
                                    self.path.display(),
                                    path.display()
                                ),
                            ));
                        }
                        // Stale (its owner is gone) or torn: take it over.
                        _ => {
                            std::fs::remove_file(&path).map_err(|e| crate::Error::io(&path, e))?;
                            fsutil::point("removed a stale lock");
                        }
                    }
                }
                Err(e) => return Err(crate::Error::io(&path, e)),
            }
        }
        Err(crate::Error::run_folder(&self.path, format!("{}: another process keeps taking the lock", path.display())))
    }

    pub fn write_config(&self, config: &impl Serialize) -> Result<()> {
        fsutil::write_json(&self.file(CONFIG), config)
    }

    /// `config.json` as `T` (the trainer's config, or [`RunSettings`]). A key it does not know,
    /// a value of the wrong type or a missing setting is refused, naming the key.
    pub fn read_config<T: serde::de::DeserializeOwned>(&self) -> Result<T> {
        let path = self.file(CONFIG);
        let mut value: serde_json::Value = fsutil::read_json(&path)?;
        let bad = |what: String| crate::Error::bad_file(&path, what);
        let object = value.as_object_mut().ok_or_else(|| bad("not a JSON object of settings".into()))?;
        for (old, new) in MOVED_KEYS {
            let (section, key) = new.split_once('.').expect("a moved key goes into a section");
            if let Some(v) = object.remove(old) {
                let fields = object.entry(section).or_insert_with(|| serde_json::json!({}));
                if let Some(fields) = fields.as_object_mut() {
                    fields.entry(key).or_insert(v);
                }
            }
        }
        let keys = config_keys_of(object);
        let mut unknown: Vec<&str> =
            keys.iter().map(|(k, _)| k.as_str()).filter(|k| !CONFIG_KEYS.iter().any(|(n, _)| n == k)).collect();
        if !unknown.is_empty() {
            unknown.sort();
            return Err(bad(format!(
                "unknown key(s) {} (a run's config.json holds {})",
                unknown.join(", "),
                config_key_names().join(", ")
            )));
        }
        for (key, shape) in CONFIG_KEYS {
            match keys.iter().find(|(k, _)| k == key) {
                Some((_, v)) if !shape.holds(v) => {
                    return Err(bad(format!("`{key}` is {v}, expected {}", shape.describe())));
                }
                _ => {}
            }
        }
        serde_path_to_error::deserialize(value).map_err(|e| match e.path().to_string().as_str() {
            "." | "?" => bad(e.inner().to_string()),
            key => bad(format!("`{key}`: {}", e.inner())),
        })
    }

    /// The run's settings; for a model read from an ONNX file, with the run's copy of the
    /// file read as its backbone.
    pub fn settings(&self) -> Result<RunSettings> {
        let mut settings: RunSettings = self.read_config()?;
        if settings.recorded_backbone == Some(models::Backbone::Onnx(None)) {
            settings.recorded_backbone = Some(self.imported_backbone(&settings.onnx)?);
        }
        Ok(settings)
    }

    /// The backbone of the run's copy of its ONNX model, read under `contract`.
    pub fn imported_backbone(&self, contract: &Contract) -> Result<models::Backbone> {
        let path = self.file(SOURCE_ONNX);
        let bytes = std::fs::read(&path).map_err(|e| crate::Error::io(&path, e))?;
        Ok(contract.read(&bytes, &path)?.load())
    }

    pub fn write_log(&self, csv: &str) -> Result<()> {
        fsutil::write_atomic(&self.file(LOG), csv.as_bytes())
    }

    /// Save the best weights: every tensor of the training network `params`, with the run's
    /// identity and the names of the tensors beyond the network evaluation builds (`auxiliary`:
    /// a decoder, AdvBN's twins) as metadata.
    pub fn save_model(
        &self,
        params: &ParamSet,
        values: &[f32],
        identity: &Identity,
        auxiliary: &[String],
    ) -> Result<()> {
        let mut meta: std::collections::BTreeMap<String, String> = identity.metadata().into_iter().collect();
        meta.insert(AUXILIARY_KEY.into(), auxiliary.join(","));
        // One key holding them all, ordered: the file's bytes do not depend on a hash order.
        let text = serde_json::to_string(&meta).expect("strings serialise");
        models::save_safetensors(&self.file(MODEL), params, values, Some(HashMap::from([(MODEL_KEY.into(), text)])))
    }

    /// The best weights for the network evaluation builds, with `params`. The file must be
    /// this run's (its identity is `config.json`'s) and hold exactly the network's tensors and
    /// the auxiliary ones it lists; a file from before autojoin recorded them may hold, beside
    /// the network, what those versions saved: a decoder (`decoder.*`) and AdvBN's twins
    /// (`*_adv.*`).
    pub fn load_model(&self, params: &ParamSet) -> Result<Vec<f32>> {
        let path = self.file(MODEL);
        let (names, meta) = models::load_tensors_metadata(&path)?;
        let meta: HashMap<String, String> = match meta.as_ref().and_then(|m| m.get(MODEL_KEY)) {
            Some(text) => serde_json::from_str(text).map_err(|e| {
                crate::Error::bad_file(
                    &path,
                    format!("its `{MODEL_KEY}` metadata is not a JSON object of strings: {e}"),
                )
            })?,
            None => HashMap::new(),
        };
        self.settings()?.identity().check(&path, &self.file(CONFIG), &meta)?;
        let Some(auxiliary) = meta.get(AUXILIARY_KEY) else {
            return models::load_params(&path, params, &|n| n.starts_with("decoder.") || n.contains("_adv."));
        };
        let auxiliary: Vec<&str> = auxiliary.split(',').filter(|n| !n.is_empty()).collect();
        let lacking: Vec<&str> = auxiliary.iter().copied().filter(|n| !names.iter().any(|m| m == n)).collect();
        if !lacking.is_empty() {
            let what = format!("lists {} as saved beside the network but lacks it", lacking.join(", "));
            return Err(crate::Error::bad_file(&path, what));
        }
        models::load_params(&path, params, &|n| auxiliary.contains(&n))
    }

    /// Save the session's parameters and Adam moments with the run's identity and the loop's
    /// `state` as metadata (and the loss scale's state, under half precision, so that a resumed
    /// run scales alike).
    pub fn save_checkpoint(
        &self,
        session: &Session,
        identity: &Identity,
        mut state: HashMap<String, String>,
    ) -> Result<()> {
        state.extend(identity.metadata());
        let b = session.built.buffers;
        if let Some(scale) = b.loss_scale {
            let words = session.backend.read_u32(scale)?;
            state.insert(LOSS_SCALE_KEY.into(), words.iter().map(u32::to_string).collect::<Vec<_>>().join(","));
        }
        let tensors = [
            ("parameters", session.backend.read_f32(b.params)?),
            ("adam.m", session.backend.read_f32(b.m)?),
            ("adam.v", session.backend.read_f32(b.v)?),
        ];
        let flat: Vec<(&str, Vec<usize>, &[f32])> = tensors.iter().map(|(n, v)| (*n, vec![v.len()], &v[..])).collect();
        models::save_tensors(&self.file(CHECKPOINT), &flat, Some(state))
    }

    /// Restore parameters and Adam moments into `session`; returns the loop state (the
    /// metadata but for the identity and the loss scale). The file must be this run's and hold
    /// those three tensors and nothing else.
    pub fn load_checkpoint(&self, session: &mut Session) -> Result<HashMap<String, String>> {
        let path = self.file(CHECKPOINT);
        let (tensors, meta) = models::load_tensors(&path)?;
        let bad = |what: String| crate::Error::bad_file(&path, format!("{what}; cannot resume"));
        let mut unexpected: Vec<&String> =
            tensors.keys().filter(|n| !CHECKPOINT_TENSORS.contains(&n.as_str())).collect();
        if !unexpected.is_empty() {
            unexpected.sort();
            let names: Vec<&str> = unexpected.iter().map(|n| n.as_str()).collect();
            return Err(bad(format!(
                "unexpected tensor(s) {} (a checkpoint holds {})",
                names.join(", "),
                CHECKPOINT_TENSORS.join(", ")
            )));
        }
        let mut meta = meta.ok_or_else(|| bad("no loop state".into()))?;
        self.settings()?.identity().check(&path, &self.file(CONFIG), &meta)?;
        for key in IDENTITY_KEYS {
            meta.remove(key);
        }
        let b = session.built.buffers;
        for (name, buf) in [("parameters", b.params), ("adam.m", b.m), ("adam.v", b.v)] {
            let values = tensors.get(name).ok_or_else(|| bad(format!("no tensor {name}")))?;
            let expected = session.backend.len(buf);
            if values.len() != expected {
                return Err(bad(format!("{name} has {} values; this network has {expected}", values.len())));
            }
            if let Some(what) = models::not_finite(values) {
                return Err(bad(format!("{name} holds {what}")));
            }
            session.backend.write_f32(buf, 0, values)?;
        }
        if let (Some(scale), Some(words)) = (b.loss_scale, meta.remove(LOSS_SCALE_KEY)) {
            let words: Vec<u32> = words
                .split(',')
                .map(|w| w.parse().map_err(|_| bad(format!("{LOSS_SCALE_KEY} {words:?} is not 4 integers"))))
                .collect::<Result<_>>()?;
            if words.len() != crate::ops::nn::loss_scale::State::WORDS {
                return Err(bad(format!("{LOSS_SCALE_KEY} holds {} words, not 4", words.len())));
            }
            session.backend.write_u32(scale, 0, &words)?;
        }
        Ok(meta)
    }
}

/// The tensors of a checkpoint.
const CHECKPOINT_TENSORS: [&str; 3] = ["parameters", "adam.m", "adam.v"];
/// The model file's metadata key listing the tensors saved beside the network evaluation builds.
const AUXILIARY_KEY: &str = "auxiliary";
/// The model file's one metadata key: a JSON object of the run's identity and the auxiliary
/// tensors.
pub const MODEL_KEY: &str = "autojoin";
const IDENTITY_KEYS: [&str; 3] = ["method", "model", "backbone"];

/// What a run's model is: written into its model and checkpoint files and checked against
/// `config.json` whenever either is read, so that a file of another run is refused.
#[derive(Clone, Debug, PartialEq)]
pub struct Identity {
    pub method: String,
    pub model: models::Model,
    pub backbone: models::Backbone,
}

impl Identity {
    fn metadata(&self) -> HashMap<String, String> {
        let backbone = self.backbone.name().unwrap_or("unnamed");
        [self.method.as_str(), self.model.name(), backbone]
            .into_iter()
            .zip(IDENTITY_KEYS)
            .map(|(v, k)| (k.to_string(), v.to_string()))
            .collect()
    }

    fn describe(method: &str, model: &str, backbone: &str) -> String {
        format!("{method} {model} model ({backbone})")
    }

    /// Refuse `file` whose metadata names another run's model than `config` (this identity's
    /// file) does, naming both. A file from before the identity was recorded has none to check.
    fn check(&self, file: &std::path::Path, config: &std::path::Path, meta: &HashMap<String, String>) -> Result<()> {
        let mine = self.metadata();
        if IDENTITY_KEYS.iter().all(|k| !meta.contains_key(*k)) {
            return Ok(());
        }
        let theirs: Vec<&str> = IDENTITY_KEYS.iter().map(|k| meta.get(*k).map_or("?", String::as_str)).collect();
        if IDENTITY_KEYS.iter().zip(&theirs).any(|(k, t)| mine[*k] != *t) {
            let ours: Vec<&str> = IDENTITY_KEYS.iter().map(|k| mine[*k].as_str()).collect();
            let message = format!(
                "{} holds a {}, but {} describes a {}: the files are of different runs",
                file.display(),
                Identity::describe(theirs[0], theirs[1], theirs[2]),
                config.display(),
                Identity::describe(ours[0], ours[1], ours[2])
            );
            return Err(crate::Error::BadFile { path: file.to_path_buf(), message });
        }
        Ok(())
    }
}

/// The lock of a run folder; released when dropped.
#[derive(Debug)]
pub struct Lock {
    path: PathBuf,
}

impl Drop for Lock {
    fn drop(&mut self) {
        if std::fs::remove_file(&self.path).is_ok() {
            fsutil::point("unlocked");
        }
    }
}
