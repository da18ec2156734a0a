//! AutoJoin: perturbed images through encoder + head + decoder, loss = lambda1 MSE(reconstruction,
//! clean) + lambda2 L1(angle, label), with the curriculum.

use serde::{Deserialize, Serialize};

use super::{Facts, NoState, Plans, Recipe};
use crate::train::Section;
use crate::ops::nn::loss::LossKind;
use crate::error::Result;
use crate::models::{Net, Objective};
use crate::train::TrainConfig;

pub struct AutoJoin;

impl Recipe for AutoJoin {
    fn facts(&self) -> &'static Facts {
        &Facts {
            name: "autojoin",
            about: "the schedule and curriculum, encoder + head + decoder, lambda1 MSE + lambda2 L1 (by default)",
            perturbs: true,
            curriculum: true,
            default_loss: LossKind::L1,
            sections: &[JointSettings::NAME],
            throttle: true,
        }
    }
    fn network(&self, config: &TrainConfig, batch: usize) -> Result<Net> {
        let JointSettings { lambda1, lambda2, lambda3 } = config.joint;
        config.backbone()?.net(batch, Objective::Joint { lambda1, lambda2, lambda3 }, config.loss_kind(), false)
    }
    fn check(&self, config: &TrainConfig) -> Result<()> {
        check_weights(config)
    }
}

impl Plans for AutoJoin {
    type State = NoState;
}

/// The joint objective's weights (AutoJoin's and AutoJoin-Fuse's): the `joint` section of
/// `config.json`.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct JointSettings {
    /// Weight of the reconstruction (MSE) loss.
    pub lambda1: f32,
    /// Weight of the regression loss.
    pub lambda2: f32,
    /// The feedback loop's weight (0: off).
    pub lambda3: f32,
}

impl Default for JointSettings {
    /// The paper's weights (docs/method.md, Training), no feedback loop.
    fn default() -> Self {
        JointSettings { lambda1: 1.0, lambda2: 10.0, lambda3: 0.0 }
    }
}

impl Section for JointSettings {
    const NAME: &'static str = "joint";
    const FLAGS: &'static [(&'static str, &'static str)] =
        &[("--lambda1", "lambda1"), ("--lambda2", "lambda2"), ("--lambda3", "lambda3")];
}

/// The regression term is the only one that trains the head: without it the run would end with
/// a model that cannot steer.
pub(super) fn check_weights(config: &TrainConfig) -> Result<()> {
    if config.joint.lambda2 == 0.0 {
        return Err(crate::Error::setting("--lambda2", format!(
            "--lambda2 0: nothing would train the steering head (--method {} needs a regression weight > 0)",
            config.method.name()
        )));
    }
    Ok(())
}
