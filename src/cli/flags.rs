//! The flags that set the library's settings: `train`'s (a [`TrainConfig`]), the data loading
//! every command that reads a source takes (a [`LoadOptions`]), and `compare`'s and `ablate`'s
//! shared ones. Help lives here; defaults are the library's own values, read from its
//! `Default`s, never written twice.

use std::path::PathBuf;

use autojoin::compare::{CompareConfig, Shared};
use autojoin::data::{Cameras, LoadOptions, SplitMode};
use autojoin::frame::Crop;
use autojoin::graph::Precision;
use autojoin::models::{Model, Output};
use autojoin::named::Named;
use autojoin::run::{AngleUnit, Contract};
use autojoin::train::{
    AdvBnSettings, AugMixSettings, JointSettings, Method, Preset, RegressionLoss, ShenSettings, TrainConfig,
};
use clap::builder::{PossibleValue, PossibleValuesParser, TypedValueParser};

/// A value parser for a library [`Named`] type: its names, each with its line of help.
pub fn choice<T: Named + Send + Sync>() -> impl TypedValueParser<Value = T> {
    let values = T::all().iter().map(|v| PossibleValue::new(v.name()).help(v.about()));
    PossibleValuesParser::new(values).map(|name: String| {
        T::all().iter().copied().find(|v| v.name() == name).expect("clap accepts listed names only")
    })
}

fn train() -> TrainConfig {
    TrainConfig::default()
}

fn load() -> LoadOptions {
    LoadOptions::default()
}

/// How a source's files are read.
#[derive(clap::Args, Clone, Debug)]
pub struct LoadFlags {
    /// Skip missing or corrupt images and malformed lines (and say which).
    #[arg(long)]
    skip_bad: bool,
    /// The steering-wheel degrees a recorded steering of 1.0 stands for, in Udacity simulator
    /// logs and DonkeyCar tubs (which record steering in [-1, 1]); default 376.5, the
    /// simulator car's 25 degrees of road wheel times the steering ratio 15.06.
    #[arg(long, allow_negative_numbers = true)]
    angle_scale: Option<f32>,
    /// Udacity simulator logs: train on the center camera only, or on all three (the side
    /// images' steering moved by --side-offset; they only ever train).
    #[arg(long, value_parser = choice::<Cameras>(), default_value = load().cameras.name())]
    cameras: Cameras,
    /// With --cameras all: the steering added to the left camera's images and taken from the
    /// right camera's, in the log's [-1, 1] unit.
    #[arg(long, default_value_t = load().side_offset, allow_negative_numbers = true)]
    side_offset: f32,
    /// Pixels cut from the recorded frame before its resize to 200 x 66: TOP,BOTTOM (the sky,
    /// the car's hood) or TOP,BOTTOM,LEFT,RIGHT. Kept in the run: evaluation, predict and
    /// export feed its model frames cut the same way.
    #[arg(long, value_parser = |s: &str| Crop::parse(s))]
    crop: Option<Crop>,
}

impl LoadFlags {
    pub fn options(&self) -> LoadOptions {
        LoadOptions {
            skip_bad: self.skip_bad,
            angle_scale: self.angle_scale,
            cameras: self.cameras,
            side_offset: self.side_offset,
            crop: self.crop,
        }
    }
}

