//! Every setting of a run (`TrainConfig`: the `autojoin train` flags and `config.json`), the
//! presets, and the rules a run's settings obey: checked before any work, kept on resume.

use std::path::PathBuf;

use serde::{Deserialize, Serialize};

use super::methods::{METHODS, Method};
use crate::error::{Error, Result};
use crate::ops::nn::loss::LossKind;
use crate::perturb::{INTENSITY_RANGE, Perturbation, Schedule};
use crate::run::RunDir;

/// Every setting of a run: the `autojoin train` flags (defaults here, once) and `config.json`.
#[derive(Clone, Debug, PartialEq, clap::Args, Serialize, Deserialize)]
pub struct TrainConfig {
    /// synthetic, synthetic:COUNT, or a recording: a SullyChen folder, a .csv index, the
    /// AutoJoin authors' folder, a Udacity simulator log (driving_log.csv or its folder) or a
    /// DonkeyCar tub (docs/data.md).
    #[arg(long, default_value = "synthetic")]
    pub data: String,
    /// The training method.
    #[arg(long, default_value = "autojoin")]
    pub method: Method,
    /// The backbone: PilotNet or ResNet-50 (torchvision's).
    #[arg(long, value_enum, default_value = "pilotnet")]
    #[serde(default)]
    pub model: crate::nn::Model,
    /// Epochs to train (Shen et al. counts --rounds of --round-epochs instead, AdvBN
    /// --advbn-pretrain and --advbn-epochs).
    #[arg(long, default_value_t = 5, allow_negative_numbers = true)]
    pub epochs: usize,
    /// The paper uses 124 (128 here) with --lr 1e-4 over hundreds of epochs; the defaults suit
    /// a short run (5 epochs in about 20 minutes on lavapipe).
    #[arg(long, default_value_t = 32, allow_negative_numbers = true)]
    pub batch_size: usize,
    /// Adam's learning rate.
    #[arg(long, default_value_t = 1e-3, allow_negative_numbers = true)]
    pub lr: f32,
    /// Weight of the reconstruction (MSE) loss.
    #[arg(long, default_value_t = LAMBDA1, allow_negative_numbers = true)]
    pub lambda1: f32,
    /// Weight of the regression (L1) loss.
    #[arg(long, default_value_t = LAMBDA2, allow_negative_numbers = true)]
    pub lambda2: f32,
    /// AutoJoin's feedback loop: weight of L1(head(encoder(reconstruction)), label), the encoder
    /// and head shared with the main pass (0: off).
    #[arg(long, default_value_t = 0.0, allow_negative_numbers = true)]
    #[serde(default)]
    pub lambda3: f32,
    /// Seed of the train/validation/test split, the initial weights, the batch order and the
    /// perturbations.
    #[arg(long, default_value_t = 0, allow_negative_numbers = true)]
    pub seed: u64,
    /// Run folder.
    #[arg(long, default_value = "runs/latest")]
    pub out: PathBuf,
    /// How the source's files are read (`--skip-bad`, and for recordings in [-1, 1]
    /// `--angle-scale`, `--cameras`, `--side-offset`).
    #[command(flatten)]
    #[serde(flatten)]
    pub load: crate::data::LoadOptions,
    /// Comma-separated op names the schedule draws from (default: all 15).
    #[arg(long, value_delimiter = ',')]
    pub ops: Vec<String>,
    /// Intensities are uniform in [intensity-min, c), c the curriculum level.
    #[arg(long, default_value_t = 0.0, allow_negative_numbers = true)]
    pub intensity_min: f32,
    /// Fix the upper intensity bound instead of following the curriculum.
    #[arg(long, allow_negative_numbers = true)]
    pub intensity_max: Option<f32>,
    /// A new best validation loss (which saves the model and raises c) must beat the best by
    /// more than this (0: any improvement counts).
    #[arg(long, default_value_t = 0.0, allow_negative_numbers = true)]
    #[serde(default)]
    pub curriculum_min_delta: f32,
    /// Compare validation losses rounded to this many decimals, as the AutoJoin authors' code
    /// does (3: `round(loss, 3)` before its strict test); default: unrounded.
    #[arg(long)]
    #[serde(default)]
    pub curriculum_round: Option<u32>,
    /// Ablation: ops at random instead of every block of 15 images holding each op once.
    #[arg(long)]
    pub no_fs: bool,
    /// Ablation: intensities from the five Single levels instead of uniform.
    #[arg(long)]
    pub no_ri: bool,
    /// How frames are split into train, validation and test: contiguous blocks (a recorded
    /// drive's neighbouring frames are near-identical), random, the source's own, or auto (the
    /// source's own where it has one, else blocks for a folder or CSV index and random for the
    /// synthetic set).
    #[arg(long, value_enum, default_value = "auto")]
    #[serde(default = "crate::run::random_split")]
    pub split: crate::data::SplitMode,
    /// The regression loss (default: the method's own, L1 for AutoJoin, Standard and FSRI,
    /// MSE for the baselines from Shen et al.'s code base: AugMix, MaxUp, AugMax).
    #[arg(long)]
    pub loss: Option<RegressionLoss>,
    /// AugMix only: `off` trains on one AugMix image with the task loss alone (the variant
    /// Shen et al. ran) instead of the clean image and two mixes with the consistency term.
    #[arg(long, default_value = "on", value_parser = clap::builder::BoolishValueParser::new(), action = clap::ArgAction::Set)]
    #[serde(default = "on")]
    pub augmix_jsd: bool,
    /// Shen et al. only: rounds of training, each ending in a choice of every factor's hardest
    /// level (the run trains rounds x round-epochs epochs).
    #[arg(long, default_value_t = SHEN_ROUNDS)]
    #[serde(default = "shen_rounds")]
    pub rounds: usize,
    /// Shen et al. only: epochs per round (each a pass over the clean set and its 9 copies).
    #[arg(long, default_value_t = SHEN_ROUND_EPOCHS)]
    #[serde(default = "shen_round_epochs")]
    pub round_epochs: usize,
    /// AdvBN only: epochs of phase 1 (Standard with BatchNorm) before the adversarial phase.
    #[arg(long, default_value_t = ADVBN_PRETRAIN)]
    #[serde(default = "advbn_pretrain")]
    pub advbn_pretrain: usize,
    /// AdvBN only: epochs of phase 2 (frozen features, adversarial feature statistics).
    #[arg(long, default_value_t = ADVBN_EPOCHS)]
    #[serde(default = "advbn_epochs")]
    pub advbn_epochs: usize,
    /// AdvBN only: skip phase 1 and start phase 2 from this run's best weights (a Standard run
    /// of the same backbone; BatchNorms it lacks start as the identity).
    #[arg(long)]
    #[serde(default)]
    pub init_from: Option<PathBuf>,
    /// How activations are stored: f16 halves their memory (arithmetic, gradients, weights and
    /// Adam's state stay f32); needs an adapter with SHADER_F16. Evaluation runs f32.
    #[arg(long, value_enum, default_value = "f32")]
    #[serde(default)]
    pub precision: crate::graph::Precision,
}

