//! Standard (FSRI): the AutoJoin perturbation schedule and curriculum without the decoder.

use super::Recipe;
use crate::error::Result;
use crate::nn::{Net, Objective};
use crate::train::TrainConfig;

pub struct Fsri;

impl Recipe for Fsri {
    fn name(&self) -> &'static str {
        "fsri"
    }
    fn about(&self) -> &'static str {
        "the AutoJoin schedule and curriculum, no decoder, L1 loss by default"
    }
    fn network(&self, config: &TrainConfig, batch: usize) -> Result<Net> {
        config.model.net(batch, Objective::Regression, config.loss_kind(), false)
    }
    fn perturbs(&self) -> bool {
        true
    }
    fn uses_curriculum(&self) -> bool {
        true
    }
}
