//! Training: Standard, Standard (FSRI) and AutoJoin (DESIGN §4), with the curriculum, a run
//! folder that survives crashes, and exact resume.
//!
//! A run folder holds `config.json` (every setting, the adapter, the version), `log.csv` (one
//! row per epoch), `model.safetensors` (the best-validation weights, PyTorch names) and
//! `checkpoint.safetensors` (parameters, Adam moments and the loop state). Every file is written
//! to a temporary file and renamed into place, so a crash or Ctrl-C leaves the last good one.

pub mod pipeline;

use std::path::{Path, PathBuf};
use std::time::Instant;

use serde_json::{Value, json};

use crate::data::{self, Dataset, Source, Splits};
use crate::device::DeviceChoice;
use crate::error::{Error, Result};
use crate::nn::{self, Objective, Session};
use crate::ops::adam::AdamConfig;
use crate::perturb::{Op as PerturbOp, Schedule};
use pipeline::{Pipeline, padded_batches};

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Method {
    /// Clean images, L1 regression loss.
    Standard,
    /// The AutoJoin perturbation schedule without the decoder.
    Fsri,
    /// Perturbed images, encoder + head + decoder, joint loss, curriculum.
    AutoJoin,
}

impl Method {
    pub fn parse(s: &str) -> Result<Method> {
        match s {
            "standard" => Ok(Method::Standard),
            "fsri" => Ok(Method::Fsri),
            "autojoin" => Ok(Method::AutoJoin),
            other => Err(Error::invalid(format!("unknown method {other:?}: use standard, fsri or autojoin"))),
        }
    }
    pub fn name(self) -> &'static str {
        match self {
            Method::Standard => "standard",
            Method::Fsri => "fsri",
            Method::AutoJoin => "autojoin",
        }
    }
    fn perturbs(self) -> bool {
        self != Method::Standard
    }
}

/// Every setting of a run (`autojoin train` flags).
#[derive(Clone, Debug, PartialEq)]
pub struct TrainConfig {
    pub data: String,
    pub method: Method,
    pub epochs: usize,
    pub batch_size: usize,
    pub lr: f32,
    pub lambda1: f32,
    pub lambda2: f32,
    pub seed: u64,
    pub out: PathBuf,
    pub skip_bad: bool,
    /// Ops the schedule draws from (names; empty = all 15).
    pub ops: Vec<String>,
    /// Intensities uniform in [intensity_min, max(c, ...)): the curriculum's c is the upper
    /// bound unless `intensity_max` fixes it.
    pub intensity_min: f32,
    pub intensity_max: Option<f32>,
    pub no_fs: bool,
    pub no_ri: bool,
}

impl Default for TrainConfig {
    /// Sized for a short run that learns: the built-in set, 5 epochs, batch 32, lr 1e-3 (about 10
    /// minutes on lavapipe). The paper's settings for long runs are batch 128 (124) and lr 1e-4.
    fn default() -> Self {
        TrainConfig {
            data: "synthetic".into(),
            method: Method::AutoJoin,
            epochs: 5,
            batch_size: 32,
            lr: 1e-3,
            lambda1: 1.0,
            lambda2: 10.0,
            seed: 0,
            out: PathBuf::from("runs/latest"),
            skip_bad: false,
            ops: Vec::new(),
            intensity_min: 0.0,
            intensity_max: None,
            no_fs: false,
            no_ri: false,
        }
    }
}

impl TrainConfig {
    pub fn to_json(&self) -> Value {
        json!({
            "data": self.data, "method": self.method.name(), "epochs": self.epochs,
            "batch_size": self.batch_size, "lr": self.lr, "lambda1": self.lambda1, "lambda2": self.lambda2,
            "seed": self.seed, "out": self.out.display().to_string(), "skip_bad": self.skip_bad, "ops": self.ops,
            "intensity_min": self.intensity_min, "intensity_max": self.intensity_max,
            "no_fs": self.no_fs, "no_ri": self.no_ri,
        })
    }

    pub fn from_json(v: &Value) -> Result<TrainConfig> {
        let bad = |k: &str| Error::invalid(format!("config.json: missing or bad {k:?}"));
        let f = |k: &str| v[k].as_f64().map(|x| x as f32).ok_or_else(|| bad(k));
        let u = |k: &str| v[k].as_u64().ok_or_else(|| bad(k));
        let b = |k: &str| v[k].as_bool().ok_or_else(|| bad(k));
        Ok(TrainConfig {
            data: v["data"].as_str().ok_or_else(|| bad("data"))?.to_string(),
            method: Method::parse(v["method"].as_str().ok_or_else(|| bad("method"))?)?,
            epochs: u("epochs")? as usize,
            batch_size: u("batch_size")? as usize,
            lr: f("lr")?,
            lambda1: f("lambda1")?,
            lambda2: f("lambda2")?,
            seed: u("seed")?,
            out: PathBuf::from(v["out"].as_str().ok_or_else(|| bad("out"))?),
            skip_bad: b("skip_bad")?,
            ops: v["ops"]
                .as_array()
                .ok_or_else(|| bad("ops"))?
                .iter()
                .filter_map(|o| o.as_str().map(String::from))
                .collect(),
            intensity_min: f("intensity_min")?,
            intensity_max: v["intensity_max"].as_f64().map(|x| x as f32),
            no_fs: b("no_fs")?,
            no_ri: b("no_ri")?,
        })
    }

