//! MaxUp (Gong et al. 2021): each image in `MAXUP_COPIES` copies, each a different Single case
//! (op, level) drawn uniformly without replacement from the enabled ops' 5 levels; the loss is
//! the per-image maximum over the copies. On a network without batch statistics (PilotNet) the
//! step scores every copy with a forward pass whose losses do not count, picks each image's
//! worst copy on the GPU, and runs forward + backward + Adam on those B images: exact, since a
//! copy's loss does not depend on the others. With BatchNorm (ResNet-50) it would not be (the
//! B worst alone have other batch statistics than the 4B scored), so the step is one training
//! pass over all 4B copies whose loss is each image's worst (`Objective::WorstOf`; the gradient
//! flows through the worst copy only, the others shaping the batch statistics), as the original
//! trains. One program either way.

use super::{Facts, NoState, Plans, Recipe};
use super::chains::{compile_clean_validation, view_of, views};
use crate::error::{Error, Result};
use crate::graph::Mode;
use crate::input::InputStage;
use crate::models::{Net, Objective, Session, TRAIN};
use crate::ops::nn::elementwise::Elementwise;
use crate::ops::nn::loss::LossKind;
use crate::ops::augment::maxup::SelectWorst;
use crate::ops::augment::perturb::Perturb;
use crate::ops::{DType, Op, View};
use crate::perturb::{Draw, MAXUP_COPIES, SPEC_WORDS};
use crate::train::TrainConfig;

pub struct MaxUp;

const COPIES: usize = MAXUP_COPIES as usize;

/// The step's buffers, by name in the session (see [`Session::scratch`]).
fn specs_buffer(copy: usize) -> String {
    format!("maxup specs {copy}")
}
const LOSSES: &str = "maxup per-copy losses";
const CHOSEN: &str = "maxup chosen specs";

impl Recipe for MaxUp {
    fn facts(&self) -> &'static Facts {
        &Facts {
            name: "maxup",
            about: "the worst of 4 Single-case copies of each image (MSE by default)",
            perturbs: true,
            curriculum: false,
            default_loss: LossKind::Mse,
            sections: &[],
            throttle: true,
        }
    }
    fn network(&self, config: &TrainConfig, batch: usize) -> Result<Net> {
        let scored = config.backbone()?.net(batch, Objective::Regression, config.loss_kind(), true)?;
        if !scored.graph.has_batch_statistics() {
            return Ok(scored);
        }
        config.backbone()?.net(COPIES * batch, Objective::WorstOf { views: COPIES }, config.loss_kind(), false)
    }

    fn compile(&self, _: &TrainConfig, session: &mut Session, input: &InputStage) -> Result<()> {
        if views(session, input) > 1 {
            return compile_one_pass(session, input);
        }
        let b = session.batch();
        let loss = session.net.regression_loss;
        let per_sample = session.built.value(loss);
        let losses = View::whole(session.scratch(LOSSES, COPIES * b, DType::F32)?);
        let chosen = View::whole(session.scratch(CHOSEN, b * SPEC_WORDS, DType::U32)?);
        let mut copies = Vec::with_capacity(COPIES);
        let mut ops = vec![input.gather_op()];
        for k in 0..COPIES {
            let specs = draw_copy(session, input, k, &mut ops)?;
            ops.push(input.perturb_op(session, specs));
            ops.extend(session.forward_scratch_ops(Mode::Eval));
            ops.push(Elementwise::scale(per_sample, View::at(losses.buf, k * b), b, 1.0));
            copies.push(specs);
        }
        let copies = copies.try_into().map_err(|_| Error::invalid("MaxUp needs its copies"))?;
        ops.push(SelectWorst { losses, copies, chosen, batch: b }.op());
        ops.push(input.perturb_op(session, chosen));
        ops.extend(session.step_ops());
        session.compile(TRAIN, &ops)
    }

    fn compile_validation(&self, session: &mut Session, input: &InputStage) -> Result<()> {
        compile_clean_validation(session, input)
    }
}

impl Plans for MaxUp {
    type State = NoState;
}

/// Draw copy `k`'s specs for the batch (an op onto `ops`); returns where they go.
fn draw_copy(session: &mut Session, input: &InputStage, k: usize, ops: &mut Vec<Op>) -> Result<View> {
    let specs = View::whole(session.scratch(&specs_buffer(k), input.batch * SPEC_WORDS, DType::U32)?);
    ops.push(input.schedule_op(Draw::MaxUpCopy(k as u32), specs));
    Ok(specs)
}

