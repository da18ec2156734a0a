//! AugMix (Hendrycks et al. 2020) for a regressor: per image, two mixed images, each
//! x_am = (1 - m) x + m sum_j w_j chain_j(x) with w ~ Dirichlet(1, 1, 1), m ~ Beta(1, 1) and
//! three chains of U{1, 2, 3} Single cases (Shen et al.'s factors at their levels); one pass over
//! [x, x_am1, x_am2] (3B), loss = task(clean) + 12 x consistency (`ops::consistency`). All drawn
//! and mixed on the GPU in the step program. `--augmix-jsd off`: one AugMix image per clean one,
//! task loss only (Shen et al.'s variant).

use serde::{Deserialize, Serialize};

use super::{Facts, NoState, Plans, Recipe};
use crate::train::Section;
use super::chains::{chain_ops, clean_ops, compile_clean_validation, view_of, views};
use crate::error::Result;
use crate::frame;
use crate::input::InputStage;
use crate::models::{Net, Objective, Session, TRAIN};
use crate::ops::augment::augmix::{MIX_WEIGHTS, Mix, MixWeights};
use crate::ops::nn::loss::LossKind;
use crate::ops::{DType, View};
use crate::perturb::AUGMIX_IMAGES;
use crate::train::TrainConfig;

pub struct AugMix;

/// AugMix's own setting: the `augmix` section of `config.json`.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct AugMixSettings {
    /// The clean image and two mixes with the consistency term (off: one mix, the task loss).
    pub jsd: bool,
}

impl Default for AugMixSettings {
    fn default() -> Self {
        AugMixSettings { jsd: true }
    }
}

impl Section for AugMixSettings {
    const NAME: &'static str = "augmix";
    const FLAGS: &'static [(&'static str, &'static str)] = &[("--augmix-jsd", "jsd")];
}

/// AugMix's consistency weight.
pub const LAMBDA: f32 = 12.0;
/// Views of each image the network sees with the consistency term: clean and two mixes.
const VIEWS: usize = 1 + AUGMIX_IMAGES;

const WEIGHTS: &str = "augmix weights";

impl Recipe for AugMix {
    fn facts(&self) -> &'static Facts {
        &Facts {
            name: "augmix",
            about: "AugMix: the clean image and two mixes of random op chains, task loss + 12 x consistency (MSE by default)",
            perturbs: true,
            curriculum: false,
            default_loss: LossKind::Mse,
            sections: &[AugMixSettings::NAME],
            throttle: true,
        }
    }
    fn network(&self, config: &TrainConfig, batch: usize) -> Result<Net> {
        if config.augmix.jsd {
            let objective = Objective::Consistency { lambda: LAMBDA, views: VIEWS };
            config.backbone()?.net(VIEWS * batch, objective, config.loss_kind(), false)
        } else {
            config.backbone()?.net(batch, Objective::Regression, config.loss_kind(), false)
        }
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

impl Plans for AugMix {
    type State = NoState;
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::ops::Backend;
    use crate::perturb::{AUGMIX_DEPTH, AUGMIX_WIDTH, Draw, Schedule, augmix_slot, augmix_weights, reference};

    /// One step on the CPU reference feeds view 0 the clean batch and view 1 + a the mix of
    /// mixed image a's chains, each chain the drawn ops applied in turn to the 8-bit image
    /// (worked out here from the schedule's CPU draws, not through the step's buffers); every
    /// view carries the batch's labels; the step reports the two terms.
    #[test]
    fn a_step_feeds_the_clean_image_and_two_mixes_of_its_chains() {
        let config = TrainConfig::default();
        let b = 2;
        let (data, mut session, input) = super::super::test_session(&AugMix, &config, Backend::cpu(), 6, b);
        let schedule = Schedule::autojoin(4);
        let (epoch, step) = (1, 2);
        let words = schedule.words(epoch, step, b as u32);
        let batch = [3, 5];
        session.reset_losses().unwrap();
        super::super::schedule_step(&mut session, &input, &batch, &words).unwrap();
        let image = session.read(session.net.image).unwrap();
        let view = |v: usize, i: usize| &image[(v * b + i) * frame::LEN..][..frame::LEN];
        for (i, &index) in batch.iter().enumerate() {
            let hwc = &data.images[index * frame::LEN..][..frame::LEN];
            assert_eq!(view(0, i), frame::to_network(hwc).as_slice(), "view 0 of image {i} is the clean frame");
            for a in 0..AUGMIX_IMAGES {
                let chains: Vec<Vec<f32>> = (0..AUGMIX_WIDTH)
                    .map(|j| {
                        let mut img = hwc.to_vec();
                        for t in 0..AUGMIX_DEPTH {
                            let draw = Draw::AugMixOp(augmix_slot(a, j, t));
                            let spec = schedule.specs(epoch, step, b as u32, draw)[i];
                            img = reference::perturb(&img, frame::HEIGHT, frame::WIDTH, &spec);
                        }
                        frame::to_network(&img)
                    })
                    .collect();
                let w = augmix_weights(schedule.seed, epoch, step * b as u32 + i as u32, a as u32);
                let clean = frame::to_network(hwc);
                let worst = (0..frame::LEN)
                    .map(|e| {
                        let expected = Mix::mixed(&w, clean[e], [chains[0][e], chains[1][e], chains[2][e]]);
                        (view(1 + a, i)[e] - expected).abs()
                    })
                    .fold(0.0, f32::max);
                assert!(worst < 1e-6, "view {} of image {i} is off its mix by {worst}", 1 + a);
            }
        }
        let labels = session.read(session.net.label).unwrap();
        let expected: Vec<f32> = batch.iter().map(|&k| data.labels[k]).collect();
        assert_eq!(labels, expected.repeat(VIEWS));
        let names: Vec<String> = session.losses().unwrap().into_iter().map(|(n, _)| n).collect();
        assert_eq!(names, ["regression", "consistency"]);
    }
}
