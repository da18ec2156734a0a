//! Every setting of a run (`TrainConfig`: the `autojoin train` flags and `config.json`), the
//! presets, and the rules a run's settings obey: checked before any work, kept on resume.

use std::path::PathBuf;

use serde::{Deserialize, Serialize};

use super::methods::{AdvBnSettings, AugMixSettings, JointSettings, METHODS, Method, ShenSettings};
use crate::error::{Error, Result};
use crate::ops::nn::loss::LossKind;
use crate::perturb::{INTENSITY_RANGE, Perturbation, Schedule};
use crate::run::{Contract, RunDir};

/// Every setting of a run: what `config.json` holds (the CLI's flags set it; an embedding
/// program builds it), with each method's own settings in its section. Defaults are
/// [`TrainConfig::default`]'s, written once.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TrainConfig {
    /// The data source: synthetic, synthetic:COUNT, or a recording (docs/data.md).
    pub data: String,
    pub method: Method,
    #[serde(default)]
    pub model: crate::models::Model,
    /// Epochs to train (Shen et al. counts rounds of round epochs instead, AdvBN its phases).
    pub epochs: usize,
    pub batch_size: usize,
    /// Adam's learning rate.
    pub lr: f32,
    /// Seed of the split, the initial weights, the batch order and the perturbations.
    pub seed: u64,
    /// The run folder.
    pub out: PathBuf,
    /// How the source's files are read.
    #[serde(flatten)]
    pub load: crate::data::LoadOptions,
    /// What the model predicts: steering, or steering and throttle.
    #[serde(default = "crate::models::steering_only")]
    pub outputs: Vec<crate::models::Output>,
    /// With a throttle output: the weight of its L1 loss.
    #[serde(default = "default_lambda_throttle")]
    pub lambda_throttle: f32,
    /// With a throttle output: the throttle head takes the recorded speed as an input too.
    #[serde(default)]
    pub speed_input: bool,
    /// The share of each step's frames mirrored left-right, their angles negated (0: none).
    #[serde(default)]
    pub flip: f32,
    /// Each epoch's frames drawn evenly over this many angle bins (none: as recorded).
    #[serde(default)]
    pub balance: Option<usize>,
    /// With `balance`: the most times a rare bin's frame is drawn in one epoch.
    #[serde(default = "default_balance_repeat")]
    pub balance_repeat: f32,
    /// Op names (or the groups `paper`, `lighting`) the schedule draws from (empty: the paper's 15).
    pub ops: Vec<String>,
    /// Intensities are uniform in [intensity_min, c), c the curriculum level.
    pub intensity_min: f32,
    /// A fixed upper intensity bound instead of the curriculum's.
    pub intensity_max: Option<f32>,
    /// A new best validation loss must beat the best by more than this.
    #[serde(default)]
    pub curriculum_min_delta: f32,
    /// Validation losses compared rounded to this many decimals (the authors' code: 3).
    #[serde(default)]
    pub curriculum_round: Option<u32>,
    /// Ablation: ops at random instead of every block of 15 images holding each op once.
    pub no_fs: bool,
    /// Ablation: intensities from the five Single levels instead of uniform.
    pub no_ri: bool,
    /// How frames are split (random for runs from before `--split`).
    #[serde(default = "crate::run::random_split")]
    pub split: crate::data::SplitMode,
    /// The regression loss (`None`: the method's own).
    pub loss: Option<RegressionLoss>,
    /// How activations are stored.
    #[serde(default)]
    pub precision: crate::graph::Precision,
    /// AutoJoin's and AutoJoin-Fuse's loss weights.
    #[serde(default)]
    pub joint: JointSettings,
    #[serde(default)]
    pub augmix: AugMixSettings,
    #[serde(default)]
    pub shen: ShenSettings,
    #[serde(default)]
    pub advbn: AdvBnSettings,
    /// A model read from an ONNX file to start from (`--init-from onnx:PATH`), and how it reads
    /// images and writes angles; every method but AdvBN takes it.
    #[serde(default)]
    pub onnx: Contract,
    /// That model, once [`TrainConfig::reading_model`] has read it.
    #[serde(skip)]
    pub imported: Option<crate::models::Backbone>,
}