/// Every setting of a training run.
#[derive(clap::Args, Clone, Debug)]
pub struct TrainFlags {
    /// synthetic, synthetic:COUNT, or a recording: a SullyChen folder, a .csv index, the
    /// AutoJoin authors' folder, a Udacity simulator log (driving_log.csv or its folder) or a
    /// DonkeyCar tub (docs/data.md).
    #[arg(long, default_value_t = train().data)]
    data: String,
    /// The training method.
    #[arg(long, value_parser = choice::<Method>(), default_value = train().method.name())]
    method: Method,
    /// The backbone: PilotNet or ResNet-50 (torchvision's).
    #[arg(long, value_parser = choice::<Model>(), default_value = train().model.name())]
    model: Model,
    /// Epochs to train (Shen et al. counts --rounds of --round-epochs instead, AdvBN
    /// --advbn-pretrain and --advbn-epochs).
    #[arg(long, default_value_t = train().epochs, allow_negative_numbers = true)]
    epochs: usize,
    /// The paper uses 124 (128 here) with --lr 1e-4 over hundreds of epochs; the defaults suit
    /// a short run (5 epochs in under a minute on the native CPU backend).
    #[arg(long, default_value_t = train().batch_size, allow_negative_numbers = true)]
    batch_size: usize,
    /// Adam's learning rate.
    #[arg(long, default_value_t = train().lr, allow_negative_numbers = true)]
    lr: f32,
    /// Weight of the reconstruction (MSE) loss.
    #[arg(long, default_value_t = train().joint.lambda1, allow_negative_numbers = true)]
    lambda1: f32,
    /// Weight of the regression (L1) loss.
    #[arg(long, default_value_t = train().joint.lambda2, allow_negative_numbers = true)]
    lambda2: f32,
    /// AutoJoin's feedback loop: weight of L1(head(encoder(reconstruction)), label), the encoder
    /// and head shared with the main pass (0: off).
    #[arg(long, default_value_t = train().joint.lambda3, allow_negative_numbers = true)]
    lambda3: f32,
    /// Seed of the train/validation/test split, the initial weights, the batch order and the
    /// perturbations.
    #[arg(long, default_value_t = train().seed, allow_negative_numbers = true)]
    seed: u64,
    /// Run folder.
    #[arg(long, default_value_os_t = train().out)]
    out: PathBuf,
    /// How the source's files are read (`--skip-bad`, and for recordings in [-1, 1]
    /// `--angle-scale`, `--cameras`, `--side-offset`).
    #[command(flatten)]
    load: LoadFlags,
    /// What the model predicts: steering, or steering,throttle (a second head on the encoder,
    /// trained on the throttle the recording holds: Udacity logs, DonkeyCar tubs, a CSV
    /// index's throttle column, the synthetic scenes).
    #[arg(long, value_delimiter = ',', value_parser = choice::<Output>(), default_value = "steering")]
    outputs: Vec<Output>,
    /// With --outputs steering,throttle: the weight of the throttle's L1 loss.
    #[arg(long, default_value_t = train().lambda_throttle, allow_negative_numbers = true)]
    lambda_throttle: f32,
    /// With --outputs steering,throttle: feed the recorded speed (a Udacity log's, over its top
    /// speed of 30 mph) to the throttle head beside the encoder's features.
    #[arg(long)]
    speed_input: bool,
    /// Mirror this share of each step's frames left-right, their angles negated (0: none; 0.5
    /// doubles the set's variety at no cost). On the GPU, in the input stage.
    #[arg(long, default_value_t = train().flip)]
    flip: f32,
    /// Draw each epoch's frames evenly over this many equal-width angle bins (a recording is
    /// mostly straight driving); see --balance-repeat. `data stats --balance` shows the effect.
    #[arg(long)]
    balance: Option<usize>,
    /// With --balance: the most times a rare bin's frame is drawn in one epoch.
    #[arg(long, default_value_t = train().balance_repeat)]
    balance_repeat: f32,
    /// Comma-separated op names the schedule draws from (default: the paper's 15): r_darker ...
    /// distort, the lighting changes shadow, glare, night, overexposure, or the groups `paper`
    /// (the 15) and `lighting` (the four): `--ops paper,lighting` trains on all 19.
    #[arg(long, value_delimiter = ',')]
    ops: Vec<String>,
    /// Intensities are uniform in [intensity-min, c), c the curriculum level.
    #[arg(long, default_value_t = train().intensity_min, allow_negative_numbers = true)]
    intensity_min: f32,
    /// Fix the upper intensity bound instead of following the curriculum.
    #[arg(long, allow_negative_numbers = true)]
    intensity_max: Option<f32>,
    /// A new best validation loss (which saves the model and raises c) must beat the best by
    /// more than this (0: any improvement counts).
    #[arg(long, default_value_t = train().curriculum_min_delta, allow_negative_numbers = true)]
    curriculum_min_delta: f32,
    /// Compare validation losses rounded to this many decimals, as the AutoJoin authors' code
    /// does (3: `round(loss, 3)` before its strict test); default: unrounded.
    #[arg(long)]
    curriculum_round: Option<u32>,
    /// Ablation: ops at random instead of every block of 15 images holding each op once.
    #[arg(long)]
    no_fs: bool,
    /// Ablation: intensities from the five Single levels instead of uniform.
    #[arg(long)]
    no_ri: bool,
    /// How frames are split into train, validation and test: contiguous blocks (a recorded
    /// drive's neighbouring frames are near-identical), random, the source's own, or auto (the
    /// source's own where it has one, else blocks for a folder or CSV index and random for the
    /// synthetic set).
    #[arg(long, value_parser = choice::<SplitMode>(), default_value = train().split.name())]
    split: SplitMode,
    /// The regression loss (default: the method's own, L1 for AutoJoin, Standard and FSRI,
    /// MSE for the baselines from Shen et al.'s code base: AugMix, MaxUp, AugMax).
    #[arg(long, value_parser = choice::<RegressionLoss>())]
    loss: Option<RegressionLoss>,
    /// AugMix only: `off` trains on one AugMix image with the task loss alone (the variant
    /// Shen et al. ran) instead of the clean image and two mixes with the consistency term.
    #[arg(long, default_value = if train().augmix.jsd { "on" } else { "off" },
          value_parser = clap::builder::BoolishValueParser::new(), action = clap::ArgAction::Set)]
    augmix_jsd: bool,
    /// Shen et al. only: rounds of training, each ending in a choice of every factor's hardest
    /// level (the run trains rounds x round-epochs epochs).
    #[arg(long, default_value_t = train().shen.rounds)]
    rounds: usize,
    /// Shen et al. only: epochs per round (each a pass over the clean set and its 9 copies).
    #[arg(long, default_value_t = train().shen.round_epochs)]
    round_epochs: usize,
    /// AdvBN only: epochs of phase 1 (Standard with BatchNorm) before the adversarial phase.
    #[arg(long, default_value_t = train().advbn.pretrain)]
    advbn_pretrain: usize,
    /// AdvBN only: epochs of phase 2 (frozen features, adversarial feature statistics).
    #[arg(long, default_value_t = train().advbn.epochs)]
    advbn_epochs: usize,
    /// `onnx:PATH`: start from a model trained elsewhere (its layers and weights; with
    /// --input-scale, --input-mean, --input-std, --angle-unit saying how it reads images and
    /// writes angles); any method but AdvBN, a decoder attached at --encoder-output for
    /// AutoJoin. AdvBN only, a run folder: skip phase 1 and start phase 2 from that run's best
    /// weights (a Standard run of the same backbone; BatchNorms it lacks start as the identity).
    #[arg(long)]
    init_from: Option<String>,
    #[command(flatten)]
    contract: ContractFlags,
    /// How activations are stored: f16 halves their memory (arithmetic, gradients, weights and
    /// Adam's state stay f32); needs an adapter with SHADER_F16. Evaluation runs f32.
    #[arg(long, value_parser = choice::<Precision>(), default_value = train().precision.name())]
    precision: Precision,
}

