//! Standard: clean images, encoder + head, L1 regression loss.

use super::Recipe;
use crate::error::Result;
use crate::nn::{Net, Objective};
use crate::train::TrainConfig;

pub struct Standard;

impl Recipe for Standard {
    fn name(&self) -> &'static str {
        "standard"
    }
    fn about(&self) -> &'static str {
        "clean images, regression loss (L1 by default)"
    }
    fn network(&self, config: &TrainConfig, batch: usize) -> Result<Net> {
        config.model.net(batch, Objective::Regression, config.loss_kind(), false)
    }
    fn perturbs(&self) -> bool {
        false
    }
    fn uses_curriculum(&self) -> bool {
        false
    }
}
