//! Training: one recipe per method (`methods/`), the curriculum, the loop, and exact resume
//! through the run folder ([`crate::run`]).

mod board;
mod config;
mod curves;
mod methods;

use std::collections::HashMap;
use std::path::PathBuf;
use std::time::Instant;

use serde::Serialize;

use crate::data::{self, Dataset, Source, Splits, padded_batches};
use crate::device::DeviceChoice;
use crate::error::{Error, Result};
use crate::input::InputStage;
use crate::nn::Session;
use crate::ops::nn::adam::AdamConfig;
use crate::run::RunDir;
pub use config::{
    ADVBN_EPOCHS, ADVBN_PRETRAIN, Preset, RESUMABLE_SETTINGS, RegressionLoss, SHEN_ROUND_EPOCHS, SHEN_ROUNDS, Start,
    TrainConfig,
};
pub use methods::{METHODS, Method, Recipe};

/// Everything `config.json` holds: the settings, then facts about the run.
#[derive(Serialize)]
struct ConfigFile<'a> {
    #[serde(flatten)]
    settings: &'a TrainConfig,
    /// The model's layers, for every reader of the run (evaluation builds them).
    backbone: crate::nn::Backbone,
    adapter: &'a str,
    version: &'static str,
    frames: HashMap<&'static str, usize>,
}

/// One row of `log.csv`: the mean of each of the recipe's losses over the epoch's steps.
#[derive(Clone, Debug, PartialEq)]
pub struct EpochLog {
    pub epoch: usize,
    /// (loss name, mean per step), in the network's order.
    pub train: Vec<(String, f32)>,
    /// The sum of the training losses.
    pub train_total: f32,
    /// The sum of the losses on the clean validation split, per batch.
    pub validation: f32,
    pub c: f32,
    pub seconds: f64,
    pub images_per_second: f64,
    pub new_best: bool,
    /// Under `--precision f16`: the loss scale at the epoch's end and the steps skipped so far
    /// because their gradients overflowed.
    pub loss_scale: Option<(f32, u32)>,
}

impl EpochLog {
    fn header(&self) -> String {
        let losses: String = self.train.iter().map(|(n, _)| format!("train_{n},")).collect();
        format!("epoch,{losses}train_total,validation_loss,c,seconds,images_per_s,new_best\n")
    }

    fn csv(&self) -> String {
        let losses: String = self.train.iter().map(|(_, v)| format!("{v:.6},")).collect();
        format!(
            "{},{losses}{:.6},{:.6},{:.2},{:.2},{:.1},{}\n",
            self.epoch, self.train_total, self.validation, self.c, self.seconds, self.images_per_second, self.new_best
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
    /// The method's own state between epochs (see [`Recipe::epoch_end`]).
    recipe: String,
}

/// When a validation loss is a new best, which saves the model and (for methods with the
/// curriculum) raises c by 0.1, capped at 1.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct CurriculumRule {
    /// A new best beats the best by more than this (`--curriculum-min-delta`).
    pub min_delta: f32,
    /// Losses are compared rounded to this many decimals (`--curriculum-round`).
    pub round: Option<u32>,
}

impl CurriculumRule {
    /// After an epoch: the next c, the best loss (as compared: rounded under `round`), and
    /// whether `validation` is a new best.
    pub fn step(self, c: f32, best: f32, validation: f32) -> (f32, f32, bool) {
        let compared = match self.round {
            Some(decimals) => {
                let scale = 10f64.powi(decimals as i32);
                ((validation as f64 * scale).round() / scale) as f32
            }
            None => validation,
        };
        if compared < best - self.min_delta {
            ((((c + 0.1) * 10.0).round() / 10.0).min(1.0), compared, true)
        } else {
            (c, best, false)
        }
    }
}

/// Steps between running-loss readbacks (a small sync): for the progress bar, and to stop at the
/// first non-finite loss.
const LOSS_EVERY: usize = 10;

/// What a finished run reports.
pub struct TrainOutcome {
    pub run_dir: PathBuf,
    pub epochs: Vec<EpochLog>,
    pub adapter: String,
    /// GPU storage the run's device holds once its programs are compiled: the resident data,
    /// the session, the step and validation programs' scratch (None on the CPU reference).
    pub gpu_storage_bytes: Option<u64>,
}

/// Where training reports progress: a bar on a terminal, plain lines otherwise.
pub trait Progress {
    fn epoch_start(&mut self, _epoch: usize, _steps: usize) {}
    fn step(&mut self, _done: usize, _c: f32, _loss: Option<f32>) {}
    fn epoch_end(&mut self, _log: &EpochLog) {}
}

/// No output (library use, tests).
pub struct Quiet;
impl Progress for Quiet {}

impl LoopState {
    /// The checkpoint metadata's keys of the loop state.
    const KEYS: [&str; 6] = ["epochs_done", "adam_step", "c", "best", "log", "recipe"];