impl Default for TrainConfig {
    /// The defaults suit a short run (the paper's long one is [`Preset::Paper`]).
    fn default() -> Self {
        TrainConfig {
            data: "synthetic".into(),
            method: Method::parse("autojoin").expect("autojoin is registered"),
            model: crate::models::Model::Pilotnet,
            epochs: 5,
            batch_size: 32,
            lr: 1e-3,
            seed: 0,
            out: PathBuf::from("runs/latest"),
            load: crate::data::LoadOptions::default(),
            outputs: crate::models::steering_only(),
            lambda_throttle: DEFAULT_LAMBDA_THROTTLE,
            speed_input: false,
            flip: 0.0,
            balance: None,
            balance_repeat: DEFAULT_BALANCE_REPEAT,
            ops: Vec::new(),
            intensity_min: 0.0,
            intensity_max: None,
            curriculum_min_delta: 0.0,
            curriculum_round: None,
            no_fs: false,
            no_ri: false,
            split: crate::data::SplitMode::Auto,
            loss: None,
            precision: crate::graph::Precision::F32,
            joint: JointSettings::default(),
            augmix: AugMixSettings::default(),
            shen: ShenSettings::default(),
            advbn: AdvBnSettings::default(),
            onnx: Contract::default(),
            imported: None,
        }
    }
}

/// `--lambda-throttle`'s default: the throttle head learns at Adam's own pace whatever its
/// loss's scale; this weighs what the shared encoder takes from it.
pub const DEFAULT_LAMBDA_THROTTLE: f32 = 1.0;

fn default_lambda_throttle() -> f32 {
    DEFAULT_LAMBDA_THROTTLE
}

/// `--balance-repeat`'s default: a rare bin's frames may come up to four times an epoch.
pub const DEFAULT_BALANCE_REPEAT: f32 = 4.0;

fn default_balance_repeat() -> f32 {
    DEFAULT_BALANCE_REPEAT
}

/// A method's own settings: a section of `config.json` named `NAME`, each field set by a flag.
pub trait Section: Default + Serialize {
    const NAME: &'static str;
    /// Each setting's flag and its field in the section.
    const FLAGS: &'static [(&'static str, &'static str)];
}

/// Every section: its name and its (flag, field) pairs.
const SECTIONS: [(&str, &[(&str, &str)]); 5] = [
    (JointSettings::NAME, JointSettings::FLAGS),
    (AugMixSettings::NAME, AugMixSettings::FLAGS),
    (ShenSettings::NAME, ShenSettings::FLAGS),
    (AdvBnSettings::NAME, AdvBnSettings::FLAGS),
    (Contract::NAME, Contract::FLAGS),
];

/// The most decimals `--curriculum-round` keeps (f32 holds about 7 significant digits).
const MAX_ROUND_DECIMALS: u32 = 6;

/// A named set of training settings (`--preset`).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Preset {
    /// The paper's long runs: batch 128, Adam 1e-4, lambda1 1 and lambda2 10, 500 epochs, the
    /// curriculum (the short-run defaults stay the default).
    Paper,
}

crate::named::impl_named!(Preset {
    Paper = "paper": "the paper's long runs: batch 128, Adam 1e-4, lambda1 1 and lambda2 10, 500 epochs, the curriculum",
});

/// Sets one setting of a preset.
type Setter = fn(&mut TrainConfig);

impl Preset {
    /// The preset's settings: each one's flag and what sets it.
    fn settings(self) -> &'static [(&'static str, Setter)] {
        match self {
            Preset::Paper => &[
                ("--batch-size", |c| c.batch_size = 128),
                ("--lr", |c| c.lr = 1e-4),
                ("--lambda1", |c| c.joint.lambda1 = JointSettings::default().lambda1),
                ("--lambda2", |c| c.joint.lambda2 = JointSettings::default().lambda2),
                ("--epochs", |c| c.epochs = 500),
            ],
        }
    }

    /// `config` with the preset's settings, except those whose flags are in `given`.
    pub fn apply(self, config: &TrainConfig, given: &[&str]) -> TrainConfig {
        let mut out = config.clone();
        for (name, set) in self.settings() {
            if !given.contains(name) {
                set(&mut out);
            }
        }
        out
    }
}

