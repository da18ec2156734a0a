//! Training methods as recipes: each is one file saying what it is (its [`Facts`]), what its
//! network and compiled programs are ([`Recipe`]), and how each epoch goes ([`Plans`]: a plan
//! of steps as values, and a typed state between epochs that the checkpoint keeps). The loop
//! runs the plans. Registering one is its line in `methods!` below.

use serde::de::DeserializeOwned;
use serde::{Deserialize, Deserializer, Serialize, Serializer};

use super::TrainConfig;
use crate::error::{Error, Result};
use crate::graph::Mode;
use crate::input::InputStage;
use crate::models::{EVALUATE, Net, Session, TRAIN};
use crate::ops::nn::loss::LossKind;
use crate::perturb::Spec;

/// A method's fixed facts, as data.
#[derive(Clone, Copy, Debug)]
pub struct Facts {
    /// The name `--method` takes and `config.json` records.
    pub name: &'static str,
    /// One line for `--help`.
    pub about: &'static str,
    /// Whether its steps read the schedule's words (the images perturbed by the schedule, or by
    /// draws from it on the device); otherwise they are clean or the method's own specs.
    pub perturbs: bool,
    /// Whether a new best validation loss raises the intensity bound c.
    pub curriculum: bool,
    /// The regression loss without `--loss`.
    pub default_loss: LossKind,
    /// The `config.json` sections of method settings it takes (each a [`Section`](crate::train::Section)'s name);
    /// another method's settings changed from their defaults are refused.
    pub sections: &'static [&'static str],
    /// Whether it trains a throttle output (`--outputs steering,throttle`) beside steering:
    /// every method whose steps run the network's own losses.
    pub throttle: bool,
}

/// How a run of the method is laid out in epochs.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Epochs {
    /// Epochs a run trains.
    pub total: usize,
    /// The first epoch whose weights may become the run's model (the best validation loss is
    /// forgotten there: a method whose own phase follows a pretraining one).
    pub selection_starts: usize,
}

/// What a training method is: its facts, its network and compiled programs, its epochs.
pub trait Recipe: Sync {
    fn facts(&self) -> &'static Facts;
    /// The network this method trains at `batch`, with its losses.
    fn network(&self, config: &TrainConfig, batch: usize) -> Result<Net>;

    /// Settings checked before any work starts, beyond those every method shares.
    fn check(&self, _: &TrainConfig) -> Result<()> {
        Ok(())
    }

    /// A new run's session before its first epoch (a method that starts from another run's
    /// weights loads them here).
    fn start(&self, _: &TrainConfig, _: &mut Session) -> Result<()> {
        Ok(())
    }

    /// Compile the session's [`TRAIN`] program for a run of `config`: the input stage, then
    /// forward, backward and Adam.
    fn compile(&self, _: &TrainConfig, session: &mut Session, input: &InputStage) -> Result<()> {
        let mut ops = input.ops(session, self.facts().perturbs);
        ops.extend(session.step_ops());
        session.compile(TRAIN, &ops)
    }

    /// Compile the session's [`EVALUATE`] program: the batch's clean images through the network
    /// in evaluation mode, with its losses (the validation loss).
    fn compile_validation(&self, session: &mut Session, input: &InputStage) -> Result<()> {
        let ops = [input.ops(session, false), session.forward_ops(Mode::Eval)].concat();
        session.compile(EVALUATE, &ops)
    }

    /// The backbone's layers this method trains for `config` (what evaluation builds).
    fn backbone(&self, config: &TrainConfig) -> Result<crate::models::Backbone> {
        config.backbone()
    }

    /// The epochs a run of `config` trains.
    fn epochs(&self, config: &TrainConfig) -> Epochs {
        Epochs { total: config.epochs, selection_starts: 0 }
    }

    /// Set `config` up for a benchmark of one representative epoch, and say which (0-based)
    /// is timed: by default two epochs, the second timed (the first also pays for the driver
    /// compiling every pipeline on first use).
    fn benchmark(&self, config: &mut TrainConfig) -> usize {
        config.epochs = 2;
        1
    }

    /// Spread a budget of `epochs` epochs over the method's own schedule (`compare` trains every
    /// method for the same number).
    fn fit_epochs(&self, config: &mut TrainConfig, epochs: usize) {
        config.epochs = epochs;
    }
}

/// What a method keeps between epochs: saved in the checkpoint as JSON, read back strictly at
/// resume (a state that does not parse or [`check`](MethodState::check) is refused, never
/// replaced by the start's).
pub trait MethodState: Serialize + DeserializeOwned + Default {
    /// Whether the values make sense (a parsed state can still be out of range).
    fn check(&self) -> std::result::Result<(), String> {
        Ok(())
    }
}

