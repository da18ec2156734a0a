//! `autojoin compare`: every method trained the same way (data, split, epochs, batch, lr, seed)
//! into a folder of its own, each evaluated on the same test frames and suites, and one table
//! of them all (the paper's main table) with each method's time per epoch.
//!
//! Rerunning picks up where it stopped: a finished run is not trained again, a run cut off is
//! resumed from its checkpoint, and an evaluation of the same model on the same request is read
//! back instead of repeated. A folder holding a run trained with other settings is refused,
//! never overwritten.

pub mod ablate;
mod report;
pub mod stats;

use std::path::{Path, PathBuf};

use crate::device::DeviceChoice;
use crate::error::{Error, Result};
use crate::eval::{self, EvalRequest, Report, Suite};
use crate::run::{self, RunDir};
use crate::train::{self, Method, Start, TrainConfig};
pub use report::{render_chart, render_csv, render_markdown};
pub use stats::{Estimate, Paired};

/// What to compare: methods (or run folders) and the settings they share.
#[derive(Clone, Debug)]
pub struct CompareConfig {
    /// Methods to train and compare, comma-separated.
    pub methods: Vec<Method>,
    /// Compare these run folders (each finished by `autojoin train`) instead of training.
    pub runs: Vec<PathBuf>,
    pub shared: Shared,
}

/// The settings every run of a comparison (or ablation) shares. Training settings left out take
/// `autojoin train`'s defaults (or the preset's).
#[derive(Clone, Debug)]
pub struct Shared {
    /// The data source every run trains on (train's default): see `train --data`.
    pub data: Option<String>,
    /// How the source's files are read.
    pub load: crate::data::LoadOptions,
    /// Epochs every run trains (train's default).
    pub epochs: Option<usize>,
    /// Images per batch (train's default).
    pub batch_size: Option<usize>,
    /// Adam's learning rate (train's default).
    pub lr: Option<f32>,
    /// Seed of every run (train's default).
    pub seed: Option<u64>,
    /// Train every row once per seed, into `DIR/<name>-seed<S>/`, and table each method's mean
    /// over them with its standard error (empty: one run of `seed`).
    pub seeds: Vec<u64>,
    /// The backbone every run trains.
    pub model: crate::models::Model,
    /// Comma-separated: clean, single, combined, unseen, rain, lighting, fgsm, pgd.
    pub suites: String,
    /// At most this many test frames per evaluation (default: the whole test split).
    pub limit: Option<usize>,
    /// Start every run from a named set of settings (those given here still win).
    pub preset: Option<train::Preset>,
    /// One regression loss for every run (default: each method's own, MSE for the baselines
    /// from Shen et al.'s code base, L1 otherwise).
    pub loss: Option<train::RegressionLoss>,
    /// How every run stores activations (see `train --precision`).
    pub precision: crate::graph::Precision,
    /// Where each run (`DIR/<name>/`) and the comparison files go.
    pub out: PathBuf,
}

impl Default for CompareConfig {
    /// Standard, FSRI and AutoJoin, trained alike.
    fn default() -> Self {
        let methods = ["standard", "fsri", "autojoin"].map(|m| Method::parse(m).expect("registered"));
        CompareConfig { methods: methods.to_vec(), runs: Vec::new(), shared: Shared::default() }
    }
}

impl Default for Shared {
    /// `train`'s settings, the default suites over the whole test split, into `runs/compare`.
    fn default() -> Self {
        Shared {
            data: None,
            load: crate::data::LoadOptions::default(),
            epochs: None,
            batch_size: None,
            lr: None,
            seed: None,
            seeds: Vec::new(),
            model: crate::models::Model::Pilotnet,
            suites: Suite::DEFAULT.to_string(),
            limit: None,
            preset: None,
            loss: None,
            precision: crate::graph::Precision::F32,
            out: PathBuf::from("runs/compare"),
        }
    }
}

/// One row to train: its name in the table, and its settings (`out` its folder).
#[derive(Clone, Debug)]
pub struct Variant {
    pub name: String,
    pub config: TrainConfig,
}

/// The least loss of MA (points) under a category for which the gap closed is reported.
pub const MIN_GAP: f64 = 1.0;

/// The comparison files in `--out`.
pub const COMPARISON_FILES: [&str; 4] = ["comparison.md", "comparison.json", "comparison.csv", "comparison.png"];
/// A method's evaluation, kept beside its run to be read back by the next `compare`.
const EVALUATION: &str = "compare-evaluation.json";

