//! AugMix (Hendrycks et al. 2020) for a regressor: per image, two mixed images, each
//! x_am = (1 - m) x + m sum_j w_j chain_j(x) with w ~ Dirichlet(1, 1, 1), m ~ Beta(1, 1) and
//! three chains of U{1, 2, 3} Single cases (Shen et al.'s factors at their levels); one pass over
//! [x, x_am1, x_am2] (3B), loss = task(clean) + 12 x consistency (`ops::consistency`). All drawn
//! and mixed on the GPU in the step program. `--augmix-jsd off`: one AugMix image per clean one,
//! task loss only (Shen et al.'s variant).

use super::Recipe;
use super::chains::chain_ops;
use crate::error::Result;
use crate::frame;
use crate::input::InputStage;
use crate::nn::{self, EVALUATE, Net, Objective, Session, TRAIN};
use crate::ops::augmix::{MIX_WEIGHTS, Mix, MixWeights};
use crate::ops::loss::LossKind;
use crate::ops::perturb::Perturb;
use crate::ops::{DType, View};
use crate::perturb::{AUGMIX_IMAGES, AUGMIX_WIDTH};
use crate::train::TrainConfig;

pub struct AugMix;

/// AugMix's consistency weight.
pub const LAMBDA: f32 = 12.0;
/// Views of each image the network sees with the consistency term: clean and two mixes.
const VIEWS: usize = 1 + AUGMIX_IMAGES;

const CLEAN: &str = "augmix clean";
const WEIGHTS: &str = "augmix weights";
/// All-zero weights: a "mix" that is the clean image (validation feeds it to every view).
const NO_MIX: &str = "augmix no-mix weights";

/// The views of the session's batch (1 without the consistency term).
fn views(session: &Session, input: &InputStage) -> usize {
    session.batch() / input.batch
}

/// Gather, and the clean batch into the `CLEAN` buffer (and, `into_network`, into view 0 of the
/// network input).
fn clean_ops(session: &mut Session, input: &InputStage, into_network: bool) -> Result<(Vec<crate::ops::Op>, View)> {
    let clean = View::whole(session.scratch(CLEAN, input.batch * frame::LEN, DType::F32)?);
    let network = into_network.then(|| session.built.value(session.net.image));
    let perturb = Perturb { network, clean: Some(clean), ..input.perturb(input.fixed_specs()) };
    Ok((vec![input.gather_op(), perturb.op()], clean))
}

/// View `v` of the network input.
fn view_of(session: &Session, input: &InputStage, v: usize) -> View {
    let image = session.built.value(session.net.image);
    View::at(image.buf, v * input.batch * frame::LEN)
}

impl Recipe for AugMix {
    fn name(&self) -> &'static str {
        "augmix"
    }
    fn about(&self) -> &'static str {
        "AugMix: the clean image and two mixes of random op chains, task loss + 12 x consistency (MSE by default)"
    }
    fn network(&self, config: &TrainConfig, batch: usize) -> Result<Net> {
        if config.augmix_jsd {
            let objective = Objective::Consistency { lambda: LAMBDA, views: VIEWS };
            nn::pilotnet_with(VIEWS * batch, objective, config.loss_kind(), false)
        } else {
            nn::pilotnet_with(batch, Objective::Regression, config.loss_kind(), false)
        }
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

    fn compile(&self, session: &mut Session, input: &InputStage) -> Result<()> {
        let b = input.batch;
        let (mut ops, clean) = clean_ops(session, input, views(session, input) > 1)?;
        let weights = View::whole(session.scratch(WEIGHTS, b * MIX_WEIGHTS, DType::F32)?);
        let mixes = if views(session, input) > 1 { AUGMIX_IMAGES } else { 1 };
        for a in 0..mixes {
            let chains = chain_ops(session, input, a, &mut ops)?;
            ops.push(MixWeights { schedule: input.schedule(), weights, batch: b, image: a as u32 }.op());
            let out = view_of(session, input, if mixes > 1 { 1 + a } else { 0 });
            ops.push(Mix { batch: b, len: frame::LEN, weights, x: clean, chains, out }.op());
        }
        ops.extend(session.step_ops());
        session.compile(TRAIN, &ops)
    }

    /// The clean batch in every view: the consistency term is then zero and the validation loss
    /// is the task loss on clean frames, as for every other method.
    fn compile_validation(&self, session: &mut Session, input: &InputStage) -> Result<()> {
        let (mut ops, clean) = clean_ops(session, input, true)?;
        let none = View::whole(session.scratch(NO_MIX, input.batch * MIX_WEIGHTS, DType::F32)?);
        for v in 1..views(session, input) {
            let chains = [clean; AUGMIX_WIDTH];
            let out = view_of(session, input, v);
            ops.push(Mix { batch: input.batch, len: frame::LEN, weights: none, x: clean, chains, out }.op());
        }
        ops.extend(session.forward_ops(crate::graph::Mode::Eval));
        session.compile(EVALUATE, &ops)
    }
}
