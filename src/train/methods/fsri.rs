//! Standard (FSRI): the AutoJoin perturbation schedule and curriculum without the decoder.

use super::{Facts, NoState, Plans, Recipe};
use crate::ops::nn::loss::LossKind;
use crate::error::Result;
use crate::models::{Net, Objective};
use crate::train::TrainConfig;

pub struct Fsri;

impl Recipe for Fsri {
    fn facts(&self) -> &'static Facts {
        &Facts {
            name: "fsri",
            about: "the AutoJoin schedule and curriculum, no decoder, L1 loss by default",
            perturbs: true,
            curriculum: true,
            default_loss: LossKind::L1,
            sections: &[],
            throttle: true,
        }
    }
    fn network(&self, config: &TrainConfig, batch: usize) -> Result<Net> {
        config.backbone()?.net(batch, Objective::Regression, config.loss_kind(), false)
    }
}

impl Plans for Fsri {
    type State = NoState;
}
