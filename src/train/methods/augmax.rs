//! AugMax (Wang et al. 2021) for a regressor: per image, the AugMix image of one set of three
//! chains (x_mix) and the worst mix of another set, x_max = (1 - m) x + m sum_j softmax(q)_j c_j,
//! found by 5 steps of sign ascent with step 0.1 on (m, q) from m ~ U[0, 1), q ~ U[0, 1)^3.
//! The inner steps run on a twin of the network at batch B (the same parameters, evaluation
//! mode, the task loss, input gradient only); the chain rule from the input gradient to (m, q)
//! is a GPU reduction (`ops::augmax`). Then one pass over [x, x_mix, x_max] (3B): task loss on
//! the clean image + 10 x consistency. All in one step program.
//!
//! DuBIN (AugMax's normalisation) applies to networks with normalisation layers: ResNet-50 trains
//! with it (`ResNetNorm::DuBin`), the clean and AugMix views through the main BatchNorm of every
//! DualBN, the worst mix through the auxiliary one, the inner steps on the auxiliary one and
//! evaluation on the main one, as the original routes them. PilotNet has no normalisation, so
//! AugMax trains it as it is (the paper's "AugMax without DuBIN" ablation), which keeps every
//! method on the same PilotNet network and checkpoint layout.

use super::{Facts, NoState, Plans, Recipe};
use super::chains::{chain_ops, clean_ops, compile_clean_validation, view_of};
use crate::error::{Error, Result};
use crate::frame;
use crate::graph::{Mode, Route};
use crate::input::InputStage;
use crate::models::{Backbone, Net, Objective, Session, TRAIN};
use crate::ops::augment::augmax::{AUGMAX_STATE, AugMaxAscend, AugMaxStart};
use crate::ops::augment::augmix::{MIX_WEIGHTS, Mix, MixWeights};
use crate::ops::nn::elementwise::Elementwise;
use crate::ops::nn::loss::LossKind;
use crate::ops::{DType, Op, View};
use crate::train::TrainConfig;

pub struct AugMax;

/// The consistency weight.
pub const LAMBDA: f32 = 10.0;
/// Sign-ascent steps on (m, q), and their size.
pub const STEPS: usize = 5;
pub const ALPHA: f32 = 0.1;
/// Views of each image: clean, AugMix, AugMax (the first two through DuBIN's main BatchNorms).
const VIEWS: usize = 3;
const MIX_VIEW: usize = 1;
const MAX_VIEW: usize = 2;
/// DuBIN's routes: training (clean and AugMix views main, the worst mix auxiliary), and the
/// inner steps.
const TRAINING: Route = Route { main: 2, of: VIEWS };
const INNER: Route = Route::AUX;

/// The network AugMax trains for `config`, its DualBNs routed by `route`: ResNet with DuBIN.
fn backbone(config: &TrainConfig, route: Route) -> Result<Backbone> {
    Ok(match config.backbone()? {
        Backbone::ResNet(shape) => Backbone::ResNet(shape.dubin(route)),
        other => other,
    })
}

/// The twin the inner steps run on.
pub const ATTACKER: &str = "augmax attacker";
const STATE: &str = "augmax state";
const WEIGHTS: &str = "augmax weights";
const MIX_WEIGHTS_BUFFER: &str = "augmax augmix weights";

/// The step's ops up to the worst mix: the clean batch (view 0), the AugMix image (view 1),
/// then `steps` sign-ascent steps on (m, q) on the attacker twin. Returns them and the mix of
/// the (m, q) they end with, to point at its destination.
fn worst_mix_ops(
    config: &TrainConfig,
    session: &mut Session,
    input: &InputStage,
    steps: usize,
) -> Result<(Vec<Op>, Mix)> {
    let b = input.batch;
    let mut attacker = backbone(config, INNER)?.net(b, Objective::Regression, config.loss_kind(), false)?;
    attacker.graph.want_grad(attacker.tensors.image);
    let main_labels = session.built.value(session.net.label);
    let twin = session.add_twin(ATTACKER, attacker)?;
    let twin_image = twin.built.value(twin.net.image);
    let twin_grad = twin.built.grad(twin.net.image).ok_or_else(|| Error::invalid("AugMax needs the input gradient"))?;
    // The twin's labels: the first block of the network's (every block holds the batch's).
    let labels = Elementwise::scale(main_labels, twin.built.value(twin.net.label), b, 1.0);
    let mut inner = twin.built.forward(Mode::Eval, true, false);
    inner.extend(twin.built.backward(Mode::Eval, false));

    let (mut ops, clean) = clean_ops(session, input, true)?;
    ops.push(labels);
    // An AugMix image from the second set of chains.
    let mix_weights = View::whole(session.scratch(MIX_WEIGHTS_BUFFER, b * MIX_WEIGHTS, DType::F32)?);
    let chains = chain_ops(session, input, 1, &mut ops)?;
    ops.push(MixWeights { schedule: input.schedule(), weights: mix_weights, batch: b, image: 1 }.op());
    let out = view_of(session, input, MIX_VIEW);
    ops.push(Mix { batch: b, len: frame::LEN, weights: mix_weights, x: clean, chains, out }.op());
    // The worst mix of the first set.
    let state = View::whole(session.scratch(STATE, b * AUGMAX_STATE, DType::F32)?);
    let weights = View::whole(session.scratch(WEIGHTS, b * MIX_WEIGHTS, DType::F32)?);
    let chains = chain_ops(session, input, 0, &mut ops)?;
    ops.push(AugMaxStart { schedule: input.schedule(), state, weights, batch: b }.op());
    let mix = Mix { batch: b, len: frame::LEN, weights, x: clean, chains, out: twin_image };
    for _ in 0..steps {
        ops.push(mix.clone().op());
        ops.extend(inner.iter().cloned());
        let len = frame::LEN;
        ops.push(AugMaxAscend { batch: b, len, grad: twin_grad, x: clean, chains, state, weights, alpha: ALPHA }.op());
    }
    Ok((ops, mix))
}