    fn to_metadata(&self) -> HashMap<String, String> {
        HashMap::from([
            ("epochs_done".to_string(), self.epochs_done.to_string()),
            ("adam_step".to_string(), self.adam_step.to_string()),
            ("c".to_string(), self.c.to_bits().to_string()),
            ("best".to_string(), self.best.to_bits().to_string()),
            ("log".to_string(), self.log.clone()),
            ("recipe".to_string(), self.recipe.clone()),
        ])
    }

    fn from_metadata(meta: &HashMap<String, String>, run: &RunDir) -> Result<LoopState> {
        let bad = |k: &str| {
            Error::invalid(format!(
                "{}: no valid {k} in the loop state; cannot resume",
                run.file(crate::run::CHECKPOINT).display()
            ))
        };
        let mut unknown: Vec<&str> = meta.keys().map(String::as_str).filter(|k| !LoopState::KEYS.contains(k)).collect();
        if !unknown.is_empty() {
            unknown.sort();
            return Err(Error::invalid(format!(
                "{}: unknown loop state key(s) {}; cannot resume",
                run.file(crate::run::CHECKPOINT).display(),
                unknown.join(", ")
            )));
        }
        let num = |k: &str| -> Result<u64> { meta.get(k).and_then(|v| v.parse().ok()).ok_or_else(|| bad(k)) };
        Ok(LoopState {
            epochs_done: num("epochs_done")? as usize,
            adam_step: num("adam_step")?,
            c: f32::from_bits(num("c")? as u32),
            best: f32::from_bits(num("best")? as u32),
            log: meta.get("log").ok_or_else(|| bad("log"))?.clone(),
            // Checkpoints from before method state hold none.
            recipe: meta.get("recipe").cloned().unwrap_or_default(),
        })
    }
}

/// Each loss's sum since the last reset, divided by `n` (steps or batches).
fn mean_losses(session: &Session, n: usize) -> Result<Vec<(String, f32)>> {
    Ok(session.losses()?.into_iter().map(|(name, sum)| (name, sum / n.max(1) as f32)).collect())
}

fn total(losses: &[(String, f32)]) -> f32 {
    losses.iter().map(|(_, v)| v).sum()
}

/// Train as `config` says, on `data` if given (an embedding program's own frames) or else on
/// `config.data`. With [`Start::Resume`], continue the run in `config.out` exactly where its
/// checkpoint left it. Every setting is checked before any work; a start that fails leaves the
/// folder as it was found; a failure later leaves the last checkpoint, and says so.
pub fn train(
    config: &TrainConfig,
    data: Option<Dataset>,
    device: DeviceChoice,
    start: Start,
    progress: &mut dyn Progress,
) -> Result<TrainOutcome> {
    config.validate()?;
    let run = RunDir::new(&config.out);
    match start {
        Start::New if run.holds_run() => {
            return Err(Error::invalid(format!(
                "{} holds a run already; --resume continues it, --force replaces it",
                config.out.display()
            )));
        }
        Start::Resume if !run.file(crate::run::CHECKPOINT).exists() => {
            return Err(Error::invalid(format!("{} holds no checkpoint to resume", config.out.display())));
        }
        _ => {}
    }
    let data = match data {
        Some(d) => d,
        None => {
            let (d, report) = data::load(&Source::parse(&config.data)?, &config.load)?;
            if let Some(s) = report.summary() {
                eprintln!("warning: {s}");
            }
            d
        }
    };
    if let Some(i) = data.labels.iter().position(|l| !l.is_finite()) {
        return Err(Error::invalid(format!("frame {} ({}) has the label {}", i, data.names[i], data.labels[i])));
    }
    let splits = Splits::of(&data, config.seed, config.split, &config.data)?;
    let b = config.batch_size;
    let steps = splits.train.len() / b;
    if steps == 0 {
        return Err(Error::invalid(format!(
            "{} training frames make no batch of {b}; lower --batch-size or use more data",
            splits.train.len()
        )));
    }
    let backend = device.open()?;
    config.precision.check(&backend)?;

    let created = !run.path.exists();
    run.create()?;
    let lock = match run.lock() {
        Ok(lock) => lock,
        Err(e) => {
            if created {
                let _ = std::fs::remove_dir(&run.path);
            }
            return Err(e);
        }
    };
    let mut saved_any = false;
    let result = run_training(config, &run, data, splits, backend, start, progress, &mut saved_any);
    if result.is_err() && !saved_any && start != Start::Resume {
        // A start that failed before its first checkpoint leaves nothing behind.
        let _ = run.clear();
        drop(lock);
        if created {
            let _ = std::fs::remove_dir_all(&run.path);
        }
    }
    result
}

/// The session's tensors beyond the network evaluation builds on `backbone` (a decoder, AdvBN's
/// twins): the model file lists them, so that evaluation can tell them from stray ones.
fn auxiliary_tensors(session: &Session, backbone: crate::nn::Backbone) -> Result<Vec<String>> {
    let inference = backbone.net(1, crate::nn::Objective::Regression, crate::ops::nn::loss::LossKind::L1, false)?;
    let names = &inference.graph.params;
    let params = session.built.graph.params.iter();
    Ok(params.filter(|(_, p)| names.by_name(&p.name).is_none()).map(|(_, p)| p.name.clone()).collect())
}

#[allow(clippy::too_many_arguments)]
fn run_training(
    config: &TrainConfig,
    run: &RunDir,
    data: Dataset,
    splits: Splits,
    backend: crate::ops::Backend,
    start: Start,
    progress: &mut dyn Progress,
    saved_any: &mut bool,
) -> Result<TrainOutcome> {
    run.remove_stale_temporaries()?;
    if start == Start::Replace && run.holds_run() {
        eprintln!("warning: --force: replacing the run in {}", run.path.display());
        run.clear()?;
    }
    if start != Start::Resume {
        // A board without a run is what a start killed before its first checkpoint left.
        run.clear_board()?;
    }
    let recipe = config.method.recipe();
    let b = config.batch_size;
    let adapter = backend.name();
    let adam = AdamConfig { lr: config.lr, ..AdamConfig::default() };
    let mut net = recipe.network(config, b)?;
    net.graph = net.graph.with_precision(config.precision);
    let mut session = Session::new(backend, net, config.seed, adam)?;
    let input = InputStage::new(&mut session, &data, b)?;
    recipe.compile(config, &mut session, &input)?;
    recipe.compile_validation(&mut session, &input)?;
    let gpu_storage_bytes = session.backend.gpu_storage_bytes();
    let backbone = recipe.backbone(config.model);
    let identity = crate::run::Identity { method: config.method.name().into(), model: config.model, backbone };
    let auxiliary = auxiliary_tensors(&session, backbone)?;

    let mut state = LoopState {
        epochs_done: 0,
        adam_step: 0,
        c: 0.0,
        best: f32::INFINITY,
        log: String::new(),
        recipe: String::new(),
    };
    if start == Start::Resume {
        state = LoopState::from_metadata(&run.load_checkpoint(&mut session)?, run)?;
        session.step = state.adam_step;
        // A log that lags its checkpoint (a crash or a failed write between the two) catches up.
        write_log(run, &state)?;
    } else {
        recipe.start(config, &mut session)?;
    }
    let frames = HashMap::from([
        ("train", splits.train.len()),
        ("validation", splits.validation.len()),
        ("test", splits.test.len()),
    ]);
    run.write_config(&ConfigFile {
        settings: config,
        backbone,
        adapter: &adapter,
        version: env!("CARGO_PKG_VERSION"),
        frames,
    })?;

    let mut board = board::Board::open(run)?;
    let mut schedule = config.schedule()?;
    let validation = padded_batches(&splits.validation, b);
    let mut logs = Vec::new();
    for epoch in state.epochs_done..config.total_epochs() {
        let stopped = |what: String, state: &LoopState| {
            Error::invalid(format!("training stopped in epoch {epoch}: {what}. {}", kept_on_disk(run, state)))
        };
        if epoch > 0 && epoch == recipe.selection_starts(config) {
            // The method's own phase starts: its best model is chosen among its epochs.
            state.best = f32::INFINITY;
        }
        let start = Instant::now();
        let order = recipe.epoch_order(config, &splits.train, epoch, &state.recipe);
        let steps = order.len() / b;
        progress.epoch_start(epoch, steps);
        schedule.hi = config.intensity_max.unwrap_or(state.c).max(schedule.lo);
        session.reset_losses()?;
        let mut checked = 0;
        for step in 0..steps {
            let words = schedule.words(epoch as u32, step as u32, b as u32);
            let stepped = crate::testhooks::step_fault(epoch, step)
                .and_then(|_| recipe.step(&mut session, &input, &order[step * b..(step + 1) * b], &words));
            stepped.map_err(|e| stopped(format!("step {step}: {e}"), &state))?;
            // The running losses, every few steps and at the end: for the progress bar, and to
            // stop at the first non-finite one.
            if (step + 1) % LOSS_EVERY == 0 || step + 1 == steps {
                let losses = mean_losses(&session, step + 1).map_err(|e| stopped(e.to_string(), &state))?;
                if let Some((name, v)) = losses.iter().find(|(_, v)| !v.is_finite()) {
                    let what = format!(
                        "the {name} loss became {v} between steps {checked} and {step} of {steps}; {}",
                        config.likely_culprit()
                    );
                    return Err(stopped(what, &state));
                }
                checked = step + 1;
                progress.step(step + 1, schedule.hi, Some(total(&losses)));
            } else {
                progress.step(step + 1, schedule.hi, None);
            }
        }
        let train_losses = mean_losses(&session, steps)?;
        let reconstructions = board::reconstructions(&session)?;
        let train_total = total(&train_losses);
        let end = methods::EpochEnd { config, run, session: &mut session, input: &input, train: &splits.train, epoch };
        recipe.epoch_end(end, &mut state.recipe).map_err(|e| stopped(e.to_string(), &state))?;
        // Validation: the losses on clean validation frames.
        session.reset_losses()?;
        for (indices, _) in &validation {
            input.set_batch(&mut session, indices)?;
            session.evaluate()?;
        }
        let val = total(&mean_losses(&session, validation.len())?);
        if !val.is_finite() {
            return Err(stopped(format!("the validation loss became {val}; {}", config.likely_culprit()), &state));
        }
        let (c_next, best, new_best) = config.curriculum_rule().step(state.c, state.best, val);
        if new_best {
            let values = session.parameters()?;
            let saved = run.save_model(&session.built.graph.params, &values, &identity, &auxiliary);
            saved.map_err(|e| stopped(e.to_string(), &state))?;
        }
        let seconds = start.elapsed().as_secs_f64();
        let log = EpochLog {
            epoch,
            train: train_losses,
            train_total,
            validation: val,
            c: schedule.hi,
            seconds,
            images_per_second: (steps * b) as f64 / seconds,
            new_best,
            loss_scale: session.loss_scale()?.map(|s| (s.scale, s.skipped)),
        };
        // What the files on disk hold until this epoch's checkpoint replaces them.
        let on_disk = state.clone();
        if state.log.is_empty() {
            state.log = log.header();
        }
        state.log += &log.csv();
        if recipe.uses_curriculum() {
            state.c = c_next;
        }
        state.best = best;
        state.epochs_done = epoch + 1;
        state.adam_step = session.step;
        // The checkpoint first, then the log row that refers to it: after a crash between the
        // two the log lags the checkpoint (which holds the log too) and never leads it.
        run.save_checkpoint(&session, &identity, state.to_metadata()).map_err(|e| stopped(e.to_string(), &on_disk))?;
        *saved_any = true;
        write_log(run, &state).map_err(|e| stopped(e.to_string(), &state))?;
        board.epoch(&log, reconstructions).map_err(|e| stopped(e.to_string(), &state))?;
        progress.epoch_end(&log);
        logs.push(log);
    }
    Ok(TrainOutcome { run_dir: run.path.clone(), epochs: logs, adapter, gpu_storage_bytes })
}

/// `log.csv` and `curves.png` from the loop state.
fn write_log(run: &RunDir, state: &LoopState) -> Result<()> {
    run.write_log(&state.log)?;
    match curves::render(&state.log) {
        Some(chart) => chart.save(&run.file(crate::run::CURVES)),
        None => Ok(()),
    }
}

/// What a stopped run leaves, as it is on disk.
fn kept_on_disk(run: &RunDir, state: &LoopState) -> String {
    if run.file(crate::run::CHECKPOINT).exists() {
        format!(
            "Kept in {}: the checkpoint after epoch {} (--resume continues from it) and the best weights in {}",
            run.path.display(),
            state.epochs_done.saturating_sub(1),
            crate::run::MODEL
        )
    } else {
        "No epoch had finished, so nothing was kept".to_string()
    }
}

/// The training indices in epoch `epoch`'s order (deterministic from the seed).
pub(crate) fn shuffled(indices: &[usize], seed: u64, epoch: usize) -> Vec<usize> {
    use rand::SeedableRng;
    use rand::seq::SliceRandom;
    let mut order = indices.to_vec();
    order
        .shuffle(&mut rand::rngs::StdRng::seed_from_u64(seed ^ (epoch as u64 + 1).wrapping_mul(0x2545_F491_4F6C_DD1D)));
    order
}