/// One run's line of the table (a method's, or with seeds one seed's of it).
#[derive(Clone, Debug)]
pub struct Row {
    pub name: String,
    /// The seed of a comparison over seeds (rows of one name are one method's seeds).
    pub seed: Option<u64>,
    pub report: Report,
    /// Epochs the run trained.
    pub epochs: usize,
    /// Median seconds and images/s of its epochs (the first, which compiles every pipeline, left
    /// out when there are others).
    pub seconds_per_epoch: Option<f64>,
    pub images_per_second: Option<f64>,
}

#[derive(Clone, Debug)]
pub struct Comparison {
    pub rows: Vec<Row>,
    pub suites: Vec<Suite>,
}

impl Comparison {
    /// Share of Standard's loss under `suite` that row `row` wins back:
    /// (MA_row(K) - MA_standard(K)) / (MA_standard(clean) - MA_standard(K)); `None` without a
    /// Standard row, for the clean category, or when Standard loses less than `MIN_GAP` there
    /// (a ratio of small differences says nothing). Over seeds, against Standard's run of the
    /// row's seed.
    pub fn gap_closed(&self, row: &Row, suite: Suite) -> Option<f64> {
        let standard = self.rows.iter().find(|r| r.report.method == "standard" && r.seed == row.seed)?;
        let (clean, _) = standard.report.category(Suite::Clean)?;
        let (base, _) = standard.report.category(suite)?;
        let (ma, _) = row.report.category(suite)?;
        let gap = clean - base;
        (suite != Suite::Clean && gap >= MIN_GAP).then(|| (ma - base) / gap)
    }

    /// The rows by name, in the table's order: each method with its runs over the seeds.
    pub fn groups(&self) -> Vec<Group<'_>> {
        let mut groups: Vec<Group> = Vec::new();
        for row in &self.rows {
            match groups.iter_mut().find(|g| g.name == row.name) {
                Some(g) => g.rows.push(row),
                None => groups.push(Group { name: &row.name, rows: vec![row] }),
            }
        }
        groups
    }

    /// A method's (MA, MAE) under `suite` over its seeds.
    pub fn category(&self, group: &Group, suite: Suite) -> Option<(Estimate, Estimate)> {
        let values: Vec<(f64, f64)> = group.rows.iter().map(|r| r.report.category(suite)).collect::<Option<_>>()?;
        let (ma, mae): (Vec<f64>, Vec<f64>) = values.into_iter().unzip();
        Some((Estimate::of(&ma)?, Estimate::of(&mae)?))
    }

    /// A method's gap closed under `suite` over its seeds (each against Standard's of that seed).
    pub fn gap(&self, group: &Group, suite: Suite) -> Option<Estimate> {
        let gaps: Vec<f64> = group.rows.iter().map(|r| self.gap_closed(r, suite)).collect::<Option<_>>()?;
        Estimate::of(&gaps)
    }

    /// Method `a`'s MA under `suite` against `b`'s on the same test frames, over the seeds both
    /// ran (None where a report kept no per-frame errors or their cases differ).
    pub fn paired(&self, a: &Group, b: &Group, suite: Suite) -> Option<Paired> {
        fn errors(row: &Row, suite: Suite) -> Option<Vec<(&str, &[f32])>> {
            let cases = row.report.cases.iter().filter(|c| c.suite == suite);
            cases.map(|c| Some((c.name.as_str(), c.errors.as_deref()?))).collect()
        }
        let (mut side_a, mut side_b) = (Vec::new(), Vec::new());
        for ra in &a.rows {
            let Some(rb) = b.rows.iter().find(|rb| rb.seed == ra.seed) else { continue };
            let (ea, eb) = (errors(ra, suite)?, errors(rb, suite)?);
            if ea.iter().map(|(n, _)| n).ne(eb.iter().map(|(n, _)| n)) {
                return None;
            }
            side_a.push(ea.into_iter().map(|(_, e)| e).collect::<Vec<_>>());
            side_b.push(eb.into_iter().map(|(_, e)| e).collect::<Vec<_>>());
        }
        Paired::of(&side_a, &side_b)
    }

    pub fn to_json(&self) -> serde_json::Value {
        let rows: Vec<serde_json::Value> = self
            .rows
            .iter()
            .map(|r| {
                let categories: serde_json::Map<String, serde_json::Value> = self
                    .suites
                    .iter()
                    .filter_map(|&s| {
                        let (ma, mae) = r.report.category(s)?;
                        let gap = self.gap_closed(r, s);
                        let within = r.report.within(s);
                        let figures = serde_json::json!({"ma": ma, "mae": mae, "gap_closed": gap, "within": within});
                        Some((s.name().to_string(), figures))
                    })
                    .collect();
                serde_json::json!({
                    "name": r.name,
                    "seed": r.seed,
                    "method": r.report.method,
                    "run": r.report.run.display().to_string(),
                    "test_frames": r.report.frames,
                    "epochs": r.epochs,
                    "seconds_per_epoch": r.seconds_per_epoch,
                    "images_per_second": r.images_per_second,
                    "categories": categories,
                })
            })
            .collect();
        let estimate = |e: Option<Estimate>| e.map(|e| serde_json::json!({"mean": e.mean, "se": e.se, "n": e.n}));
        let methods: Vec<serde_json::Value> = self
            .groups()
            .iter()
            .map(|g| {
                let categories: serde_json::Map<String, serde_json::Value> = self
                    .suites
                    .iter()
                    .filter_map(|&s| {
                        let (ma, mae) = self.category(g, s)?;
                        let figures = serde_json::json!({
                            "ma": estimate(Some(ma)), "mae": estimate(Some(mae)), "gap_closed": estimate(self.gap(g, s))
                        });
                        Some((s.name().to_string(), figures))
                    })
                    .collect();
                let seeds: Vec<Option<u64>> = g.rows.iter().map(|r| r.seed).collect();
                serde_json::json!({
                    "name": g.name, "seeds": seeds, "seconds_per_epoch": g.seconds_per_epoch(), "categories": categories
                })
            })
            .collect();
        serde_json::json!({
            "suites": self.suites.iter().map(|s| s.name()).collect::<Vec<_>>(),
            "rows": rows,
            "methods": methods,
        })
    }
}