/// The state of a method that keeps none.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct NoState {}
impl MethodState for NoState {}

/// How each epoch of a method goes: a plan of steps from its state, then its own bookkeeping.
pub trait Plans: Recipe {
    type State: MethodState;

    /// Epoch `epoch`'s steps: by default the training frames shuffled, `batch` at a time (a
    /// last partial batch dropped), each a step of [`TRAIN`] with the schedule's images where
    /// the method perturbs and clean ones otherwise.
    fn plan(&self, config: &TrainConfig, train: &[usize], epoch: usize, _state: &Self::State) -> Plan {
        let images = if self.facts().perturbs { Images::Schedule } else { Images::Clean };
        Plan::of_frames(&super::shuffled(train, config.seed, epoch), config.batch_size, TRAIN, images)
    }

    /// After an epoch's steps, before its validation: the method's own bookkeeping.
    fn epoch_end(&self, _: EpochEnd<'_>, _state: &mut Self::State) -> Result<()> {
        Ok(())
    }
}

/// How a step's images are made from its frames.
#[derive(Clone, Debug, PartialEq)]
pub enum Images {
    /// The clean frames.
    Clean,
    /// The schedule's words for the step (the curriculum's c): the program perturbs by them or
    /// draws from them.
    Schedule,
    /// Each frame perturbed by its own spec.
    Fixed(Vec<Spec>),
}

/// One training step: which frames, how their images are made, which compiled program runs.
#[derive(Clone, Debug, PartialEq)]
pub struct Step {
    pub frames: Vec<usize>,
    pub images: Images,
    pub program: &'static str,
}

/// An epoch's steps, in order.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Plan {
    pub steps: Vec<Step>,
}

impl Plan {
    /// `frames` in order, `batch` at a time (a last partial batch dropped), every step of
    /// `program` with `images`.
    pub fn of_frames(frames: &[usize], batch: usize, program: &'static str, images: Images) -> Plan {
        let steps = frames.chunks_exact(batch).map(|f| Step { frames: f.to_vec(), images: images.clone(), program });
        Plan { steps: steps.collect() }
    }

    /// `images` (a frame and its spec each) in order, `batch` at a time (a last partial batch
    /// dropped), every step of `program`.
    pub fn of_specs(images: &[(usize, Spec)], batch: usize, program: &'static str) -> Plan {
        let steps = images.chunks_exact(batch).map(|chunk| {
            let (frames, specs) = chunk.iter().copied().unzip();
            Step { frames, images: Images::Fixed(specs), program }
        });
        Plan { steps: steps.collect() }
    }
}

/// Run `step` on the session, with the step's schedule `words` where its images take them and
/// its frames mirrored where `mirrored` says (empty: none).
pub fn run_step(
    session: &mut Session,
    input: &InputStage,
    step: &Step,
    words: &[u32],
    mirrored: &[bool],
) -> Result<()> {
    input.set_frames(session, &step.frames, mirrored)?;
    match &step.images {
        Images::Clean => {}
        Images::Schedule => input.set_schedule(session, words)?,
        Images::Fixed(specs) => input.set_fixed_specs(session, specs)?,
    }
    session.train_step_of(step.program)
}

/// What [`Plans::epoch_end`] may use.
pub struct EpochEnd<'a> {
    pub config: &'a TrainConfig,
    pub run: &'a crate::run::RunDir,
    pub session: &'a mut Session,
    pub input: &'a InputStage,
    /// The training frames.
    pub train: &'a [usize],
    pub epoch: usize,
}