/// The step over all copies at once: copy k of the batch perturbed into view k of the network
/// input, then forward + backward + Adam with the worst-copy loss.
fn compile_one_pass(session: &mut Session, input: &InputStage) -> Result<()> {
    let mut ops = vec![input.gather_op()];
    for k in 0..COPIES {
        let specs = draw_copy(session, input, k, &mut ops)?;
        ops.push(Perturb { network: Some(view_of(session, input, k)), ..input.perturb(specs) }.op());
    }
    ops.extend(session.step_ops());
    session.compile(TRAIN, &ops)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::ops::Backend;
    use crate::perturb::Schedule;

    /// One MaxUp step on the CPU reference: every image's chosen spec is its worst copy's, and the
    /// loss the step reports is the mean over images of the largest copy loss.
    #[test]
    fn a_step_trains_on_each_images_worst_copy() {
        let config = TrainConfig::default();
        let b = 3;
        let (_, mut session, input) = super::super::test_session(&MaxUp, &config, Backend::cpu(), 6, b);
        let words = Schedule::autojoin(4).words(0, 0, b as u32);
        session.reset_losses().unwrap();
        super::super::schedule_step(&mut session, &input, &[0, 1, 2], &words).unwrap();
        let losses = session.scratch(LOSSES, COPIES * b, DType::F32).unwrap();
        let losses = session.backend.read_f32(losses).unwrap();
        let mut specs_of = |name: &str| {
            let id = session.scratch(name, b * SPEC_WORDS, DType::U32).unwrap();
            session.backend.read_u32(id).unwrap()
        };
        let chosen = specs_of(CHOSEN);
        let copies: Vec<Vec<u32>> = (0..COPIES).map(|k| specs_of(&specs_buffer(k))).collect();
        let mut maxima = 0.0;
        for i in 0..b {
            let copy_losses: Vec<f32> = (0..COPIES).map(|k| losses[k * b + i]).collect();
            let worst = (0..COPIES).fold(0, |w, k| if copy_losses[k] > copy_losses[w] { k } else { w });
            let specs = &copies[worst];
            assert_eq!(chosen[i * SPEC_WORDS..(i + 1) * SPEC_WORDS], specs[i * SPEC_WORDS..(i + 1) * SPEC_WORDS], "image {i}");
            maxima += copy_losses[worst];
        }
        let reported = session.losses().unwrap()[0].1;
        assert!((reported - maxima / b as f32).abs() <= 1e-5 * reported.abs().max(1.0), "{reported} vs {}", maxima / b as f32);
    }

    /// PilotNet is scored and then trained at the batch; ResNet-50 (BatchNorm) trains on all
    /// four copies at once.
    #[test]
    fn batch_statistics_choose_the_one_pass_step() {
        let pilotnet = MaxUp.network(&TrainConfig::default(), 3).unwrap();
        assert_eq!(pilotnet.graph.batch, 3);
        let config = TrainConfig { model: crate::models::Model::Resnet50, ..TrainConfig::default() };
        let resnet = MaxUp.network(&config, 3).unwrap();
        assert!(resnet.graph.has_batch_statistics());
        assert_eq!(resnet.graph.batch, COPIES * 3);
    }

    /// One step of the one-pass form on the CPU reference (PilotNet with BatchNorm): view k of
    /// the network input is copy k's perturbation of the frame, by the schedule's own CPU draws,
    /// and the loss the step reports is the mean over images of the largest copy loss of the
    /// predictions that pass made.
    #[test]
    fn one_pass_over_every_copy_reports_each_images_worst() {
        use crate::frame;
        use crate::models::Backbone;
        use crate::perturb::reference;
        let b = 2;
        let net = Backbone::PilotNetBn.net(COPIES * b, Objective::WorstOf { views: COPIES }, LossKind::Mse, false).unwrap();
        let source = crate::data::Source::Synthetic { count: 6, seed: 2 };
        let (data, _) = crate::data::load(&source, &crate::data::LoadOptions::default()).unwrap();
        let mut session = Session::new(Backend::cpu(), net, 1, Default::default()).unwrap();
        let input = InputStage::new(&mut session, &data, b).unwrap();
        MaxUp.compile(&TrainConfig::default(), &mut session, &input).unwrap();
        let schedule = Schedule::autojoin(4);
        let (epoch, step) = (1, 3);
        let words = schedule.words(epoch, step, b as u32);
        let batch = [4, 1];
        session.reset_losses().unwrap();
        super::super::schedule_step(&mut session, &input, &batch, &words).unwrap();
        let image = session.read(session.net.image).unwrap();
        let angle = session.read(session.net.angle).unwrap();
        let mut maxima = 0.0;
        for (i, &index) in batch.iter().enumerate() {
            let hwc = &data.images[index * frame::LEN..][..frame::LEN];
            let mut worst = f32::MIN;
            for k in 0..COPIES {
                let spec = schedule.specs(epoch, step, b as u32, Draw::MaxUpCopy(k as u32))[i];
                let expected = frame::to_network(&reference::perturb(hwc, frame::HEIGHT, frame::WIDTH, &spec));
                let sample = k * b + i;
                assert_eq!(&image[sample * frame::LEN..][..frame::LEN], expected.as_slice(), "copy {k} of image {i}");
                worst = worst.max((angle[sample] - data.labels[index]).powi(2));
            }
            maxima += worst;
        }
        let reported = session.losses().unwrap()[0].1;
        let want = maxima / b as f32;
        assert!((reported - want).abs() <= 1e-5 * want.max(1.0), "reported {reported}, want {want}");
    }
}