impl TrainFlags {
    pub fn config(&self) -> TrainConfig {
        let f = self.clone();
        let (onnx_from, advbn_from) = match f.init_from.as_deref().map(|v| (v.strip_prefix(ONNX_PREFIX), v)) {
            Some((Some(model), _)) => (Some(PathBuf::from(model)), None),
            Some((None, run)) => (None, Some(PathBuf::from(run))),
            None => (None, None),
        };
        TrainConfig {
            data: f.data,
            method: f.method,
            model: f.model,
            epochs: f.epochs,
            batch_size: f.batch_size,
            lr: f.lr,
            seed: f.seed,
            out: f.out,
            load: f.load.options(),
            outputs: f.outputs,
            lambda_throttle: f.lambda_throttle,
            speed_input: f.speed_input,
            flip: f.flip,
            balance: f.balance,
            balance_repeat: f.balance_repeat,
            ops: f.ops,
            intensity_min: f.intensity_min,
            intensity_max: f.intensity_max,
            curriculum_min_delta: f.curriculum_min_delta,
            curriculum_round: f.curriculum_round,
            no_fs: f.no_fs,
            no_ri: f.no_ri,
            split: f.split,
            loss: f.loss,
            precision: f.precision,
            joint: JointSettings { lambda1: f.lambda1, lambda2: f.lambda2, lambda3: f.lambda3 },
            augmix: AugMixSettings { jsd: f.augmix_jsd },
            shen: ShenSettings { rounds: f.rounds, round_epochs: f.round_epochs },
            advbn: AdvBnSettings { pretrain: f.advbn_pretrain, epochs: f.advbn_epochs, init_from: advbn_from },
            onnx: f.contract.contract(onnx_from),
            imported: None,
        }
    }
}

/// The prefix of a model file in place of a run folder.
pub const ONNX_PREFIX: &str = "onnx:";

