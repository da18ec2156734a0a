//! AutoJoin: perturbed images through encoder + head + decoder, loss = lambda1 MSE(reconstruction,
//! clean) + lambda2 L1(angle, label), with the curriculum.

use super::Recipe;
use crate::error::Result;
use crate::nn::{Net, Objective};
use crate::train::TrainConfig;

pub struct AutoJoin;

impl Recipe for AutoJoin {
    fn name(&self) -> &'static str {
        "autojoin"
    }
    fn about(&self) -> &'static str {
        "the schedule and curriculum, encoder + head + decoder, lambda1 MSE + lambda2 L1 (by default)"
    }
    fn network(&self, config: &TrainConfig, batch: usize) -> Result<Net> {
        config.model.net(batch, Objective::Joint { lambda1: config.lambda1, lambda2: config.lambda2, lambda3: config.lambda3 }, config.loss_kind(), false)
    }
    fn perturbs(&self) -> bool {
        true
    }
    fn uses_curriculum(&self) -> bool {
        true
    }
    fn settings(&self) -> &'static [&'static str] {
        JOINT_SETTINGS
    }
    fn check(&self, config: &TrainConfig) -> Result<()> {
        check_weights(config)
    }
}

/// The flags of the joint objective's weights.
pub(super) const JOINT_SETTINGS: &[&str] = &["--lambda1", "--lambda2", "--lambda3"];

/// The regression term is the only one that trains the head: without it the run would end with
/// a model that cannot steer.
pub(super) fn check_weights(config: &TrainConfig) -> Result<()> {
    if config.lambda2 == 0.0 {
        return Err(crate::Error::invalid(format!(
            "--lambda2 0: nothing would train the steering head (--method {} needs a regression weight > 0)",
            config.method.name()
        )));
    }
    Ok(())
}