/// The rows of one name: a method's runs, one per seed.
#[derive(Clone, Debug)]
pub struct Group<'a> {
    pub name: &'a str,
    pub rows: Vec<&'a Row>,
}

impl Group<'_> {
    /// The median of its runs' median seconds per epoch.
    pub fn seconds_per_epoch(&self) -> Option<f64> {
        median(self.rows.iter().filter_map(|r| r.seconds_per_epoch).collect())
    }

    pub fn images_per_second(&self) -> Option<f64> {
        median(self.rows.iter().filter_map(|r| r.images_per_second).collect())
    }
}

fn median(mut v: Vec<f64>) -> Option<f64> {
    v.sort_by(f64::total_cmp);
    (!v.is_empty()).then(|| v[v.len() / 2])
}

/// Where `compare` reports what it is doing.
pub trait Progress: train::Progress {
    /// Method `k` of `n` starts `what` (training, resuming, evaluating, or reading back).
    fn stage(&mut self, _k: usize, _n: usize, _method: &str, _what: &str) {}
    /// Evaluation case `k` of `n` starts.
    fn case(&mut self, _k: usize, _n: usize, _name: &str) {}
}

impl Progress for train::Quiet {}

/// What a method's folder needs before its evaluation.
enum Plan {
    Train(Box<TrainConfig>, Start),
    Finished,
}

impl Shared {
    /// The settings every run shares: `train`'s defaults, the preset's over them, then those
    /// given here.
    fn base(&self) -> TrainConfig {
        let d = self.preset.map_or_else(TrainConfig::default, |p| p.apply(&TrainConfig::default(), &[]));
        TrainConfig {
            data: self.data.clone().unwrap_or(d.data.clone()),
            epochs: self.epochs.unwrap_or(d.epochs),
            batch_size: self.batch_size.unwrap_or(d.batch_size),
            lr: self.lr.unwrap_or(d.lr),
            seed: self.seed.unwrap_or(d.seed),
            model: self.model,
            load: self.load.clone(),
            loss: self.loss,
            precision: self.precision,
            ..d
        }
    }

    /// The batch size every run trains with.
    pub fn batch_size(&self) -> usize {
        self.base().batch_size
    }