/// The most decimals `--curriculum-round` keeps (f32 holds about 7 significant digits).
const MAX_ROUND_DECIMALS: u32 = 6;

/// Shen et al.'s defaults: 50 rounds (the code's value) of 20 epochs.
pub const SHEN_ROUNDS: usize = 50;
pub const SHEN_ROUND_EPOCHS: usize = 20;
/// AdvBN's defaults: 20 epochs of each phase (phase 2 is the authors' 20-epoch fine-tuning).
pub const ADVBN_PRETRAIN: usize = 20;
pub const ADVBN_EPOCHS: usize = 20;
fn advbn_pretrain() -> usize {
    ADVBN_PRETRAIN
}
fn advbn_epochs() -> usize {
    ADVBN_EPOCHS
}
fn shen_rounds() -> usize {
    SHEN_ROUNDS
}
fn shen_round_epochs() -> usize {
    SHEN_ROUND_EPOCHS
}

/// A named set of training settings (`--preset`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum Preset {
    /// The paper's long runs: batch 128, Adam 1e-4, lambda1 1 and lambda2 10, 500 epochs, the
    /// curriculum (the short-run defaults stay the default).
    Paper,
}

/// Sets one setting of a preset.
type Setter = fn(&mut TrainConfig);

impl Preset {
    /// The preset's settings: each field's name (as `given` names them) and what sets it.
    fn settings(self) -> &'static [(&'static str, Setter)] {
        match self {
            Preset::Paper => &[
                ("batch_size", |c| c.batch_size = 128),
                ("lr", |c| c.lr = 1e-4),
                ("lambda1", |c| c.lambda1 = LAMBDA1),
                ("lambda2", |c| c.lambda2 = LAMBDA2),
                ("epochs", |c| c.epochs = 500),
            ],
        }
    }

    /// `config` with the preset's settings, except those named in `given` (set explicitly).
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