/// A method's [`Plans`] with its state as the checkpoint keeps it (JSON text), for the loop.
pub trait StatefulPlans: Sync {
    /// A new run's state.
    fn new_state(&self) -> String;
    /// Refuse a state that does not parse or check, naming what is wrong.
    fn check_state(&self, text: &str) -> Result<()>;
    fn plan(&self, config: &TrainConfig, train: &[usize], epoch: usize, state: &str) -> Result<Plan>;
    fn epoch_end(&self, end: EpochEnd<'_>, state: &mut String) -> Result<()>;
}

impl<P: Plans> StatefulPlans for P {
    fn new_state(&self) -> String {
        serde_json::to_string(&P::State::default()).expect("a method's state serialises")
    }
    fn check_state(&self, text: &str) -> Result<()> {
        read_state::<P>(self, text).map(|_| ())
    }
    fn plan(&self, config: &TrainConfig, train: &[usize], epoch: usize, state: &str) -> Result<Plan> {
        Ok(Plans::plan(self, config, train, epoch, &read_state::<P>(self, state)?))
    }
    fn epoch_end(&self, end: EpochEnd<'_>, state: &mut String) -> Result<()> {
        let mut typed = read_state::<P>(self, state)?;
        Plans::epoch_end(self, end, &mut typed)?;
        *state = serde_json::to_string(&typed).expect("a method's state serialises");
        Ok(())
    }
}

/// The state in `text`; an empty text (a checkpoint written before its method kept state) is
/// the start's.
fn read_state<P: Plans>(method: &P, text: &str) -> Result<P::State> {
    if text.is_empty() {
        return Ok(P::State::default());
    }
    let name = method.facts().name;
    let bad = |what: String| Error::invalid(format!("the checkpoint's {name} state {text:?}: {what}"));
    let state: P::State = serde_json::from_str(text).map_err(|e| bad(e.to_string()))?;
    state.check().map_err(bad)?;
    Ok(state)
}

/// A registered training method.
#[derive(Clone, Copy)]
pub struct Method {
    recipe: &'static dyn Recipe,
    plans: &'static dyn StatefulPlans,
}

mod chains;

pub use advbn::AdvBnSettings;
pub use augmix::AugMixSettings;
pub use autojoin::JointSettings;
pub use shen::ShenSettings;

macro_rules! methods {
    ($($module:ident :: $recipe:ident),* $(,)?) => {
        $(mod $module;)*
        /// Every training method, in the order `--help` lists them.
        pub static METHODS: &[Method] = &[$(Method { recipe: &$module::$recipe, plans: &$module::$recipe }),*];
    };
}

methods! {
    standard::Standard,
    fsri::Fsri,
    autojoin::AutoJoin,
    autojoin_fuse::AutoJoinFuse,
    maxup::MaxUp,
    augmix::AugMix,
    augmax::AugMax,
    shen::Shen,
    advbn::AdvBn,
}

/// A recipe's session on `backend` over `frames` synthetic frames, compiled for batch `batch`
/// (what the recipes' unit tests start from).
#[cfg(test)]
fn test_session(
    recipe: &dyn Recipe,
    config: &TrainConfig,
    backend: crate::ops::Backend,
    frames: usize,
    batch: usize,
) -> (crate::data::Dataset, Session, InputStage) {
    let source = crate::data::Source::Synthetic { count: frames, seed: 2 };
    let (data, _) = crate::data::load(&source, &crate::data::LoadOptions::default()).unwrap();
    let adam = crate::ops::nn::adam::AdamConfig { lr: config.lr, ..Default::default() };
    let mut session = Session::new(backend, recipe.network(config, batch).unwrap(), 1, adam).unwrap();
    let input = InputStage::new(&mut session, &data, batch).unwrap();
    recipe.compile(config, &mut session, &input).unwrap();
    (data, session, input)
}

/// One step of [`TRAIN`] on `frames` with the schedule's `words` (what the recipes' unit tests
/// run).
#[cfg(test)]
fn schedule_step(session: &mut Session, input: &InputStage, frames: &[usize], words: &[u32]) -> Result<()> {
    run_step(session, input, &Step { frames: frames.to_vec(), images: Images::Schedule, program: TRAIN }, words, &[])
}

impl Method {
    pub fn parse(name: &str) -> Result<Method> {
        METHODS.iter().copied().find(|m| m.name() == name).ok_or_else(|| {
            let names: Vec<&str> = METHODS.iter().map(|m| m.name()).collect();
            Error::setting("--method", format!("unknown method {name:?}; use one of {}", names.join(", ")))
        })
    }
    pub fn name(self) -> &'static str {
        self.recipe.facts().name
    }
    pub fn recipe(self) -> &'static dyn Recipe {
        self.recipe
    }
    pub fn plans(self) -> &'static dyn StatefulPlans {
        self.plans
    }
}

impl PartialEq for Method {
    fn eq(&self, other: &Method) -> bool {
        self.name() == other.name()
    }
}

impl std::fmt::Display for Method {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

impl std::fmt::Debug for Method {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

impl crate::named::Named for Method {
    fn all() -> &'static [Method] {
        METHODS
    }
    fn name(self) -> &'static str {
        self.recipe.facts().name
    }
    fn about(self) -> &'static str {
        self.recipe.facts().about
    }
}

impl Serialize for Method {
    fn serialize<S: Serializer>(&self, s: S) -> std::result::Result<S::Ok, S::Error> {
        s.serialize_str(self.name())
    }
}

impl<'de> Deserialize<'de> for Method {
    fn deserialize<D: Deserializer<'de>>(d: D) -> std::result::Result<Method, D::Error> {
        let name = String::deserialize(d)?;
        Method::parse(&name).map_err(serde::de::Error::custom)
    }
}