impl Recipe for AugMax {
    fn facts(&self) -> &'static Facts {
        &Facts {
            name: "augmax",
            about: "AugMax: the worst mix of random op chains (5 sign-ascent steps), an AugMix image and the clean one, task loss + 10 x consistency (MSE by default)",
            perturbs: true,
            curriculum: false,
            default_loss: LossKind::Mse,
            sections: &[],
            throttle: false,
        }
    }
    fn network(&self, config: &TrainConfig, batch: usize) -> Result<Net> {
        let objective = Objective::Consistency { lambda: LAMBDA, views: VIEWS };
        backbone(config, TRAINING)?.net(VIEWS * batch, objective, config.loss_kind(), false)
    }
    fn backbone(&self, config: &TrainConfig) -> Result<Backbone> {
        backbone(config, Route::MAIN)
    }

    fn compile(&self, config: &TrainConfig, session: &mut Session, input: &InputStage) -> Result<()> {
        let (mut ops, mut worst) = worst_mix_ops(config, session, input, STEPS)?;
        worst.out = view_of(session, input, MAX_VIEW);
        ops.push(worst.op());
        ops.extend(session.step_ops());
        session.compile(TRAIN, &ops)
    }

    fn compile_validation(&self, session: &mut Session, input: &InputStage) -> Result<()> {
        compile_clean_validation(session, input)
    }
}

impl Plans for AugMax {
    type State = NoState;
}

#[cfg(test)]
mod tests {
    use super::*;

    /// ResNet-50 trains with DuBIN (IBN-a's layout: an InstanceNorm in bn1 of stages 1-3 only,
    /// DualBNs everywhere) and is evaluated on a network with the same parameters, so its
    /// checkpoint loads there; PilotNet stays as it is.
    #[test]
    fn resnet_trains_with_dubin_and_evaluates_on_the_same_parameters() {
        let config = TrainConfig { model: Model::Resnet50, ..TrainConfig::default() };
        let train = AugMax.network(&config, 2).unwrap();
        let params = &train.graph.params;
        for name in [
            "bn1.bn.1.bias",
            "layer1.0.bn1.IN.weight",
            "layer3.5.bn1.BN.bn.1.running_var",
            "layer4.0.bn1.bn.0.weight",
            "layer2.0.downsample.1.bn.0.num_batches_tracked",
        ] {
            assert!(params.by_name(name).is_some(), "{name}");
        }
        for name in ["layer4.0.bn1.IN.weight", "layer1.0.bn2.IN.weight", "bn1.weight"] {
            assert!(params.by_name(name).is_none(), "{name}");
        }
        let names = |net: &Net| net.graph.params.iter().map(|(_, p)| p.name.clone()).collect::<Vec<_>>();
        let config = |model| TrainConfig { model, ..TrainConfig::default() };
        let evaluated =
            AugMax.backbone(&config(Model::Resnet50)).unwrap().net(5, Objective::Regression, LossKind::L1, false).unwrap();
        assert_eq!(names(&train), names(&evaluated));
        assert_eq!(AugMax.backbone(&config(Model::Pilotnet)).unwrap(), Backbone::PilotNet);
    }
    use crate::device::DeviceChoice;
    use crate::models::Model;
    use crate::perturb::Schedule;

    /// On a model trained for a few steps, the inner steps raise the task loss of the mixed
    /// image, on average over a batch: the loss of the starting mix against that of the mix
    /// after `STEPS` steps, with the same chains and start.
    #[test]
    fn the_inner_steps_raise_the_loss_of_a_trained_model() {
        let config = TrainConfig { method: crate::train::Method::parse("augmax").unwrap(), ..TrainConfig::default() };
        let b = 8;
        let backend = DeviceChoice::Gpu.open().unwrap();
        let (_, mut session, input) = super::super::test_session(&AugMax, &config, backend, 48, b);
        let schedule = Schedule::autojoin(3);
        let batches: Vec<Vec<usize>> = (0..3).map(|k| (k * b..(k + 1) * b).collect()).collect();
        for (step, batch) in batches.iter().cycle().take(8).enumerate() {
            super::super::schedule_step(&mut session, &input, batch, &schedule.words(0, step as u32, b as u32)).unwrap();
        }
        let mut probe_loss = |steps: usize, batch: &[usize], words: &[u32]| -> f32 {
            let (mut ops, mix) = worst_mix_ops(&config, &mut session, &input, steps).unwrap();
            ops.push(mix.op());
            let twin = session.twin(ATTACKER).unwrap();
            ops.extend(twin.built.forward(Mode::Eval, false, false));
            let losses = twin.built.buffers.losses;
            session.compile("probe", &ops).unwrap();
            input.set_batch(&mut session, batch).unwrap();
            input.set_schedule(&mut session, words).unwrap();
            session.run("probe").unwrap();
            session.backend.read_f32(losses).unwrap()[0]
        };
        let (mut before, mut after) = (0.0, 0.0);
        for (k, batch) in batches.iter().enumerate() {
            let words = schedule.words(1, k as u32, b as u32);
            before += probe_loss(0, batch, &words);
            after += probe_loss(STEPS, batch, &words);
        }
        let n = batches.len() as f32;
        assert!(after > before, "mean task loss {} at the start, {} after {STEPS} steps", before / n, after / n);
    }
}