/// What a run from before a switch existed had: the switch on.
fn on() -> bool {
    true
}

/// `--loss`: the regression loss between predicted and true angle.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum RegressionLoss {
    Mse,
    L1,
}

impl RegressionLoss {
    pub fn kind(self) -> LossKind {
        match self {
            RegressionLoss::Mse => LossKind::Mse,
            RegressionLoss::L1 => LossKind::L1,
        }
    }
}

impl Default for TrainConfig {
    /// The flags' defaults.
    fn default() -> Self {
        use clap::{Args, FromArgMatches};
        let command = TrainConfig::augment_args(clap::Command::new("train"));
        TrainConfig::from_arg_matches(&command.get_matches_from(["train"])).expect("the defaults parse")
    }
}

type ChangedFromDefault = fn(&TrainConfig) -> bool;

/// The default weights of AutoJoin's reconstruction and regression losses (the paper's, DESIGN §2).
pub const LAMBDA1: f32 = 1.0;
pub const LAMBDA2: f32 = 10.0;

/// Settings only some methods take, by flag, and whether a run changes it from its default; a
/// recipe names the ones it takes in [`Recipe::settings`].
const METHOD_SETTINGS: &[(&str, ChangedFromDefault)] = &[
    ("--lambda1", |c| c.lambda1 != LAMBDA1),
    ("--lambda2", |c| c.lambda2 != LAMBDA2),
    ("--lambda3", |c| c.lambda3 != 0.0),
    ("--augmix-jsd", |c| !c.augmix_jsd),
    ("--rounds", |c| c.rounds != SHEN_ROUNDS),
    ("--round-epochs", |c| c.round_epochs != SHEN_ROUND_EPOCHS),
    ("--advbn-pretrain", |c| c.advbn_pretrain != ADVBN_PRETRAIN),
    ("--advbn-epochs", |c| c.advbn_epochs != ADVBN_EPOCHS),
    ("--init-from", |c| c.init_from.is_some()),
];