    /// The training settings of `method`'s run in `DIR/<folder>/`.
    /// Every method trains the same number of epochs, spread over its own schedule (Shen et al.'s
    /// rounds, AdvBN's two phases).
    pub fn train_config(&self, method: Method, folder: &str) -> TrainConfig {
        let mut config = TrainConfig { method, out: self.out.join(folder), ..self.base() };
        let epochs = config.epochs;
        method.recipe().fit_epochs(&mut config, epochs);
        config
    }

    fn request(&self) -> Result<EvalRequest> {
        if self.limit == Some(0) {
            return Err(Error::setting("--limit", "--limit must be positive"));
        }
        Ok(EvalRequest { suites: Suite::parse_list(&self.suites)?, limit: self.limit, ..Default::default() })
    }
}

/// Refuse a comparison folder that holds anything but a comparison's own: its files, its rows'
/// folders, other runs (a run folder is its `config.json`'s), and its lock and temporary files.
/// Nothing of anyone else's is written over or deleted.
fn check_comparison_folder(out: &std::path::Path, rows: &[&PathBuf]) -> Result<()> {
    let Ok(entries) = std::fs::read_dir(out) else {
        return Ok(());
    };
    let mut foreign: Vec<String> = entries
        .flatten()
        .filter(|entry| {
            let name = entry.file_name().to_string_lossy().into_owned();
            let ours =
                COMPARISON_FILES.contains(&name.as_str()) || name == run::LOCK || crate::fsutil::is_temporary(&name);
            let row = rows.iter().any(|dir| dir.as_path() == entry.path());
            let a_run = entry.path().join(run::CONFIG).is_file();
            !(ours || row || a_run)
        })
        .map(|entry| entry.file_name().to_string_lossy().into_owned())
        .collect();
    if foreign.is_empty() {
        return Ok(());
    }
    foreign.sort();
    let message = format!(
        "{} holds {}, which is not a comparison's (its tables, its runs' folders); choose another --out",
        out.display(),
        run::listing(&foreign)
    );
    Err(Error::run_folder(out, message))
}

/// Epochs `log.csv` records (0 without one).
fn logged_epochs(run: &RunDir) -> usize {
    std::fs::read_to_string(run.file(run::LOG)).map_or(0, |t| t.lines().skip(1).filter(|l| !l.is_empty()).count())
}

/// What `config`'s folder holds and what it needs: refused when it holds a run of other settings.
fn plan(config: &TrainConfig) -> Result<Plan> {
    config.validate()?;
    let run = RunDir::new(&config.out);
    if !run.file(run::CHECKPOINT).exists() {
        // No epoch finished there: nothing to keep (and a folder of someone's files is refused).
        let start = if run.state()? == run::FolderState::Free { Start::New } else { Start::Replace };
        return Ok(Plan::Train(Box::new(config.clone()), start));
    }
    let saved: TrainConfig = run.read_config()?;
    let differ: Vec<String> = saved
        .fixed_differences(config)?
        .into_iter()
        .map(|(flag, have, want)| format!("{flag} {have} (the comparison asks {want})"))
        .collect();
    if !differ.is_empty() {
        return Err(Error::run_folder(
            &config.out,
            format!(
                "{} holds a run trained with {}; give compare another --out, or remove that folder",
                config.out.display(),
                differ.join(", ")
            ),
        ));
    }
    if logged_epochs(&run) >= config.total_epochs() && run.file(run::MODEL).exists() {
        return Ok(Plan::Finished);
    }
    Ok(Plan::Train(Box::new(saved.with_settings_of(config, &train::RESUMABLE_SETTINGS)?), Start::Resume))
}

/// The median of the run's epoch seconds and images/s (epoch 0 left out when there are more).
fn epoch_times(run: &RunDir) -> (Option<f64>, Option<f64>) {
    let Ok(text) = std::fs::read_to_string(run.file(run::LOG)) else { return (None, None) };
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().unwrap_or("").split(',').collect();
    let column = |name: &str| header.iter().position(|h| *h == name);
    let rows: Vec<Vec<&str>> = lines.filter(|l| !l.is_empty()).map(|l| l.split(',').collect()).collect();
    let of = |name: &str| -> Option<f64> {
        let c = column(name)?;
        median(rows.iter().skip(usize::from(rows.len() > 1)).filter_map(|r| r.get(c)?.parse().ok()).collect())
    };
    (of("seconds"), of("images_per_s"))
}

