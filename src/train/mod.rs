//! Training: one recipe per method (`methods/`), the curriculum, the loop, and exact resume
//! through the run folder ([`crate::run`]).

mod board;
mod config;
mod curves;
mod imported;
mod methods;

use std::collections::HashMap;
use std::path::PathBuf;
use std::time::Instant;

use serde::Serialize;

use crate::data::{self, Dataset, Source, Splits, padded_batches};
use crate::device::DeviceChoice;
use crate::error::{Error, Result};
use crate::input::InputStage;
use crate::models::Session;
use crate::ops::nn::adam::AdamConfig;
use crate::run::{FolderState, RunDir};
pub use config::{
    DEFAULT_BALANCE_REPEAT, DEFAULT_LAMBDA_THROTTLE, Preset, RESUMABLE_SETTINGS, RegressionLoss, Section, Start,
    TrainConfig,
};
pub use methods::{
    AdvBnSettings, AugMixSettings, EpochEnd, Epochs, Facts, Images, JointSettings, METHODS, Method, MethodState,
    NoState, Plan, Plans, Recipe, ShenSettings, Step, run_step,
};

/// Everything `config.json` holds: the settings, then facts about the run.
#[derive(Serialize)]
struct ConfigFile<'a> {
    #[serde(flatten)]
    settings: &'a TrainConfig,
    /// The model's layers, for every reader of the run (evaluation builds them).
    backbone: crate::models::Backbone,
    adapter: &'a str,
    version: &'static str,
    frames: std::collections::BTreeMap<&'static str, usize>,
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
            Error::bad_file(run.file(crate::run::CHECKPOINT), format!("no valid {k} in the loop state; cannot resume"))
        };
        let mut unknown: Vec<&str> = meta.keys().map(String::as_str).filter(|k| !LoopState::KEYS.contains(k)).collect();
        if !unknown.is_empty() {
            unknown.sort();
            let what = format!("unknown loop state key(s) {}; cannot resume", unknown.join(", "));
            return Err(Error::bad_file(run.file(crate::run::CHECKPOINT), what));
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
    let start = effective_start(config, &run, start)?;
    let (config, source) = config.reading_model(&run, start)?;
    let config = &config;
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
        let message = format!("frame {} ({}) has the label {}", i, data.names[i], data.labels[i]);
        return Err(Error::data(&data.names[i], None, message));
    }
    if config.speed_input && data.speed.is_none() {
        let message = format!("--speed-input: {} records no speed (a Udacity log's speed column does)", config.data);
        return Err(Error::setting("--speed-input", message));
    }
    if config.throttle() && data.throttle.is_none() {
        return Err(Error::setting(
            "--outputs",
            format!(
                "--outputs steering,throttle: {} records no throttle (Udacity logs, DonkeyCar tubs, a CSV index with a \
                 throttle column and the synthetic scenes do)",
                config.data
            ),
        ));
    }
    let splits = Splits::of(&data, config.seed, config.split, &config.data)?;
    let b = config.batch_size;
    let steps = splits.train.len() / b;
    if steps == 0 {
        return Err(Error::setting(
            "--batch-size",
            format!("{} training frames make no batch of {b}; lower --batch-size or use more data", splits.train.len()),
        ));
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
    let result = run_training(config, &run, data, splits, backend, start, source.as_deref(), progress, &mut saved_any);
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

/// How a run starts in `run`'s folder, from what was asked and what the folder holds: a new run
/// only where none is (and nothing else: a folder of someone's files is refused, and nothing in
/// it deleted); a resume where no epoch finished starts the run from its beginning (a run killed
/// in its first epoch), and one where no run is starts it (a requeue loop always passes
/// `--resume`); each says so. A resume keeps the run's own settings.
fn effective_start(config: &TrainConfig, run: &RunDir, asked: Start) -> Result<Start> {
    let out = config.out.display();
    Ok(match (asked, run.state()?) {
        (_, FolderState::Foreign(names)) => return Err(FolderState::refusal(&config.out, &names)),
        (Start::New, FolderState::Run { checkpoint }) => {
            let resume = if checkpoint { "" } else { " (from its beginning: none of its epochs finished)" };
            let message = format!("{out} holds a run already; --resume continues it{resume}, --force replaces it");
            return Err(Error::run_folder(&config.out, message));
        }
        (Start::New, FolderState::Free) => Start::New,
        (Start::Resume, FolderState::Free) => {
            eprintln!("note: {out} holds no run yet; --resume starts it there");
            Start::New
        }
        (Start::Resume, FolderState::Run { checkpoint }) => {
            check_resumed_settings(config, run)?;
            if checkpoint {
                Start::Resume
            } else {
                eprintln!(
                    "note: the run in {out} stopped before its first checkpoint; --resume starts it again from its beginning"
                );
                Start::Replace
            }
        }
        (Start::Replace, FolderState::Run { .. }) => {
            eprintln!("warning: --force: replacing the run in {out}");
            Start::Replace
        }
        (Start::Replace, FolderState::Free) => Start::New,
    })
}

/// A resume continues the run's own settings (see `TrainConfig::for_resume`): any other that
/// `config` changes is refused, each one named.
fn check_resumed_settings(config: &TrainConfig, run: &RunDir) -> Result<()> {
    let saved: TrainConfig = run.read_config()?;
    let differ: Vec<String> = config
        .fixed_differences(&saved)?
        .into_iter()
        .map(|(flag, want, have)| format!("{flag} {want} (the run has {have})"))
        .collect();
    if differ.is_empty() {
        return Ok(());
    }
    let message = format!("a resume of {} would change {}", config.out.display(), differ.join(", "));
    Err(Error::setting("--resume", message))
}

/// The session's tensors beyond the network evaluation builds on `backbone` (a decoder, AdvBN's
/// twins): the model file lists them, so that evaluation can tell them from stray ones.
fn auxiliary_tensors(
    session: &Session,
    backbone: crate::models::Backbone,
    config: &TrainConfig,
) -> Result<Vec<String>> {
    let inference = backbone.inference_net(1, config.throttle(), config.speed_input)?;
    let names = &inference.graph.params;
    let params = session.built.graph.params.iter();
    Ok(params.filter(|(_, p)| names.by_name(&p.name).is_none()).map(|(_, p)| p.name.clone()).collect())
}

/// The imported model's weights into `session`'s network; its other parameters (a decoder)
/// keep their initial values.
fn start_from_imported(imported: &crate::models::Imported, session: &mut Session) -> Result<()> {
    let params = &session.built.graph.params;
    let given = imported.net.values(params)?;
    let mut values = session.parameters()?;
    for (_, p) in params.iter().filter(|(_, p)| imported.net.has_param(&p.name)) {
        values[p.offset..p.offset + p.len].copy_from_slice(&given[p.offset..p.offset + p.len]);
    }
    session.set_parameters(&values)
}

#[allow(clippy::too_many_arguments)]
fn run_training(
    config: &TrainConfig,
    run: &RunDir,
    data: Dataset,
    splits: Splits,
    backend: crate::ops::Backend,
    start: Start,
    source: Option<&[u8]>,
    progress: &mut dyn Progress,
    saved_any: &mut bool,
) -> Result<TrainOutcome> {
    run.remove_stale_temporaries()?;
    if start == Start::Replace {
        run.clear()?;
    }
    if start != Start::Resume {
        // A board without a run is what a start killed before its first checkpoint left.
        run.clear_board()?;
    }
    let (recipe, plans) = (config.method.recipe(), config.method.plans());
    let b = config.batch_size;
    let adapter = backend.name();
    let adam = AdamConfig { lr: config.lr, ..AdamConfig::default() };
    let mut net = recipe.network(config, b)?;
    if config.throttle() {
        net = net.with_throttle(config.lambda_throttle, config.speed_input)?;
    }
    net.graph = net.graph.with_precision(config.precision);
    let mut session = Session::new(backend, net, config.seed, adam)?;
    let input = InputStage::new(&mut session, &data, b)?;
    recipe.compile(config, &mut session, &input)?;
    recipe.compile_validation(&mut session, &input)?;
    let gpu_storage_bytes = session.backend.gpu_storage_bytes();
    let backbone = recipe.backbone(config)?;
    let identity = crate::run::Identity { method: config.method.name().into(), model: config.model, backbone };
    let auxiliary = auxiliary_tensors(&session, backbone, config)?;

    let mut state = LoopState {
        epochs_done: 0,
        adam_step: 0,
        c: 0.0,
        best: f32::INFINITY,
        log: String::new(),
        recipe: plans.new_state(),
    };
    if start == Start::Resume {
        state = LoopState::from_metadata(&run.load_checkpoint(&mut session)?, run)?;
        plans.check_state(&state.recipe).map_err(|e| Error::bad_file(run.file(crate::run::CHECKPOINT), e))?;
        session.step = state.adam_step;
        // A log that lags its checkpoint (a crash or a failed write between the two) catches up.
        write_log(run, &state)?;
    } else {
        recipe.start(config, &mut session)?;
        if let Some(imported) = backbone.imported()? {
            start_from_imported(&imported, &mut session)?;
        }
    }
    let frames = std::collections::BTreeMap::from([
        ("train", splits.train.len()),
        ("validation", splits.validation.len()),
        ("test", splits.test.len()),
    ]);
    if let Some(bytes) = source {
        crate::fsutil::write_atomic(&run.file(crate::run::SOURCE_ONNX), bytes)?;
    }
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
        let stopped_at = |step: Option<usize>, cause: Error, state: &LoopState| Error::Stopped {
            epoch,
            step,
            kept: kept_on_disk(run, state),
            cause: Box::new(cause),
        };
        let stopped = |cause: Error, state: &LoopState| stopped_at(None, cause, state);
        if epoch > 0 && epoch == recipe.epochs(config).selection_starts {
            // The method's own phase starts: its best model is chosen among its epochs.
            state.best = f32::INFINITY;
        }
        let start = Instant::now();
        let frames = match config.balance {
            Some(bins) => std::borrow::Cow::Owned(data::balance::balanced(
                &splits.train,
                &input.labels,
                bins,
                config.balance_repeat,
                config.seed,
                epoch,
            )),
            None => std::borrow::Cow::Borrowed(&splits.train[..]),
        };
        let plan = plans.plan(config, &frames, epoch, &state.recipe)?;
        let steps = plan.steps.len();
        progress.epoch_start(epoch, steps);
        schedule.hi = config.intensity_max.unwrap_or(state.c).max(schedule.lo);
        session.reset_losses()?;
        let mut checked = 0;
        for step in 0..steps {
            let words = schedule.words(epoch as u32, step as u32, b as u32);
            let mirrored = crate::input::mirrored(config.flip, config.seed, epoch, step, plan.steps[step].frames.len());
            let stepped = crate::testhooks::step_fault(epoch, step)
                .and_then(|_| methods::run_step(&mut session, &input, &plan.steps[step], &words, &mirrored));
            stepped.map_err(|e| stopped_at(Some(step), e, &state))?;
            // The running losses, every few steps and at the end: for the progress bar, and to
            // stop at the first non-finite one.
            if (step + 1) % LOSS_EVERY == 0 || step + 1 == steps {
                let losses = mean_losses(&session, step + 1).map_err(|e| stopped(e, &state))?;
                if let Some((name, v)) = losses.iter().find(|(_, v)| !v.is_finite()) {
                    let what = format!(
                        "the {name} loss became {v} between steps {checked} and {step} of {steps}; {}",
                        config.likely_culprit()
                    );
                    return Err(stopped(Error::Diverged(what), &state));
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
        plans.epoch_end(end, &mut state.recipe).map_err(|e| stopped(e, &state))?;
        // Validation: the losses on clean validation frames.
        session.reset_losses()?;
        for (indices, _) in &validation {
            input.set_batch(&mut session, indices)?;
            session.evaluate()?;
        }
        let val = total(&mean_losses(&session, validation.len())?);
        if !val.is_finite() {
            let what = format!("the validation loss became {val}; {}", config.likely_culprit());
            return Err(stopped(Error::Diverged(what), &state));
        }
        let (c_next, best, new_best) = config.curriculum_rule().step(state.c, state.best, val);
        if new_best {
            let values = session.parameters()?;
            let saved = run.save_model(&session.built.graph.params, &values, &identity, &auxiliary);
            saved.map_err(|e| stopped(e, &state))?;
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
        if recipe.facts().curriculum {
            state.c = c_next;
        }
        state.best = best;
        state.epochs_done = epoch + 1;
        state.adam_step = session.step;
        // The checkpoint first, then the log row that refers to it: after a crash between the
        // two the log lags the checkpoint (which holds the log too) and never leads it.
        run.save_checkpoint(&session, &identity, state.to_metadata()).map_err(|e| stopped(e, &on_disk))?;
        *saved_any = true;
        write_log(run, &state).map_err(|e| stopped(e, &state))?;
        board.epoch(&log, reconstructions).map_err(|e| stopped(e, &state))?;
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

/// `items` (training frames, or a method's images of them) in epoch `epoch`'s order,
/// deterministic from the seed (the permutation depends on the count alone, not on the items).
pub(crate) fn shuffled<T: Clone>(items: &[T], seed: u64, epoch: usize) -> Vec<T> {
    use rand::SeedableRng;
    use rand::seq::SliceRandom;
    let mut order = items.to_vec();
    order
        .shuffle(&mut rand::rngs::StdRng::seed_from_u64(seed ^ (epoch as u64 + 1).wrapping_mul(0x2545_F491_4F6C_DD1D)));
    order
}