    pub fn objective(&self) -> Objective {
        match self.method {
            Method::AutoJoin => Objective::Joint { lambda1: self.lambda1, lambda2: self.lambda2 },
            _ => Objective::Regression,
        }
    }

    fn schedule(&self) -> Result<Schedule> {
        let mut s = Schedule::autojoin(self.seed as u32);
        if !self.ops.is_empty() {
            s.ops = self
                .ops
                .iter()
                .map(|n| {
                    PerturbOp::by_name(n).ok_or_else(|| {
                        let names: Vec<String> = PerturbOp::ALL.iter().map(|o| o.name()).collect();
                        Error::invalid(format!("--ops: unknown op {n:?}; valid: {}", names.join(", ")))
                    })
                })
                .collect::<Result<_>>()?;
        }
        s.random_ops = self.no_fs;
        s.level_intensities = self.no_ri;
        s.lo = self.intensity_min;
        Ok(s)
    }

    fn validate(&self) -> Result<()> {
        if self.epochs == 0 || self.batch_size == 0 {
            return Err(Error::invalid("--epochs and --batch-size must be positive"));
        }
        if !(self.lr > 0.0 && self.lr.is_finite()) {
            return Err(Error::invalid(format!("--lr {} must be a positive number", self.lr)));
        }
        if !(0.0..=1.0).contains(&self.intensity_min) || self.intensity_max.is_some_and(|m| !(0.0..=1.5).contains(&m)) {
            return Err(Error::invalid("--intensity-min must lie in [0, 1] and --intensity-max in [0, 1.5]"));
        }
        self.schedule().map(|_| ())
    }
}

/// One row of `log.csv`.
#[derive(Clone, Debug, PartialEq)]
pub struct EpochLog {
    pub epoch: usize,
    pub train_reconstruction: f32,
    pub train_regression: f32,
    pub train_joint: f32,
    pub validation: f32,
    pub c: f32,
    pub seconds: f64,
    pub images_per_second: f64,
    pub new_best: bool,
}

const LOG_HEADER: &str =
    "epoch,train_reconstruction,train_regression,train_joint,validation_loss,c,seconds,images_per_s,new_best\n";

impl EpochLog {
    fn csv(&self) -> String {
        format!(
            "{},{:.6},{:.6},{:.6},{:.6},{:.2},{:.2},{:.1},{}\n",
            self.epoch,
            self.train_reconstruction,
            self.train_regression,
            self.train_joint,
            self.validation,
            self.c,
            self.seconds,
            self.images_per_second,
            self.new_best
        )
    }
}

/// The loop state saved with the checkpoint.
#[derive(Clone, Debug, PartialEq)]
struct LoopState {
    epochs_done: usize,
    adam_step: u64,
    c: f32,
    best: f32,
    log: String,
}

/// The curriculum: after an epoch, a new best validation loss raises c by 0.1 (capped at 1).
pub fn curriculum(c: f32, best: f32, validation: f32) -> (f32, f32, bool) {
    if validation < best { ((((c + 0.1) * 10.0).round() / 10.0).min(1.0), validation, true) } else { (c, best, false) }
}

/// Steps between running-loss readbacks for a live progress bar.
const LOSS_EVERY: usize = 10;

/// What a finished run reports.
pub struct TrainOutcome {
    pub run_dir: PathBuf,
    pub epochs: Vec<EpochLog>,
    pub adapter: String,
}

/// Where training reports progress: a bar on a terminal, plain lines otherwise.
pub trait Progress {
    /// Whether to read the running loss back every few steps (a small sync; for a live bar).
    fn wants_loss(&self) -> bool {
        false
    }
    fn epoch_start(&mut self, _epoch: usize, _steps: usize) {}
    fn step(&mut self, _done: usize, _c: f32, _loss: Option<f32>) {}
    fn epoch_end(&mut self, _log: &EpochLog) {}
}

/// No output (library use, tests).
pub struct Quiet;
impl Progress for Quiet {}

fn mean(sum: Option<f32>, n: usize) -> f32 {
    sum.unwrap_or(0.0) / n.max(1) as f32
}

