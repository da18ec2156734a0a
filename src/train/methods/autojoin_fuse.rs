//! AutoJoin-Fuse (the paper's Waymo variant): AutoJoin, except that after the batch is
//! perturbed a tenth of it (rounded up) is sampled and each sampled image is replaced by the
//! average of itself and two other perturbed images of the batch (`ops::fuse`). A fused image
//! keeps its own label and its own clean image as the decoder's target. On the GPU inside the
//! step program; the plan is drawn from the step's schedule words.

use super::{Facts, NoState, Plans, Recipe};
use super::autojoin::AutoJoin;
use crate::ops::nn::loss::LossKind;
use crate::error::Result;
use crate::frame;
use crate::input::InputStage;
use crate::models::{Net, Session, TRAIN};
use crate::ops::augment::fuse::{FuseImages, FusePlan};
use crate::ops::augment::perturb::Perturb;
use crate::ops::{DType, View};
use crate::perturb::{Draw, SPEC_WORDS};
use crate::train::TrainConfig;

pub struct AutoJoinFuse;

impl Recipe for AutoJoinFuse {
    fn facts(&self) -> &'static Facts {
        &Facts {
            name: "autojoin-fuse",
            about: "AutoJoin with a tenth of each batch fused: each the average of itself and two other perturbed images",
            perturbs: true,
            curriculum: true,
            default_loss: LossKind::L1,
            sections: &[<super::JointSettings as crate::train::Section>::NAME],
            throttle: true,
        }
    }
    fn network(&self, config: &TrainConfig, batch: usize) -> Result<Net> {
        AutoJoin.network(config, batch)
    }
    fn check(&self, config: &TrainConfig) -> Result<()> {
        super::autojoin::check_weights(config)
    }

    fn compile(&self, _: &TrainConfig, session: &mut Session, input: &InputStage) -> Result<()> {
        let b = input.batch;
        let specs = View::whole(session.scratch("fuse specs", b * SPEC_WORDS, DType::U32)?);
        let perturbed = View::whole(session.scratch("fuse perturbed", b * frame::LEN, DType::F32)?);
        let order = View::whole(session.scratch("fuse order", b, DType::U32)?);
        let plan = View::whole(session.scratch("fuse plan", 3 * b, DType::U32)?);
        let net = session.net;
        let perturb = Perturb {
            network: Some(perturbed),
            clean: net.clean.map(|c| session.built.value(c)),
            ..input.perturb(specs)
        };
        let mut ops = vec![
            input.gather_op(),
            input.schedule_op(Draw::Schedule, specs),
            perturb.op(),
            FusePlan { schedule: input.schedule(), order, plan, batch: b }.op(),
            FuseImages { plan, src: perturbed, out: session.built.value(net.image), batch: b, len: frame::LEN }.op(),
        ];
        ops.extend(session.step_ops());
        session.compile(TRAIN, &ops)
    }
}

impl Plans for AutoJoinFuse {
    type State = NoState;
}
