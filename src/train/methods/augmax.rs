//! AugMax (Wang et al. 2021) for a regressor: per image, the AugMix image of one set of three
//! chains (x_mix) and the worst mix of another set, x_max = (1 - m) x + m sum_j softmax(q)_j c_j,
//! found by 5 steps of sign ascent with step 0.1 on (m, q) from m ~ U[0, 1), q ~ U[0, 1)^3.
//! The inner steps run on a twin of the network at batch B (the same parameters, evaluation
//! mode, the task loss, input gradient only); the chain rule from the input gradient to (m, q)
//! is a GPU reduction (`ops::augmax`). Then one pass over [x, x_max, x_mix] (3B): task loss on
//! the clean image + 10 x consistency. All in one step program.
//!
//! DuBIN (AugMax's normalisation) applies to networks with normalisation layers; PilotNet has
//! none, so AugMax trains it as it is (the paper's "AugMax without DuBIN" ablation), which keeps
//! every method on the same network and checkpoint layout.

use super::Recipe;
use super::chains::{chain_ops, clean_ops, compile_clean_validation, view_of};
use crate::error::{Error, Result};
use crate::frame;
use crate::graph::Mode;
use crate::input::InputStage;
use crate::nn::{self, Net, Objective, Session, TRAIN};
use crate::ops::augmax::{AUGMAX_STATE, AugMaxAscend, AugMaxStart};
use crate::ops::augmix::{MIX_WEIGHTS, Mix, MixWeights};
use crate::ops::elementwise::Elementwise;
use crate::ops::loss::LossKind;
use crate::ops::{DType, View};
use crate::train::TrainConfig;

pub struct AugMax;

/// The consistency weight.
pub const LAMBDA: f32 = 10.0;
/// Sign-ascent steps on (m, q), and their size.
pub const STEPS: usize = 5;
pub const ALPHA: f32 = 0.1;
/// Views of each image: clean, AugMax, AugMix.
const VIEWS: usize = 3;

/// The twin the inner steps run on.
pub const ATTACKER: &str = "augmax attacker";
const STATE: &str = "augmax state";
const WEIGHTS: &str = "augmax weights";
const MIX_WEIGHTS_BUFFER: &str = "augmax augmix weights";

impl Recipe for AugMax {
    fn name(&self) -> &'static str {
        "augmax"
    }
    fn about(&self) -> &'static str {
        "AugMax: the worst mix of random op chains (5 sign-ascent steps), an AugMix image and the clean one, task loss + 10 x consistency (MSE by default)"
    }
    fn network(&self, config: &TrainConfig, batch: usize) -> Result<Net> {
        let objective = Objective::Consistency { lambda: LAMBDA, views: VIEWS };
        nn::pilotnet_with(VIEWS * batch, objective, config.loss_kind(), false)
    }
    fn perturbs(&self) -> bool {
        true
    }
    fn uses_curriculum(&self) -> bool {
        false
    }
    fn default_loss(&self) -> LossKind {
        LossKind::Mse
    }

    fn compile(&self, config: &TrainConfig, session: &mut Session, input: &InputStage) -> Result<()> {
        let b = input.batch;
        let mut attacker = nn::pilotnet_with(b, Objective::Regression, config.loss_kind(), false)?;
        attacker.graph.want_grad(attacker.tensors.image);
        let main_labels = session.built.value(session.net.label);
        let twin = session.add_twin(ATTACKER, attacker)?;
        let twin_image = twin.built.value(twin.net.image);
        // The twin's labels: the first block of the network's (every block holds the batch's).
        let labels = Elementwise::scale(main_labels, twin.built.value(twin.net.label), b, 1.0);
        let twin_grad = twin.built.grad(twin.net.image).ok_or_else(|| Error::invalid("AugMax needs the input gradient"))?;
        let mut inner = twin.built.forward(Mode::Eval, true, false);
        inner.extend(twin.built.backward(false));

        let (mut ops, clean) = clean_ops(session, input, true)?;
        ops.push(labels);
        // View 2: an AugMix image from the second set of chains.
        let mix_weights = View::whole(session.scratch(MIX_WEIGHTS_BUFFER, b * MIX_WEIGHTS, DType::F32)?);
        let chains = chain_ops(session, input, 1, &mut ops)?;
        ops.push(MixWeights { schedule: input.schedule(), weights: mix_weights, batch: b, image: 1 }.op());
        let out = view_of(session, input, 2);
        ops.push(Mix { batch: b, len: frame::LEN, weights: mix_weights, x: clean, chains, out }.op());
        // View 1: the worst mix of the first set.
        let state = View::whole(session.scratch(STATE, b * AUGMAX_STATE, DType::F32)?);
        let weights = View::whole(session.scratch(WEIGHTS, b * MIX_WEIGHTS, DType::F32)?);
        let chains = chain_ops(session, input, 0, &mut ops)?;
        ops.push(AugMaxStart { schedule: input.schedule(), state, weights, batch: b }.op());
        let mix = |out| Mix { batch: b, len: frame::LEN, weights, x: clean, chains, out }.op();
        for _ in 0..STEPS {
            ops.push(mix(twin_image));
            ops.extend(inner.iter().cloned());
            let len = frame::LEN;
            ops.push(AugMaxAscend { batch: b, len, grad: twin_grad, x: clean, chains, state, weights, alpha: ALPHA }.op());
        }
        ops.push(mix(view_of(session, input, 1)));
        ops.extend(session.step_ops());
        session.compile(TRAIN, &ops)
    }

    fn compile_validation(&self, session: &mut Session, input: &InputStage) -> Result<()> {
        compile_clean_validation(session, input)
    }
}