/// Train as `config` says, on `data` if given (an embedding program's own frames) or else on
/// `config.data`. With `resume`, continue the run in `config.out` exactly where its checkpoint
/// left it.
pub fn train(
    config: &TrainConfig,
    data: Option<Dataset>,
    device: DeviceChoice,
    resume: bool,
    progress: &mut dyn Progress,
) -> Result<TrainOutcome> {
    config.validate()?;
    let run = config.out.clone();
    std::fs::create_dir_all(&run).map_err(|e| Error::io(&run, e))?;
    let data = match data {
        Some(d) => d,
        None => {
            let (d, report) = data::load(&Source::parse(&config.data)?, config.skip_bad)?;
            if let Some(s) = report.summary() {
                eprintln!("warning: {s}");
            }
            d
        }
    };
    let splits = Splits::new(data.len(), config.seed);
    let b = config.batch_size;
    let steps = splits.train.len() / b;
    if steps == 0 {
        return Err(Error::invalid(format!(
            "{} training frames make no batch of {b}; lower --batch-size or use more data",
            splits.train.len()
        )));
    }
    let backend = device.open()?;
    let adapter = backend.name();
    let adam = AdamConfig { lr: config.lr, ..AdamConfig::default() };
    let mut session = Session::new(backend, nn::pilotnet(b, config.objective())?, config.seed, adam)?;
    let pipe = Pipeline::new(&mut session, &data)?;
    let net = session.net;
    let train_input = pipe.input_ops(&net, &session, config.method.perturbs());
    let eval_input = pipe.input_ops(&net, &session, false);
    session.recompile(&train_input, &eval_input)?;

    let mut state =
        LoopState { epochs_done: 0, adam_step: 0, c: 0.0, best: f32::INFINITY, log: LOG_HEADER.to_string() };
    if resume {
        state = load_checkpoint(&run.join("checkpoint.safetensors"), &mut session)?;
    }
    let mut config_json = config.to_json();
    config_json["adapter"] = json!(adapter);
    config_json["version"] = json!(env!("CARGO_PKG_VERSION"));
    config_json["frames"] =
        json!({"train": splits.train.len(), "validation": splits.validation.len(), "test": splits.test.len()});
    write_json(&run.join("config.json"), &config_json)?;

    let mut schedule = config.schedule()?;
    let validation = padded_batches(&splits.validation, b);
    let mut logs = Vec::new();
    for epoch in state.epochs_done..config.epochs {
        let start = Instant::now();
        progress.epoch_start(epoch, steps);
        schedule.hi = config.intensity_max.unwrap_or(state.c).max(schedule.lo);
        let order = shuffled(&splits.train, config.seed, epoch);
        session.reset_losses()?;
        for step in 0..steps {
            pipe.set_batch(&mut session, &order[step * b..(step + 1) * b])?;
            if config.method.perturbs() {
                pipe.set_schedule(&mut session, &schedule.words(epoch as u32, step as u32, b as u32))?;
            }
            session.train_step()?;
            let loss = if progress.wants_loss() && (step + 1) % LOSS_EVERY == 0 {
                let (reg, rec) = session.losses()?;
                Some((reg + rec.unwrap_or(0.0)) / (step + 1) as f32)
            } else {
                None
            };
            progress.step(step + 1, schedule.hi, loss);
        }
        let (regression, reconstruction) = session.losses()?;
        let (train_regression, train_reconstruction) = (mean(Some(regression), steps), mean(reconstruction, steps));
        let train_joint = train_regression + train_reconstruction;
        // Validation: the joint loss on clean validation frames.
        session.reset_losses()?;
        for (indices, _) in &validation {
            pipe.set_batch(&mut session, indices)?;
            session.evaluate()?;
        }
        let (v_reg, v_rec) = session.losses()?;
        let val = mean(Some(v_reg), validation.len()) + mean(v_rec, validation.len());
        if !train_joint.is_finite() || !val.is_finite() {
            return Err(Error::invalid(format!(
                "the loss became {} at epoch {epoch} (validation {val}); training stopped. The last good checkpoint \
                 is kept in {}. Try a lower --lr.",
                train_joint,
                run.display()
            )));
        }
        let (c_next, best, new_best) = curriculum(state.c, state.best, val);
        if new_best {
            nn::save_safetensors(&run.join("model.safetensors"), &session.built.graph.params, &session.parameters()?)?;
        }
        let seconds = start.elapsed().as_secs_f64();
        let log = EpochLog {
            epoch,
            train_reconstruction,
            train_regression,
            train_joint,
            validation: val,
            c: schedule.hi,
            seconds,
            images_per_second: (steps * b) as f64 / seconds,
            new_best,
        };
        state.log += &log.csv();
        crate::fsutil::write_atomic(&run.join("log.csv"), state.log.as_bytes())?;
        if config.method == Method::AutoJoin || config.method == Method::Fsri {
            state.c = c_next;
        }
        state.best = best;
        state.epochs_done = epoch + 1;
        state.adam_step = session.step;
        save_checkpoint(&run.join("checkpoint.safetensors"), &session, &state)?;
        progress.epoch_end(&log);
        logs.push(log);
    }
    Ok(TrainOutcome { run_dir: run, epochs: logs, adapter })
}