/// The model file's size and modification time: an evaluation read back must be of this model.
fn model_stamp(run: &RunDir) -> Result<String> {
    let path = run.file(run::MODEL);
    let meta = std::fs::metadata(&path).map_err(|e| Error::io(&path, e))?;
    let modified = meta.modified().ok().and_then(|t| t.duration_since(std::time::UNIX_EPOCH).ok());
    Ok(format!("{} bytes, modified {:?}", meta.len(), modified.map(|d| d.as_nanos())))
}

/// The run's evaluation under `request`: read back when the same model was evaluated on the same
/// request, else evaluated (and kept, with the run's usual reports).
fn evaluation(
    run: &Path,
    request: &EvalRequest,
    device: DeviceChoice,
    progress: &mut dyn Progress,
) -> Result<(Report, bool)> {
    let dir = RunDir::new(run);
    // `errors`: kept evaluations hold each frame's error (older ones, without, are redone).
    let key = serde_json::json!({
        "suites": request.suites.iter().map(|s| s.name()).collect::<Vec<_>>(),
        "limit": request.limit,
        "model": model_stamp(&dir)?,
        "errors": true,
    });
    let kept = dir.file(EVALUATION);
    if let Ok(v) = crate::fsutil::read_json::<serde_json::Value>(&kept)
        && v.get("request") == Some(&key)
        && let Some(report) = v.get("report").and_then(|r| Report::from_json(r).ok())
    {
        // What a killed writer of the folder left (its lock, a temporary file) goes; a live
        // writer's folder is refused, as `eval` refuses it.
        let lock = dir.lock()?;
        dir.remove_stale_temporaries()?;
        drop(lock);
        return Ok((report, true));
    }
    let report = eval::evaluate(run, request.clone(), device, &mut |k, n, name| progress.case(k, n, name))?;
    let text = serde_json::to_string(&serde_json::json!({ "request": key, "report": report.to_json_with_errors() }))
        .expect("reports serialise");
    eval::write_reports_with(&report, &[(&kept, text.as_bytes())])?;
    // The table is made from the report as it is kept (JSON text, parsed back), so a rerun that
    // reads it gives the same figures to the last digit.
    let kept_json: serde_json::Value = serde_json::from_str(&text).map_err(|e| Error::invalid(e.to_string()))?;
    Ok((Report::from_json(&kept_json["report"])?, false))
}

/// Train (or resume) every method's run, evaluate each, and write the comparison files into
/// `config.shared.out`. With `config.runs`, compare those runs instead. Every setting and every
/// folder is checked before any training starts.
pub fn run(config: &CompareConfig, device: DeviceChoice, progress: &mut dyn Progress) -> Result<Comparison> {
    if !config.runs.is_empty() {
        if !config.shared.seeds.is_empty() {
            return Err(Error::setting("--seeds", "--seeds trains each method per seed; with --runs, list every run"));
        }
        let mut rows = Vec::new();
        for dir in &config.runs {
            let run = RunDir::new(dir);
            if !run.file(run::MODEL).exists() {
                return Err(Error::setting("--runs", format!("--runs: {} holds no trained model", dir.display())));
            }
            let method = run.settings()?.method;
            let name = if rows.iter().any(|(n, _, _, _)| *n == method) { dir.display().to_string() } else { method };
            rows.push((name, None, dir.clone(), None));
        }
        return run_rows(&config.shared, rows, device, progress);
    }
    if config.methods.is_empty() {
        return Err(Error::setting("--methods", "--methods names no method"));
    }
    let mut variants = Vec::new();
    for (i, &m) in config.methods.iter().enumerate() {
        if config.methods[..i].contains(&m) {
            return Err(Error::setting("--methods", format!("--methods names {} twice", m.name())));
        }
        variants.push(Variant { name: m.name().to_string(), config: config.shared.train_config(m, m.name()) });
    }
    run_variants(&config.shared, variants, device, progress)
}

/// As [`run()`] for rows of any settings (an ablation's variants), each trained into its own
/// `config.out`.
pub fn run_variants(
    shared: &Shared,
    variants: Vec<Variant>,
    device: DeviceChoice,
    progress: &mut dyn Progress,
) -> Result<Comparison> {
    let mut rows = Vec::with_capacity(variants.len());
    for (v, seed) in seeded(shared, variants)? {
        let plan = plan(&v.config)?;
        rows.push((v.name, seed, v.config.out.clone(), Some(plan)));
    }
    run_rows(shared, rows, device, progress)
}