/// How a model trained elsewhere reads images and writes angles (see docs/models.md, "Models
/// from elsewhere").
#[derive(clap::Args, Clone, Debug)]
pub struct ContractFlags {
    /// The model's input is (scale x - mean) / std of RGB x in [0, 1]: 255 for a model fed
    /// 8-bit pixels.
    #[arg(long, default_value_t = Contract::default().input_scale)]
    input_scale: f32,
    /// The mean subtracted after --input-scale: one value or R,G,B.
    #[arg(long, value_delimiter = ',', default_value = "0,0,0", allow_negative_numbers = true)]
    input_mean: Vec<f32>,
    /// The deviation divided by after the mean: one value or R,G,B.
    #[arg(long, value_delimiter = ',', default_value = "1,1,1")]
    input_std: Vec<f32>,
    /// What the model's output means.
    #[arg(long, value_parser = choice::<AngleUnit>(), default_value = Contract::default().angle_unit.name())]
    angle_unit: AngleUnit,
    /// With --angle-unit normalised: the road-wheel degrees of an output of 1.
    #[arg(long)]
    angle_max: Option<f32>,
    /// The tensor where the model's encoder ends and its regression head begins (AutoJoin's
    /// decoder reads it); default: the input of its first Flatten or Reshape.
    #[arg(long)]
    encoder_output: Option<String>,
}

impl ContractFlags {
    /// The contract of the model at `path`.
    pub fn contract(&self, path: Option<PathBuf>) -> Contract {
        Contract {
            path,
            input_scale: self.input_scale,
            input_mean: self.input_mean.clone(),
            input_std: self.input_std.clone(),
            angle_unit: self.angle_unit,
            angle_max: self.angle_max,
            encoder_output: self.encoder_output.clone(),
        }
    }
}

/// The settings every run of a comparison (or ablation) shares.
#[derive(clap::Args, Clone, Debug)]
pub struct SharedFlags {
    /// The data source every run trains on (train's default): see `train --data`.
    #[arg(long)]
    data: Option<String>,
    /// How the source's files are read.
    #[command(flatten)]
    load: LoadFlags,
    /// Epochs every run trains (train's default).
    #[arg(long)]
    epochs: Option<usize>,
    /// Images per batch (train's default).
    #[arg(long)]
    batch_size: Option<usize>,
    /// Adam's learning rate (train's default).
    #[arg(long)]
    lr: Option<f32>,
    /// Seed of every run (train's default).
    #[arg(long, conflicts_with = "seeds")]
    seed: Option<u64>,
    /// Train every method once per seed (comma-separated: `--seeds 0,1,2`), into
    /// DIR/<method>-seed<S>/, and table each method's mean over them ± its standard error.
    #[arg(long, value_delimiter = ',')]
    seeds: Vec<u64>,
    /// The backbone every run trains.
    #[arg(long, value_parser = choice::<Model>(), default_value = Shared::default().model.name())]
    model: Model,
    /// Comma-separated: clean, single, combined, unseen, rain, lighting, fgsm, pgd.
    #[arg(long, default_value_t = Shared::default().suites)]
    suites: String,
    /// At most this many test frames per evaluation (default: the whole test split).
    #[arg(long)]
    limit: Option<usize>,
    /// Start every run from a named set of settings (those given here still win).
    #[arg(long, value_parser = choice::<Preset>())]
    preset: Option<Preset>,
    /// One regression loss for every run (default: each method's own, MSE for the baselines
    /// from Shen et al.'s code base, L1 otherwise).
    #[arg(long, value_parser = choice::<RegressionLoss>())]
    loss: Option<RegressionLoss>,
    /// How every run stores activations (see `train --precision`).
    #[arg(long, value_parser = choice::<Precision>(), default_value = Shared::default().precision.name())]
    precision: Precision,
    /// Where each run (`DIR/<name>/`) and the comparison files go.
    #[arg(long, default_value_os_t = Shared::default().out)]
    out: PathBuf,
}

impl SharedFlags {
    pub fn shared(&self) -> Shared {
        let f = self.clone();
        Shared {
            data: f.data,
            load: f.load.options(),
            epochs: f.epochs,
            batch_size: f.batch_size,
            lr: f.lr,
            seed: f.seed,
            seeds: f.seeds,
            model: f.model,
            suites: f.suites,
            limit: f.limit,
            preset: f.preset,
            loss: f.loss,
            precision: f.precision,
            out: f.out,
        }
    }
}