/// The training indices in epoch `epoch`'s order (deterministic from the seed).
fn shuffled(indices: &[usize], seed: u64, epoch: usize) -> Vec<usize> {
    use rand::SeedableRng;
    use rand::seq::SliceRandom;
    let mut order = indices.to_vec();
    order
        .shuffle(&mut rand::rngs::StdRng::seed_from_u64(seed ^ (epoch as u64 + 1).wrapping_mul(0x2545_F491_4F6C_DD1D)));
    order
}

pub fn write_json(path: &Path, value: &Value) -> Result<()> {
    let text = serde_json::to_string_pretty(value).map_err(|e| Error::invalid(e.to_string()))?;
    crate::fsutil::write_atomic(path, text.as_bytes())
}

pub fn read_json(path: &Path) -> Result<Value> {
    let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
    serde_json::from_str(&text).map_err(|e| Error::invalid(format!("{}: {e}", path.display())))
}

fn save_checkpoint(path: &Path, session: &Session, state: &LoopState) -> Result<()> {
    use safetensors::tensor::{Dtype, TensorView};
    let b = session.built.buffers;
    let tensors: Vec<(String, Vec<f32>)> = vec![
        ("parameters".into(), session.backend.read_f32(b.params)?),
        ("adam.m".into(), session.backend.read_f32(b.m)?),
        ("adam.v".into(), session.backend.read_f32(b.v)?),
    ];
    let bytes: Vec<(String, Vec<u8>)> =
        tensors.iter().map(|(n, v)| (n.clone(), bytemuck::cast_slice(v).to_vec())).collect();
    let views = bytes
        .iter()
        .map(|(n, data)| {
            Ok((
                n.clone(),
                TensorView::new(Dtype::F32, vec![data.len() / 4], data).map_err(|e| Error::invalid(e.to_string()))?,
            ))
        })
        .collect::<Result<Vec<_>>>()?;
    let meta = std::collections::HashMap::from([
        ("epochs_done".to_string(), state.epochs_done.to_string()),
        ("adam_step".to_string(), state.adam_step.to_string()),
        ("c".to_string(), state.c.to_bits().to_string()),
        ("best".to_string(), state.best.to_bits().to_string()),
        ("log".to_string(), state.log.clone()),
    ]);
    let data =
        safetensors::serialize(views, Some(meta)).map_err(|e| Error::invalid(format!("{}: {e}", path.display())))?;
    crate::fsutil::write_atomic(path, &data)
}

fn load_checkpoint(path: &Path, session: &mut Session) -> Result<LoopState> {
    let data = std::fs::read(path).map_err(|e| Error::io(path, e))?;
    let bad = |what: &str| Error::invalid(format!("{}: {what}; cannot resume", path.display()));
    let (_, meta) = safetensors::SafeTensors::read_metadata(&data).map_err(|_| bad("not a checkpoint"))?;
    let file = safetensors::SafeTensors::deserialize(&data).map_err(|_| bad("not a checkpoint"))?;
    let meta = meta.metadata().clone().ok_or_else(|| bad("no loop state"))?;
    let get = |k: &str| meta.get(k).ok_or_else(|| bad(&format!("no {k}")));
    let tensor = |name: &str| -> Result<Vec<f32>> {
        let t = file.tensor(name).map_err(|_| bad(&format!("no tensor {name}")))?;
        Ok(t.data().chunks_exact(4).map(|c| f32::from_le_bytes(c.try_into().unwrap())).collect())
    };
    let b = session.built.buffers;
    for (name, buf) in [("parameters", b.params), ("adam.m", b.m), ("adam.v", b.v)] {
        let values = tensor(name)?;
        if values.len() != session.backend.len(buf) {
            return Err(bad(&format!(
                "{name} has {} values; this network has {}",
                values.len(),
                session.backend.len(buf)
            )));
        }
        session.backend.write_f32(buf, 0, &values)?;
    }
    let num = |k: &str| -> Result<u64> { get(k)?.parse().map_err(|_| bad(k)) };
    let state = LoopState {
        epochs_done: num("epochs_done")? as usize,
        adam_step: num("adam_step")?,
        c: f32::from_bits(num("c")? as u32),
        best: f32::from_bits(num("best")? as u32),
        log: get("log")?.clone(),
    };
    session.step = state.adam_step;
    Ok(state)
}
