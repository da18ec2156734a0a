//! AugMix (Hendrycks et al. 2020) for a regressor: per image, two mixed images, each
//! x_am = (1 - m) x + m sum_j w_j chain_j(x) with w ~ Dirichlet(1, 1, 1), m ~ Beta(1, 1) and
//! three chains of U{1, 2, 3} Single cases (Shen et al.'s factors at their levels); one pass over
//! [x, x_am1, x_am2] (3B), loss = task(clean) + 12 x consistency (`ops::consistency`). All drawn
//! and mixed on the GPU in the step program. `--augmix-jsd off`: one AugMix image per clean one,
//! task loss only (Shen et al.'s variant).

use super::Recipe;
use super::chains::{chain_ops, clean_ops, compile_clean_validation, view_of, views};
use crate::error::Result;
use crate::frame;
use crate::input::InputStage;
use crate::nn::{self, Net, Objective, Session, TRAIN};
use crate::ops::augmix::{MIX_WEIGHTS, Mix, MixWeights};
use crate::ops::loss::LossKind;
use crate::ops::{DType, View};
use crate::perturb::AUGMIX_IMAGES;
use crate::train::TrainConfig;

pub struct AugMix;

/// AugMix's consistency weight.
pub const LAMBDA: f32 = 12.0;
/// Views of each image the network sees with the consistency term: clean and two mixes.
const VIEWS: usize = 1 + AUGMIX_IMAGES;

const WEIGHTS: &str = "augmix weights";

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

    fn compile(&self, _: &TrainConfig, session: &mut Session, input: &InputStage) -> Result<()> {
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

    fn compile_validation(&self, session: &mut Session, input: &InputStage) -> Result<()> {
        compile_clean_validation(session, input)
    }
}