/// `--loss`: the regression loss between predicted and true angle.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum RegressionLoss {
    Mse,
    L1,
}

crate::named::impl_named!(RegressionLoss {
    Mse = "mse": "mean squared error",
    L1 = "l1": "mean absolute error",
});

impl RegressionLoss {
    pub fn kind(self) -> LossKind {
        match self {
            RegressionLoss::Mse => LossKind::Mse,
            RegressionLoss::L1 => LossKind::L1,
        }
    }
}

/// Settings `--resume` may change, by flag (every other one is the run's own).
pub const RESUMABLE_SETTINGS: [&str; 4] = ["--epochs", "--rounds", "--advbn-epochs", "--out"];

/// Where `config.json` holds the setting of `flag`: a section and field, or a top-level key
/// (the flag's name with underscores).
fn path_of(flag: &str) -> Vec<String> {
    for (section, fields) in SECTIONS {
        if let Some((_, field)) = fields.iter().find(|(f, _)| *f == flag) {
            return vec![section.to_string(), field.to_string()];
        }
    }
    vec![flag.trim_start_matches("--").replace('-', "_")]
}

/// The flag of the setting at `path` in `config.json` (see [`path_of`]).
fn flag_of(path: &[&str]) -> String {
    if let [section, field] = path
        && let Some((_, fields)) = SECTIONS.iter().find(|(s, _)| s == section)
        && let Some((flag, _)) = fields.iter().find(|(_, f)| f == field)
    {
        return flag.to_string();
    }
    format!("--{}", path.join("-").replace('_', "-"))
}

/// The value at `path` of a JSON object (`None` where there is none).
fn value_at<'a>(value: &'a serde_json::Value, path: &[String]) -> Option<&'a serde_json::Value> {
    path.iter().try_fold(value, |v, key| v.get(key))
}

/// Every setting's path in a JSON object of settings, sections' fields one level down.
fn leaf_paths(value: &serde_json::Value) -> Vec<Vec<String>> {
    let mut paths = Vec::new();
    for (key, v) in value.as_object().into_iter().flatten() {
        match v.as_object() {
            Some(fields) if SECTIONS.iter().any(|(s, _)| s == key) => {
                paths.extend(fields.keys().map(|f| vec![key.clone(), f.clone()]));
            }
            _ => paths.push(vec![key.clone()]),
        }
    }
    paths
}

fn to_json(config: &TrainConfig) -> Result<serde_json::Value> {
    serde_json::to_value(config).map_err(|e| Error::invalid(e.to_string()))
}

/// A setting as a user would type it (f32 settings without f64 noise).
fn setting_text(v: &serde_json::Value) -> String {
    match v {
        serde_json::Value::Number(n) if !n.is_u64() && !n.is_i64() => {
            format!("{}", n.as_f64().unwrap_or(f64::NAN) as f32)
        }
        serde_json::Value::String(s) => s.clone(),
        other => other.to_string(),
    }
}

/// How [`train`](super::train()) treats the run folder.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Start {
    /// A new run: the folder must not hold one.
    New,
    /// Continue the run in the folder from its checkpoint.
    Resume,
    /// Replace the run the folder holds (`--force`).
    Replace,
}

impl TrainConfig {
    /// The run in `requested.out` to continue: its saved settings, with the resumable ones
    /// asked for. The caller names the settings it set explicitly in `given` (by flag); any
    /// other that differs from the run's own is refused, each one named. Where the folder
    /// holds no run's settings yet (a requeued run that never got as far), `requested` is the
    /// run to start.
    pub fn for_resume(requested: &TrainConfig, given: &[&str]) -> Result<TrainConfig> {
        let run = RunDir::new(&requested.out);
        if !run.file(crate::run::CONFIG).exists() {
            return Ok(requested.clone());
        }
        let saved: TrainConfig = run.read_config()?;
        let conflicts: Vec<String> = requested
            .fixed_differences(&saved)?
            .into_iter()
            .filter(|(flag, _, _)| given.contains(&flag.as_str()))
            .map(|(flag, want, have)| format!("{flag} {want} (the run has {have})"))
            .collect();
        if !conflicts.is_empty() {
            return Err(Error::setting(
                "--resume",
                format!(
                    "--resume continues {} with its own settings; these differ: {}. Drop them, or start a new run \
                 elsewhere (or replace this one with --force)",
                    requested.out.display(),
                    conflicts.join(", ")
                ),
            ));
        }
        let flags: Vec<&str> =
            RESUMABLE_SETTINGS.iter().copied().filter(|f| given.contains(f) || *f == "--out").collect();
        saved.with_settings_of(requested, &flags)
    }