/// Each variant once per seed of `shared.seeds`, into its folder's name with `-seed<S>`; or
/// once as it is, without them.
fn seeded(shared: &Shared, variants: Vec<Variant>) -> Result<Vec<(Variant, Option<u64>)>> {
    let seeds = &shared.seeds;
    if seeds.is_empty() {
        return Ok(variants.into_iter().map(|v| (v, None)).collect());
    }
    if shared.seed.is_some() {
        return Err(Error::setting("--seeds", "--seeds and --seed both name the runs' seeds: give one"));
    }
    if let Some((_, s)) = seeds.iter().enumerate().find(|(i, s)| seeds[..*i].contains(s)) {
        return Err(Error::setting("--seeds", format!("--seeds names {s} twice; give each seed once")));
    }
    let mut out = Vec::new();
    for v in variants {
        for &seed in seeds {
            let mut config = v.config.clone();
            config.seed = seed;
            let folder = config.out.file_name().map_or("run".into(), |f| f.to_string_lossy().into_owned());
            config.out = config.out.with_file_name(format!("{folder}-seed{seed}"));
            out.push((Variant { name: v.name.clone(), config }, Some(seed)));
        }
    }
    Ok(out)
}

/// Train what each row's plan says, evaluate every row alike, and write the comparison.
fn run_rows(
    shared: &Shared,
    rows_to_do: Vec<(String, Option<u64>, PathBuf, Option<Plan>)>,
    device: DeviceChoice,
    progress: &mut dyn Progress,
) -> Result<Comparison> {
    let request = shared.request()?;
    request.attacks.validate()?;
    crate::fsutil::check_writable_folder(&shared.out)?;
    let dirs: Vec<&PathBuf> = rows_to_do.iter().map(|(_, _, dir, _)| dir).collect();
    check_comparison_folder(&shared.out, &dirs)?;
    if shared.precision == crate::graph::Precision::F16 {
        // Refused here rather than at the first run's start, before any folder exists.
        shared.precision.check(&device.open()?)?;
    }
    std::fs::create_dir_all(&shared.out).map_err(|e| Error::io(&shared.out, e))?;
    // One comparison at a time writes the folder's table, and what a killed one left half-written
    // goes (each run below has its own lock).
    let folder = RunDir::new(&shared.out);
    let _lock = folder.lock()?;
    folder.remove_stale_temporaries()?;
    let n = rows_to_do.len();
    let mut rows = Vec::with_capacity(n);
    for (k, (name, seed, dir, plan)) in rows_to_do.into_iter().enumerate() {
        if let Some(Plan::Train(train_config, start)) = plan {
            let what = match start {
                Start::Resume => format!("resuming to {} epochs", train_config.total_epochs()),
                _ => format!("training {} epochs", train_config.total_epochs()),
            };
            progress.stage(k, n, &label(&name, seed), &what);
            train::train(&train_config, None, device, start, progress)?;
        }
        progress.stage(k, n, &label(&name, seed), "evaluating");
        let (report, kept) = evaluation(&dir, &request, device, progress)?;
        if kept {
            progress.stage(k, n, &label(&name, seed), "evaluation read back (same model, same request)");
        }
        let run = RunDir::new(&dir);
        let (seconds_per_epoch, images_per_second) = epoch_times(&run);
        rows.push(Row { name, seed, report, epochs: logged_epochs(&run), seconds_per_epoch, images_per_second });
    }
    let comparison = Comparison { rows, suites: request.suites };
    write(&comparison, &shared.out)?;
    Ok(comparison)
}

/// A row's name in progress lines: `autojoin`, or `autojoin seed 2`.
fn label(name: &str, seed: Option<u64>) -> String {
    seed.map_or(name.to_string(), |s| format!("{name} seed {s}"))
}

/// Write `comparison.md`, `.json`, `.csv` and `.png` into `dir`.
pub fn write(comparison: &Comparison, dir: &Path) -> Result<()> {
    let [md, json, csv, png] = COMPARISON_FILES.map(|f| dir.join(f));
    let text = serde_json::to_string_pretty(&comparison.to_json()).expect("comparisons serialise");
    let chart = render_chart(comparison).encode(&png)?;
    // Together: a failed write (or a kill) replaces none of them.
    crate::fsutil::write_all_atomic(&[
        (&md, render_markdown(comparison).as_bytes()),
        (&json, text.as_bytes()),
        (&csv, render_csv(comparison).as_bytes()),
        (&png, &chart),
    ])
}
