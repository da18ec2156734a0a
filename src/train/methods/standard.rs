//! Standard: clean images, encoder + head, L1 regression loss.

use super::{Facts, NoState, Plans, Recipe};
use crate::ops::nn::loss::LossKind;
use crate::error::Result;
use crate::models::{Net, Objective};
use crate::train::TrainConfig;

pub struct Standard;

impl Recipe for Standard {
    fn facts(&self) -> &'static Facts {
        &Facts {
            name: "standard",
            about: "clean images, regression loss (L1 by default)",
            perturbs: false,
            curriculum: false,
            default_loss: LossKind::L1,
            sections: &[],
            throttle: true,
        }
    }
    fn network(&self, config: &TrainConfig, batch: usize) -> Result<Net> {
        config.backbone()?.net(batch, Objective::Regression, config.loss_kind(), false)
    }
}

impl Plans for Standard {
    type State = NoState;
}