    /// This run's settings with those of `flags` taken from `other`: a resumed run with the
    /// resumable settings asked for.
    pub fn with_settings_of(&self, other: &TrainConfig, flags: &[&str]) -> Result<TrainConfig> {
        let (want, mut have) = (to_json(other)?, to_json(self)?);
        for flag in flags {
            let path = path_of(flag);
            let value = value_at(&want, &path).cloned().unwrap_or_default();
            let (last, parents) = path.split_last().expect("a path has a key");
            let slot = parents.iter().fold(&mut have, |v, key| &mut v[key.as_str()]);
            slot[last.as_str()] = value;
        }
        serde_json::from_value(have).map_err(|e| Error::invalid(e.to_string()))
    }

    /// Every setting whose value differs between this config and `other`: its flag, this
    /// value and the other's, as a user would type them.
    pub fn differences(&self, other: &TrainConfig) -> Result<Vec<(String, String, String)>> {
        let (mine, theirs) = (to_json(self)?, to_json(other)?);
        Ok(leaf_paths(&mine)
            .into_iter()
            .filter(|path| value_at(&mine, path) != value_at(&theirs, path))
            .map(|path| {
                let text = |v: &serde_json::Value| value_at(v, &path).map_or("none".into(), setting_text);
                let keys: Vec<&str> = path.iter().map(String::as_str).collect();
                (flag_of(&keys), text(&mine), text(&theirs))
            })
            .collect())
    }

    /// [`TrainConfig::differences`] in the settings a resume keeps (all but
    /// [`RESUMABLE_SETTINGS`]): what would change a run into another.
    pub fn fixed_differences(&self, other: &TrainConfig) -> Result<Vec<(String, String, String)>> {
        let mut differ = self.differences(other)?;
        differ.retain(|(flag, _, _)| !RESUMABLE_SETTINGS.contains(&flag.as_str()));
        Ok(differ)
    }