/// What `compare` compares.
#[derive(clap::Args, Clone, Debug)]
pub struct CompareFlags {
    /// Methods to train and compare, comma-separated.
    #[arg(long, value_delimiter = ',', value_parser = choice::<Method>(), default_values_t = CompareConfig::default().methods)]
    methods: Vec<Method>,
    /// Compare these run folders (each finished by `autojoin train`) instead of training.
    #[arg(long, value_delimiter = ',')]
    runs: Vec<PathBuf>,
    #[command(flatten)]
    shared: SharedFlags,
}

impl CompareFlags {
    pub fn config(&self) -> CompareConfig {
        CompareConfig { methods: self.methods.clone(), runs: self.runs.clone(), shared: self.shared.shared() }
    }
}

/// A model trained elsewhere, imported into a run folder that every command then takes as
/// `--run`.
#[derive(clap::Args, Clone, Debug)]
pub struct ImportFlags {
    /// `onnx:PATH`: a model trained elsewhere (PyTorch's `torch.onnx.export`, Keras through
    /// tf2onnx), read with --input-scale, --input-mean, --input-std and --angle-unit and
    /// imported into a run folder (--import-to); see docs/models.md.
    #[arg(long)]
    model: Option<String>,
    /// With --model: the run folder it is imported into (default runs/<file stem>; a folder
    /// holding the same import is taken as it is, any other run refused).
    #[arg(long, requires = "model")]
    import_to: Option<PathBuf>,
    #[command(flatten)]
    contract: ContractFlags,
}

impl ImportFlags {
    /// Whether a model comes from elsewhere (`--model`).
    pub fn imports(&self) -> bool {
        self.model.is_some()
    }

    /// The run folder `--model` is imported into (its test split that of `data`, the synthetic
    /// set by default, as `train` splits it); none without `--model`, where the contract's flags
    /// are refused.
    pub fn run_folder(&self, data: Option<&str>, load: &LoadOptions) -> autojoin::Result<Option<PathBuf>> {
        let Some(model) = &self.model else {
            if self.contract.contract(None) != Contract::default() {
                return Err(autojoin::Error::setting(
                    "--input-scale",
                    "--input-scale, --input-mean, --input-std, --angle-unit, --angle-max and --encoder-output describe an \
                     imported model (--model onnx:PATH); a run keeps its own",
                ));
            }
            return Ok(None);
        };
        let path = model.strip_prefix(ONNX_PREFIX).ok_or_else(|| {
            autojoin::Error::setting("--model", format!("--model {model}: a model file is given as onnx:PATH"))
        })?;
        let path = PathBuf::from(path);
        if !path.is_file() {
            return Err(autojoin::Error::setting("--model", format!("--model onnx:{}: no such file", path.display())));
        }
        let defaults = TrainConfig::default();
        let request = autojoin::import::ImportRequest {
            out: self.import_to.clone().unwrap_or_else(|| autojoin::import::default_folder(&path)),
            contract: self.contract.contract(Some(path)),
            data: data.map_or(defaults.data.clone(), String::from),
            load: load.clone(),
            seed: defaults.seed,
            split: defaults.split,
            batch_size: defaults.batch_size,
        };
        let run = autojoin::import::onnx(&request)?;
        eprintln!(
            "imported {model} into {} (its test split: {}'s, seed {})",
            run.display(),
            request.data,
            request.seed
        );
        Ok(Some(run))
    }
}

/// The model a command uses: a run folder's (`--run`), or one trained elsewhere (`--model`).
#[derive(clap::Args, Clone, Debug)]
pub struct ModelFlags {
    /// The run folder (`train --out`) whose best model is used.
    #[arg(long, required_unless_present = "model", conflicts_with = "model")]
    run: Option<PathBuf>,
    #[command(flatten)]
    imported: ImportFlags,
}

impl ModelFlags {
    /// Whether the model comes from elsewhere (`--model`).
    pub fn imports(&self) -> bool {
        self.imported.imports()
    }

    /// The run folder: `--run`, or `--model` imported (see [`ImportFlags::run_folder`]).
    pub fn run_folder(&self, data: Option<&str>, load: &LoadOptions) -> autojoin::Result<PathBuf> {
        Ok(match self.imported.run_folder(data, load)? {
            Some(run) => run,
            None => self.run.clone().expect("clap requires --run or --model"),
        })
    }
}