/// Settings `--resume` may change (every other one is the run's own).
pub const RESUMABLE_SETTINGS: [&str; 4] = ["epochs", "rounds", "advbn_epochs", "out"];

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
    /// The run in `requested.out` to continue: its saved settings, with `requested.epochs`. The
    /// caller names the settings it set explicitly in `given` (by field name); any that differs
    /// from the run's own is refused, each one named.
    pub fn for_resume(requested: &TrainConfig, given: &[&str]) -> Result<TrainConfig> {
        let run = RunDir::new(&requested.out);
        if !run.file(crate::run::CHECKPOINT).exists() {
            return Err(Error::invalid(format!(
                "{} holds no checkpoint to resume; train without --resume to start a run there",
                requested.out.display()
            )));
        }
        let saved: TrainConfig = run.read_config()?;
        let invalid = |e: serde_json::Error| Error::invalid(e.to_string());
        let (want, have) =
            (serde_json::to_value(requested).map_err(invalid)?, serde_json::to_value(&saved).map_err(invalid)?);
        let conflicts: Vec<String> = given
            .iter()
            .filter(|k| !RESUMABLE_SETTINGS.contains(k) && want.get(**k) != have.get(**k))
            .map(|k| {
                let flag = k.replace('_', "-");
                format!("--{flag} {} (the run has {})", setting_text(&want[*k]), setting_text(&have[*k]))
            })
            .collect();
        if !conflicts.is_empty() {
            return Err(Error::invalid(format!(
                "--resume continues {} with its own settings; these differ: {}. Drop them, or start a new run \
                 elsewhere (or replace this one with --force)",
                requested.out.display(),
                conflicts.join(", ")
            )));
        }
        let keys: Vec<&str> = RESUMABLE_SETTINGS.iter().copied().filter(|k| given.contains(k) || *k == "out").collect();
        saved.with_settings_of(requested, &keys)
    }

    /// This run's settings with `keys` (field names) taken from `other`: a resumed run with the
    /// resumable settings asked for.
    pub fn with_settings_of(&self, other: &TrainConfig, keys: &[&str]) -> Result<TrainConfig> {
        let invalid = |e: serde_json::Error| Error::invalid(e.to_string());
        let (want, mut have) =
            (serde_json::to_value(other).map_err(invalid)?, serde_json::to_value(self).map_err(invalid)?);
        for key in keys {
            have[*key] = want[*key].clone();
        }
        serde_json::from_value(have).map_err(invalid)
    }

    /// Epochs the run trains in all (`--epochs`; Shen et al.: rounds x round epochs).
    pub fn total_epochs(&self) -> usize {
        self.method.recipe().epochs(self)
    }

    /// What counts as a new best validation loss.
    pub fn curriculum_rule(&self) -> super::CurriculumRule {
        super::CurriculumRule { min_delta: self.curriculum_min_delta, round: self.curriculum_round }
    }

    pub(super) fn schedule(&self) -> Result<Schedule> {
        let mut s = Schedule::autojoin(self.seed as u32);
        if !self.ops.is_empty() {
            s.ops = self
                .ops
                .iter()
                .map(|n| {
                    Perturbation::by_name(n).ok_or_else(|| {
                        let names: Vec<String> = Perturbation::ALL.iter().map(|o| o.name()).collect();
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

    /// Every setting checked before any work starts (the CLI and an embedding program get the
    /// same errors): ranges, the data source (readable, and within memory), the output folder.
    pub fn validate(&self) -> Result<()> {
        if self.epochs == 0 || self.batch_size == 0 {
            return Err(Error::invalid("--epochs and --batch-size must be positive"));
        }
        if self.rounds == 0 || self.round_epochs == 0 {
            return Err(Error::invalid("--rounds and --round-epochs must be positive"));
        }
        if self.advbn_pretrain == 0 || self.advbn_epochs == 0 {
            return Err(Error::invalid(
                "--advbn-pretrain and --advbn-epochs must be positive (phase 2 fine-tunes phase 1's model)",
            ));
        }
        if !(self.lr > 0.0 && self.lr.is_finite()) {
            return Err(Error::invalid(format!("--lr {} must be a positive, finite number", self.lr)));
        }
        for (flag, v) in [("--lambda1", self.lambda1), ("--lambda2", self.lambda2), ("--lambda3", self.lambda3)] {
            if !(v >= 0.0 && v.is_finite()) {
                return Err(Error::invalid(format!("{flag} {v} must be a finite number >= 0")));
            }
        }
        let (lo, hi) = (INTENSITY_RANGE.start(), INTENSITY_RANGE.end());
        if !(0.0..=1.0).contains(&self.intensity_min) {
            return Err(Error::invalid(format!("--intensity-min {} must lie in [0, 1]", self.intensity_min)));
        }
        if let Some(max) = self.intensity_max {
            if !INTENSITY_RANGE.contains(&max) {
                return Err(Error::invalid(format!("--intensity-max {max} must lie in [{lo}, {hi}]")));
            }
            if max < self.intensity_min {
                return Err(Error::invalid(format!(
                    "--intensity-min {} exceeds --intensity-max {max}",
                    self.intensity_min
                )));
            }
        }
        if !(self.curriculum_min_delta >= 0.0 && self.curriculum_min_delta.is_finite()) {
            let delta = self.curriculum_min_delta;
            return Err(Error::invalid(format!("--curriculum-min-delta {delta} must be a finite number >= 0")));
        }
        if self.curriculum_round.is_some_and(|d| d > MAX_ROUND_DECIMALS) {
            return Err(Error::invalid(format!(
                "--curriculum-round {} exceeds {MAX_ROUND_DECIMALS} decimals, more than a loss in f32 holds",
                self.curriculum_round.unwrap_or_default()
            )));
        }
        for &(flag, changed) in METHOD_SETTINGS {
            if changed(self) && !self.method.recipe().settings().contains(&flag) {
                let takers: Vec<&str> =
                    METHODS.iter().filter(|m| m.recipe().settings().contains(&flag)).map(|m| m.name()).collect();
                return Err(Error::invalid(format!(
                    "{flag} applies to --method {}, not {}",
                    takers.join(" or "),
                    self.method.name()
                )));
            }
        }
        self.schedule()?;
        crate::data::Source::parse(&self.data)?.check(&self.load)?;
        self.method.recipe().check(self)?;
        crate::fsutil::check_writable_folder(&self.out)
    }

    /// The regression loss this run trains with: `--loss`, or the method's default.
    pub fn loss_kind(&self) -> LossKind {
        self.loss.map_or(self.method.recipe().default_loss(), RegressionLoss::kind)
    }

    /// The setting most likely behind a loss that became non-finite.
    pub(super) fn likely_culprit(&self) -> String {
        if self.lambda1 > 100.0 || self.lambda2 > 100.0 || self.lambda3 > 100.0 {
            format!(
                "--lambda1 {} / --lambda2 {} / --lambda3 {} are large; try smaller weights",
                self.lambda1, self.lambda2, self.lambda3
            )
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
        let mut settings: Vec<&str> = value.as_object().unwrap().keys().map(String::as_str).collect();
        settings.extend(crate::run::RUN_FACTS);
        settings.sort();
        let mut known = crate::run::config_key_names();
        known.sort();
        assert_eq!(settings, known);
        // Each setting's value has the shape the run folder expects (a null where it may be one).
        for (key, shape) in crate::run::CONFIG_KEYS.iter().filter(|(k, _)| !crate::run::RUN_FACTS.contains(k)) {
            assert!(shape.holds(&value[key]), "{key}: {} is not {shape:?}", value[key]);
        }
        // And a null only where the setting may be absent: every other shape refuses one.
        let nullable = ["angle_scale", "intensity_max", "curriculum_round", "loss", "init_from"];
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
        let saved = TrainConfig { epochs: 7, advbn_epochs: 3, lr: 0.01, out: dir.clone(), ..TrainConfig::default() };
        std::fs::write(dir.join(crate::run::CONFIG), serde_json::to_string(&saved).unwrap()).unwrap();
        std::fs::write(dir.join(crate::run::CHECKPOINT), b"").unwrap();
        let requested = TrainConfig { epochs: 9, out: dir.clone(), ..TrainConfig::default() };
        assert_eq!(TrainConfig::for_resume(&requested, &["out"]).unwrap(), saved);
        let more = TrainConfig::for_resume(&requested, &["out", "epochs"]).unwrap();
        assert_eq!(more, TrainConfig { epochs: 9, ..saved.clone() });
        let err = TrainConfig::for_resume(&requested, &["lr"]).unwrap_err().to_string();
        assert!(err.contains("--lr 0.001 (the run has 0.01)"), "{err}");
        std::fs::remove_dir_all(dir).unwrap();
    }
}