    /// The flags of the method settings `method` takes (its sections').
    pub fn method_flags(method: Method) -> Vec<&'static str> {
        let taken = method.recipe().facts().sections;
        SECTIONS
            .iter()
            .filter(|(s, _)| taken.contains(s))
            .flat_map(|(_, fields)| fields.iter().map(|(f, _)| *f))
            .collect()
    }

    /// Epochs the run trains in all (`--epochs`; Shen et al.: rounds x round epochs).
    pub fn total_epochs(&self) -> usize {
        self.method.recipe().epochs(self).total
    }

    /// What counts as a new best validation loss.
    pub fn curriculum_rule(&self) -> super::CurriculumRule {
        super::CurriculumRule { min_delta: self.curriculum_min_delta, round: self.curriculum_round }
    }

    pub(super) fn schedule(&self) -> Result<Schedule> {
        let mut s = Schedule::autojoin(self.seed as u32);
        if !self.ops.is_empty() {
            s.ops = Perturbation::parse_set(&self.ops).map_err(|e| Error::setting("--ops", format!("--ops: {e}")))?;
        }
        s.random_ops = self.no_fs;
        s.level_intensities = self.no_ri;
        s.lo = self.intensity_min;
        Ok(s)
    }

    /// The settings of which frames each step sees (`--flip`, `--balance`,
    /// `--balance-repeat`), checked.
    pub fn validate_sampling(&self) -> Result<()> {
        if !(0.0..=1.0).contains(&self.flip) {
            return Err(Error::setting(
                "--flip",
                format!("--flip {}: the share of frames mirrored, in [0, 1]", self.flip),
            ));
        }
        let max_bins = crate::data::balance::MAX_BINS;
        if let Some(bins) = self.balance.filter(|b| !(2..=max_bins).contains(b)) {
            return Err(Error::setting("--balance", format!("--balance {bins}: give 2 to {max_bins} angle bins")));
        }
        if !(self.balance_repeat >= 1.0 && self.balance_repeat.is_finite()) {
            let repeat = self.balance_repeat;
            return Err(Error::setting(
                "--balance-repeat",
                format!("--balance-repeat {repeat}: the most draws of one frame an epoch, a finite number >= 1"),
            ));
        }
        Ok(())
    }

    /// Whether the model predicts throttle beside steering.
    pub fn throttle(&self) -> bool {
        self.outputs.contains(&crate::models::Output::Throttle)
    }

    /// `--outputs` and `--lambda-throttle`, checked.
    fn validate_outputs(&self) -> Result<()> {
        use crate::models::Output;
        if self.outputs != [Output::Steering] && self.outputs != [Output::Steering, Output::Throttle] {
            let given: Vec<&str> = self.outputs.iter().map(|o| crate::named::Named::name(*o)).collect();
            return Err(Error::setting(
                "--outputs",
                format!("--outputs {}: give steering, or steering,throttle", given.join(",")),
            ));
        }
        let facts = self.method.recipe().facts();
        if self.speed_input && !self.throttle() {
            return Err(Error::setting(
                "--speed-input",
                "--speed-input feeds the speed to the throttle head: give --outputs steering,throttle too",
            ));
        }
        if self.throttle() && !facts.throttle {
            return Err(Error::setting(
                "--outputs",
                format!(
                    "--outputs steering,throttle: --method {} trains steering only (its twin networks do not carry a \
                     throttle head yet)",
                    facts.name
                ),
            ));
        }
        if self.throttle() && !(self.lambda_throttle > 0.0 && self.lambda_throttle.is_finite()) {
            let l = self.lambda_throttle;
            return Err(Error::setting(
                "--lambda-throttle",
                format!("--lambda-throttle {l} must be a positive, finite number"),
            ));
        }
        Ok(())
    }

    /// Every setting checked before any work starts (the CLI and an embedding program get the
    /// same errors): ranges, the data source (readable, and within memory), the output folder.
    pub fn validate(&self) -> Result<()> {
        if self.epochs == 0 || self.batch_size == 0 {
            let flag = if self.epochs == 0 { "--epochs" } else { "--batch-size" };
            return Err(Error::setting(flag, "--epochs and --batch-size must be positive"));
        }
        if self.shen.rounds == 0 || self.shen.round_epochs == 0 {
            let flag = if self.shen.rounds == 0 { "--rounds" } else { "--round-epochs" };
            return Err(Error::setting(flag, "--rounds and --round-epochs must be positive"));
        }
        if self.advbn.pretrain == 0 || self.advbn.epochs == 0 {
            let flag = if self.advbn.pretrain == 0 { "--advbn-pretrain" } else { "--advbn-epochs" };
            return Err(Error::setting(
                flag,
                "--advbn-pretrain and --advbn-epochs must be positive (phase 2 fine-tunes phase 1's model)",
            ));
        }
        if !(self.lr > 0.0 && self.lr.is_finite()) {
            return Err(Error::setting("--lr", format!("--lr {} must be a positive, finite number", self.lr)));
        }
        let JointSettings { lambda1, lambda2, lambda3 } = self.joint;
        for (flag, v) in [("--lambda1", lambda1), ("--lambda2", lambda2), ("--lambda3", lambda3)] {
            if !(v >= 0.0 && v.is_finite()) {
                return Err(Error::setting(flag, format!("{flag} {v} must be a finite number >= 0")));
            }
        }
        let (lo, hi) = (INTENSITY_RANGE.start(), INTENSITY_RANGE.end());
        if !(0.0..=1.0).contains(&self.intensity_min) {
            return Err(Error::setting(
                "--intensity-min",
                format!("--intensity-min {} must lie in [0, 1]", self.intensity_min),
            ));
        }
        if let Some(max) = self.intensity_max {
            if !INTENSITY_RANGE.contains(&max) {
                return Err(Error::setting(
                    "--intensity-max",
                    format!("--intensity-max {max} must lie in [{lo}, {hi}]"),
                ));
            }
            if max < self.intensity_min {
                return Err(Error::setting(
                    "--intensity-min",
                    format!("--intensity-min {} exceeds --intensity-max {max}", self.intensity_min),
                ));
            }
        }
        self.validate_sampling()?;
        self.validate_outputs()?;
        if !(self.curriculum_min_delta >= 0.0 && self.curriculum_min_delta.is_finite()) {
            let delta = self.curriculum_min_delta;
            return Err(Error::setting(
                "--curriculum-min-delta",
                format!("--curriculum-min-delta {delta} must be a finite number >= 0"),
            ));
        }
        if self.curriculum_round.is_some_and(|d| d > MAX_ROUND_DECIMALS) {
            return Err(Error::setting(
                "--curriculum-round",
                format!(
                    "--curriculum-round {} exceeds {MAX_ROUND_DECIMALS} decimals, more than a loss in f32 holds",
                    self.curriculum_round.unwrap_or_default()
                ),
            ));
        }
        // Another method's settings, changed from their defaults, would be silently unused.
        let taken = self.method.recipe().facts().sections;
        // (The imported model's settings are every method's: AdvBN's refusal is its own.)
        let changed = TrainConfig { onnx: Contract::default(), ..self.clone() }.differences(&TrainConfig::default())?;
        for (section, fields) in SECTIONS.iter().filter(|(s, _)| !taken.contains(s) && *s != Contract::NAME) {
            if let Some((flag, _)) = fields.iter().find(|(f, _)| changed.iter().any(|(c, _, _)| c == f)) {
                let takers = METHODS.iter().filter(|m| m.recipe().facts().sections.contains(section));
                let takers: Vec<&str> = takers.map(|m| m.name()).collect();
                return Err(Error::setting(
                    *flag,
                    format!("{flag} applies to --method {}, not {}", takers.join(" or "), self.method.name()),
                ));
            }
        }
        self.schedule()?;
        self.check_imported()?;
        crate::data::Source::parse(&self.data)?.check(&self.load)?;
        self.method.recipe().check(self)?;
        crate::fsutil::check_writable_folder(&self.out)
    }

    /// The regression loss this run trains with: `--loss`, or the method's default.
    pub fn loss_kind(&self) -> LossKind {
        self.loss.map_or(self.method.recipe().facts().default_loss, RegressionLoss::kind)
    }

    /// The setting most likely behind a loss that became non-finite.
    pub(super) fn likely_culprit(&self) -> String {
        let JointSettings { lambda1, lambda2, lambda3 } = self.joint;
        if lambda1 > 100.0 || lambda2 > 100.0 || lambda3 > 100.0 {
            format!("--lambda1 {lambda1} / --lambda2 {lambda2} / --lambda3 {lambda3} are large; try smaller weights")
        } else {
            format!("try a lower --lr (it is {:e})", self.lr)
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// `config.json`'s keys, as the run folder reads them, are this struct's fields and the
    /// facts `train` adds: a new setting is known to every reader.
    #[test]
    fn the_run_folder_knows_every_setting() {
        let value = serde_json::to_value(TrainConfig::default()).unwrap();
        let paths = leaf_paths(&value);
        let mut settings: Vec<String> = paths.iter().map(|p| p.join(".")).collect();
        settings.extend(crate::run::RUN_FACTS.map(String::from));
        settings.sort();
        let mut known = crate::run::config_key_names();
        known.sort();
        assert_eq!(settings, known);
        // Each setting's value has the shape the run folder expects (a null where it may be one).
        for path in &paths {
            let key = path.join(".");
            let (_, shape) = crate::run::CONFIG_KEYS.iter().find(|(k, _)| *k == key).unwrap();
            let v = value_at(&value, path).unwrap();
            assert!(shape.holds(v), "{key}: {v} is not {shape:?}");
        }
        // And a null only where the setting may be absent: every other shape refuses one.
        let nullable = [
            "angle_scale",
            "crop",
            "balance",
            "intensity_max",
            "curriculum_round",
            "loss",
            "advbn.init_from",
            "onnx.path",
            "onnx.angle_max",
            "onnx.encoder_output",
        ];
        for (key, shape) in crate::run::CONFIG_KEYS {
            assert_eq!(shape.holds(&serde_json::Value::Null), nullable.contains(&key), "{key}");
        }
    }

    /// A resume keeps the run's own settings, takes a resumable one only where it is given,
    /// and refuses any other that differs.
    #[test]
    fn a_resume_changes_only_the_resumable_settings_it_is_given() {
        let dir = std::env::temp_dir().join(format!("autojoin-for-resume-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        let advbn = AdvBnSettings { epochs: 3, ..AdvBnSettings::default() };
        let saved = TrainConfig { epochs: 7, advbn, lr: 0.01, out: dir.clone(), ..TrainConfig::default() };
        std::fs::write(dir.join(crate::run::CONFIG), serde_json::to_string(&saved).unwrap()).unwrap();
        std::fs::write(dir.join(crate::run::CHECKPOINT), b"").unwrap();
        let requested = TrainConfig { epochs: 9, out: dir.clone(), ..TrainConfig::default() };
        assert_eq!(TrainConfig::for_resume(&requested, &["--out"]).unwrap(), saved);
        let more = TrainConfig::for_resume(&requested, &["--out", "--epochs", "--advbn-epochs"]).unwrap();
        let advbn = AdvBnSettings { epochs: 20, ..saved.advbn.clone() };
        assert_eq!(more, TrainConfig { epochs: 9, advbn, ..saved.clone() }, "a section's resumable setting too");
        let err = TrainConfig::for_resume(&requested, &["--lr", "--lambda1"]).unwrap_err().to_string();
        assert!(err.contains("these differ: --lr 0.001 (the run has 0.01)."), "{err}");
        std::fs::remove_dir_all(dir).unwrap();
    }

    /// Every setting's flag leads to its place in `config.json` and back, sections included;
    /// a config differing from the defaults lists exactly its settings, by flag.
    #[test]
    fn flags_and_config_keys_are_one_spelling() {
        let value = serde_json::to_value(TrainConfig::default()).unwrap();
        for path in leaf_paths(&value) {
            let keys: Vec<&str> = path.iter().map(String::as_str).collect();
            assert_eq!(path_of(&flag_of(&keys)), path);
        }
        assert_eq!(path_of("--round-epochs"), ["shen", "round_epochs"]);
        assert_eq!(flag_of(&["advbn", "init_from"]), "--init-from");
        assert_eq!(flag_of(&["batch_size"]), "--batch-size");
        let changed = TrainConfig {
            lr: 0.5,
            shen: ShenSettings { rounds: 2, ..ShenSettings::default() },
            ..TrainConfig::default()
        };
        let diff = changed.differences(&TrainConfig::default()).unwrap();
        let want = [("--lr", "0.5", "0.001"), ("--rounds", "2", "50")];
        assert_eq!(diff, want.map(|(f, a, b)| (f.to_string(), a.to_string(), b.to_string())));
    }

    /// A `config.json` from before the sections (flat `rounds`, `lambda1`, ...) reads with them
    /// in their sections; one with a key no section has is refused, naming it.
    #[test]
    fn a_config_from_before_the_sections_reads() {
        let dir = std::env::temp_dir().join(format!("autojoin-flat-config-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        let mut flat = serde_json::to_value(TrainConfig::default()).unwrap();
        let fields = flat.as_object_mut().unwrap();
        for section in ["joint", "augmix", "shen", "advbn"] {
            fields.remove(section);
        }
        fields.insert("rounds".into(), 7.into());
        fields.insert("lambda1".into(), 2.5.into());
        fields.insert("init_from".into(), serde_json::Value::Null);
        let file = dir.join(crate::run::CONFIG);
        std::fs::write(&file, flat.to_string()).unwrap();
        let read: TrainConfig = RunDir::new(&dir).read_config().unwrap();
        let shen = ShenSettings { rounds: 7, ..ShenSettings::default() };
        let joint = JointSettings { lambda1: 2.5, ..JointSettings::default() };
        assert_eq!(read, TrainConfig { shen, joint, ..TrainConfig::default() });
        flat["shen"] = serde_json::json!({"rounds": 3, "levels": 2});
        std::fs::write(&file, flat.to_string()).unwrap();
        let err = RunDir::new(&dir).read_config::<TrainConfig>().unwrap_err().to_string();
        assert!(err.contains("unknown key(s) shen.levels"), "{err}");
        std::fs::remove_dir_all(dir).unwrap();
    }
}
