//! AdvBN (Shu et al., NeurIPS 2021): adversarial feature statistics at a cut of the backbone.
//! The network has BatchNorm after every convolution (PilotNet as the AutoJoin authors'
//! `nvidia_advbn`: conv -> BN -> ELU) and, after the cut (PilotNet: after conv4; ResNet-50:
//! after stage 1), a second path through the same convolutions and linear layers with its own,
//! adversarial BatchNorms (`NAME_adv`). Only the layers after the cut get adversarial twins: the
//! authors' PilotNet has them below the cut too, but never uses them.
//!
//! Phase 1 (`--advbn-pretrain` epochs) trains the clean path as Standard. At its end the clean
//! BatchNorms after the cut are copied into the adversarial ones and Adam restarts; or
//! `--init-from RUN` loads another run's weights instead of phase 1. Phase 2
//! (`--advbn-epochs`) freezes the layers below the cut (their BatchNorms in evaluation mode) and
//! per batch: f = features, mu its channel means over (N, H, W), multipliers a = b = 1 per
//! channel shared by the batch; 6 steps of a, b += 0.2 sign(grad) of the adversarial path's task
//! loss (evaluation mode) on f~ = max(b (f - mu) + a mu, floor) (ELU's -1, ReLU's 0), clipped to
//! [-0.1, 2.1]; then one training step on loss(head_clean(f)) + loss(head_adv(f~)). The run's
//! model is the best of phase 2 by the clean path's validation loss, and evaluation uses the
//! clean BatchNorms.

use serde::{Deserialize, Serialize};

use super::{EpochEnd, Epochs, Facts, Images, NoState, Plan, Plans, Recipe};
use crate::named::Named;
use crate::error::{Error, Result};
use crate::frame;
use crate::graph::{Graph, LossSlots, Mode, Part, TensorId};
use crate::input::InputStage;
use crate::models::{Backbone, Model, Net, NetTensors, Session, TRAIN};
use crate::ops::adversarial::advbn::{FeatureShift, STATE_PER_CHANNEL, ShiftPass};
use crate::ops::nn::elementwise::Elementwise;
use crate::ops::nn::loss::LossKind;
use crate::ops::{DType, View};
use crate::train::{Section, TrainConfig};

pub struct AdvBn;

/// AdvBN's own settings: the `advbn` section of `config.json`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct AdvBnSettings {
    /// Epochs of phase 1 (Standard with BatchNorm).
    pub pretrain: usize,
    /// Epochs of phase 2 (the adversarial feature statistics).
    pub epochs: usize,
    /// Phase 2 starts from this run's best weights instead of phase 1.
    pub init_from: Option<std::path::PathBuf>,
}

impl Default for AdvBnSettings {
    /// 20 epochs of each phase (phase 2 is the authors' 20-epoch fine-tuning).
    fn default() -> Self {
        AdvBnSettings { pretrain: 20, epochs: 20, init_from: None }
    }
}

impl Section for AdvBnSettings {
    const NAME: &'static str = "advbn";
    const FLAGS: &'static [(&'static str, &'static str)] =
        &[("--advbn-pretrain", "pretrain"), ("--advbn-epochs", "epochs"), ("--init-from", "init_from")];
}

/// Sign-ascent steps on the multipliers, their size, and the range they are clipped to.
pub const STEPS: usize = 6;
pub const STEP: f32 = 0.2;
pub const LOW: f32 = -0.1;
pub const HIGH: f32 = 2.1;
/// The adversarial BatchNorms' names: the clean one's with this suffix on the layer name.
pub const ADVERSARIAL: &str = "_adv";
/// The phase-2 step program.
const ADVERSARIAL_STEP: &str = "advbn step";
const MEANS: &str = "advbn channel means";
const MULTIPLIERS: &str = "advbn multipliers";

/// The network AdvBN trains on `model`: the backbone with BatchNorm.
fn backbone(model: Model) -> Backbone {
    match model.backbone() {
        Backbone::PilotNet => Backbone::PilotNetBn,
        other => other,
    }
}

/// The dual network and the tensors phase 2 works on.
pub struct Dual {
    pub net: Net,
    /// The features at the cut.
    pub features: TensorId,
    /// The adversarial path's input, f~.
    pub shifted: TensorId,
    pub adversarial_loss: TensorId,
    pub floor: f32,
}

/// The clean network (encoder, head, task loss) with the adversarial path beside it: input f~,
/// the layers after the cut over the same parameters but their own BatchNorms, the same head,
/// the task loss as `adversarial`.
pub fn dual(model: Model, batch: usize, loss: LossKind) -> Result<Dual> {
    let backbone = backbone(model);
    let mut g = Graph::new(batch);
    let image = g.input("image", &frame::SHAPE);
    let label = g.input("label", &[1]);
    let features = backbone.features(&mut g, image)?;
    let z = backbone.after_cut(&mut g, features, "")?;
    let angle = backbone.head(&mut g, z)?;
    let regression_loss = g.loss("regression", loss, 1.0, angle, label)?;
    let shape = g.shape(features).to_vec();
    let shifted = g.input("shifted features", &shape);
    g.want_grad(shifted);
    let adversarial_angle = g.sharing_parameters(|g| -> Result<TensorId> {
        let z = backbone.after_cut(g, shifted, ADVERSARIAL)?;
        backbone.head(g, z)
    })?;
    let adversarial_loss = g.loss("adversarial", loss, 1.0, adversarial_angle, label)?;
    let tensors = NetTensors {
        image,
        label,
        clean: None,
        z,
        angle,
        reconstruction: None,
        regression_loss,
        reconstruction_loss: None,
        throttle: None,
        throttle_label: None,
        speed: None,
    };
    Ok(Dual { net: Net { graph: g, tensors }, features, shifted, adversarial_loss, floor: backbone.feature_floor().ok_or_else(|| Error::setting("--init-from", "AdvBN trains PilotNet or ResNet-50, not an imported model"))? })
}

/// The clean path: the whole encoder and head to the task loss.
fn clean_part(session: &Session) -> Part {
    Part { from: Vec::new(), to: vec![session.net.regression_loss] }
}

/// Epochs of phase 1: none when the run starts from another's weights.
fn pretrain(config: &TrainConfig) -> usize {
    if config.advbn.init_from.is_some() { 0 } else { config.advbn.pretrain }
}

fn in_phase2(config: &TrainConfig, epoch: usize) -> bool {
    epoch >= pretrain(config)
}

/// Load `run`'s best weights into the session by name. A tensor the file lacks must be one
/// that starts constant (BatchNorm's: weight 1, bias 0, running mean 0 and variance 1), which
/// keeps its start: a Standard PilotNet loads into the BatchNorm one as the same function.
/// Returns what it took and what it left, in a sentence for the user.
fn load_from(run: &std::path::Path, session: &mut Session) -> Result<String> {
    let path = crate::run::RunDir::new(run).file(crate::run::MODEL);
    let (tensors, _) = crate::models::load_tensors(&path)?;
    let mut values = session.parameters()?;
    let (mut took, mut kept) = (0, Vec::new());
    for (_, p) in session.built.graph.params.iter() {
        match tensors.get(&p.name) {
            Some(t) if t.len() == p.len => {
                values[p.offset..p.offset + p.len].copy_from_slice(t);
                took += 1;
            }
            Some(t) => {
                return Err(Error::setting("--init-from", format!(
                    "--init-from: {}: tensor {} has {} values; this network's has {} ({:?})",
                    path.display(),
                    p.name,
                    t.len(),
                    p.len,
                    p.shape
                )));
            }
            None if matches!(p.init, crate::graph::Init::Constant(_)) => kept.push(p.name.clone()),
            None => {
                return Err(Error::setting("--init-from", format!("--init-from: {}: tensor {} is missing", path.display(), p.name)));
            }
        }
    }
    let params = &session.built.graph.params;
    let mut left: Vec<&String> = tensors.keys().filter(|n| params.by_name(n).is_none()).collect();
    left.sort();
    session.set_parameters(&values)?;
    let list = |names: &[&String]| names.iter().map(|n| n.as_str()).collect::<Vec<_>>().join(", ");
    let kept: Vec<&String> = kept.iter().collect();
    Ok(format!(
        "--init-from {}: took {took} tensors; {} start at their constant initial values (not in the file){}{}; \
         {} of the file's tensors left unused{}{}",
        path.display(),
        kept.len(),
        if kept.is_empty() { "" } else { ": " },
        list(&kept),
        left.len(),
        if left.is_empty() { "" } else { ": " },
        list(&left)
    ))
}

/// The phase-2 step: features in evaluation mode, the sign-ascent steps on the multipliers,
/// then the training step of both paths after the cut, and Adam (the layers below the cut get
/// no gradient, so Adam, restarted at the phase change, leaves them as they are).
fn adversarial_step_ops(
    config: &TrainConfig,
    session: &mut Session,
    input: &InputStage,
    steps: usize,
) -> Result<Vec<crate::ops::Op>> {
    let d = dual(config.model, input.batch, config.loss_kind())?;
    let shift = feature_shift(session, &d, input.batch)?;
    let c = shift.c;
    let built = &session.built;
    let shifted = built.value(d.shifted);
    let shifted_grad = built.grad(d.shifted).ok_or_else(|| Error::invalid("AdvBN needs the gradient of f~"))?;
    let mut ops = input.ops(session, false);
    let features = Part { from: Vec::new(), to: vec![d.features] };
    ops.extend(built.forward_part(&features, Mode::Eval, false, LossSlots::Scratch));
    ops.push(shift.op(ShiftPass::Mean));
    ops.push(Elementwise::fill(shift.state, 2 * c, 1.0));
    let attack = Part { from: vec![d.shifted], to: vec![d.adversarial_loss] };
    for _ in 0..steps {
        ops.push(shift.op(ShiftPass::Apply { out: shifted }));
        ops.extend(built.forward_part(&attack, Mode::Eval, true, LossSlots::Scratch));
        ops.extend(built.backward_part(&attack, Mode::Eval, false));
        ops.push(shift.op(ShiftPass::Ascend { grad: shifted_grad }));
    }
    ops.push(shift.op(ShiftPass::Apply { out: shifted }));
    let heads = Part { from: vec![d.features, d.shifted], to: vec![session.net.regression_loss, d.adversarial_loss] };
    ops.extend(built.forward_part(&heads, Mode::Train, true, LossSlots::Add));
    ops.extend(built.backward_part(&heads, Mode::Train, true));
    ops.extend(session.update_ops());
    Ok(ops)
}

/// The shift of `d`'s features at `batch`, over the session's mean and multiplier buffers.
fn feature_shift(session: &mut Session, d: &Dual, batch: usize) -> Result<FeatureShift> {
    let shape = d.net.graph.shape(d.features).to_vec();
    let &[c, h, w] = shape.as_slice() else {
        return Err(Error::invalid(format!("AdvBN's cut is a feature map, not {shape:?}")));
    };
    Ok(FeatureShift {
        n: batch,
        c,
        hw: h * w,
        f: session.built.value(d.features),
        mu: View::whole(session.scratch(MEANS, c, DType::F32)?),
        state: View::whole(session.scratch(MULTIPLIERS, STATE_PER_CHANNEL * c, DType::F32)?),
        floor: d.floor,
        step: STEP,
        lo: LOW,
        hi: HIGH,
    })
}

/// Copy every clean BatchNorm that has an adversarial twin into it (weights and statistics).
fn copy_clean_norms(session: &mut Session) -> Result<()> {
    let mut values = session.parameters()?;
    let params = &session.built.graph.params;
    for (_, p) in params.iter() {
        if let Some((layer, field)) = p.name.rsplit_once('.')
            && let Some(clean) = layer.strip_suffix(ADVERSARIAL)
        {
            let source = params
                .by_name(&format!("{clean}.{field}"))
                .ok_or_else(|| Error::invalid(format!("{} has no clean twin", p.name)))?;
            values.copy_within(source.offset..source.offset + source.len, p.offset);
        }
    }
    session.set_parameters(&values)
}

impl Recipe for AdvBn {
    fn facts(&self) -> &'static Facts {
        &Facts {
            name: "advbn",
            about: "AdvBN: Standard with BatchNorm, then a frozen encoder and adversarial feature statistics at the cut (6 sign-ascent steps)",
            perturbs: false,
            curriculum: false,
            default_loss: LossKind::L1,
            sections: &[AdvBnSettings::NAME],
            throttle: false,
        }
    }
    fn network(&self, config: &TrainConfig, batch: usize) -> Result<Net> {
        Ok(dual(config.model, batch, config.loss_kind())?.net)
    }
    fn backbone(&self, config: &TrainConfig) -> Result<Backbone> {
        Ok(backbone(config.model))
    }
    /// The run's model is chosen among phase 2's epochs.
    fn epochs(&self, config: &TrainConfig) -> Epochs {
        Epochs { total: pretrain(config) + config.advbn.epochs, selection_starts: pretrain(config) }
    }

    fn check(&self, config: &TrainConfig) -> Result<()> {
        let Some(from) = &config.advbn.init_from else {
            return Ok(());
        };
        if config.advbn.pretrain != AdvBnSettings::default().pretrain {
            return Err(Error::setting("--init-from", "--init-from takes the place of phase 1; drop --advbn-pretrain"));
        }
        let same = |a: &std::path::Path, b: &std::path::Path| {
            a == b || a.canonicalize().ok().is_some_and(|a| Some(a) == b.canonicalize().ok())
        };
        if same(from, &config.out) {
            return Err(Error::setting("--init-from", format!(
                "--init-from {} is this run's own folder (--out); start the new run elsewhere",
                from.display()
            )));
        }
        let run = crate::run::RunDir::new(from);
        if !run.file(crate::run::MODEL).exists() {
            return Err(Error::setting("--init-from", format!(
                "--init-from {}: no {} there (a finished run's folder)",
                from.display(),
                crate::run::MODEL
            )));
        }
        let theirs = run.settings()?.model;
        if theirs != config.model {
            return Err(Error::setting("--init-from", format!(
                "--init-from {} is a {} run; this one trains {} (--model)",
                from.display(),
                theirs.name(),
                config.model.name()
            )));
        }
        Ok(())
    }

    fn start(&self, config: &TrainConfig, session: &mut Session) -> Result<()> {
        if let Some(from) = &config.advbn.init_from {
            eprintln!("{}", load_from(from, session)?);
            copy_clean_norms(session)?;
        }
        Ok(())
    }
    /// Half the epochs to each phase (at least one each).
    fn fit_epochs(&self, config: &mut TrainConfig, epochs: usize) {
        let advbn = &mut config.advbn;
        advbn.pretrain = (epochs / 2).max(1);
        advbn.epochs = epochs.saturating_sub(advbn.pretrain).max(1);
    }
    fn benchmark(&self, config: &mut TrainConfig) -> usize {
        // One epoch of Standard-BN, then two of phase 2; the second is timed.
        (config.advbn.pretrain, config.advbn.epochs) = (1, 2);
        2
    }

    fn compile(&self, config: &TrainConfig, session: &mut Session, input: &InputStage) -> Result<()> {
        let clean = clean_part(session);
        let mut ops = input.ops(session, false);
        ops.extend(session.built.forward_part(&clean, Mode::Train, true, LossSlots::Add));
        ops.extend(session.built.backward_part(&clean, Mode::Train, true));
        ops.extend(session.update_ops());
        session.compile(TRAIN, &ops)?;
        let adversarial = adversarial_step_ops(config, session, input, STEPS)?;
        session.compile(ADVERSARIAL_STEP, &adversarial)
    }

    fn compile_validation(&self, session: &mut Session, input: &InputStage) -> Result<()> {
        let clean = clean_part(session);
        let ops = [input.ops(session, false), session.built.forward_part(&clean, Mode::Eval, false, LossSlots::Add)];
        session.compile(crate::models::EVALUATE, &ops.concat())
    }
}

impl Plans for AdvBn {
    type State = NoState;

    /// The shuffled frames, as steps of phase 1's program or phase 2's.
    fn plan(&self, config: &TrainConfig, train: &[usize], epoch: usize, _: &NoState) -> Plan {
        let program = if in_phase2(config, epoch) { ADVERSARIAL_STEP } else { TRAIN };
        Plan::of_frames(&crate::train::shuffled(train, config.seed, epoch), config.batch_size, program, Images::Clean)
    }

    fn epoch_end(&self, end: EpochEnd<'_>, _: &mut NoState) -> Result<()> {
        if end.epoch + 1 == pretrain(end.config) {
            copy_clean_norms(end.session)?;
            end.session.reset_optimizer()?;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::device::DeviceChoice;
    use crate::ops::Backend;
    use crate::train::methods::{Step, run_step};

    fn config() -> TrainConfig {
        TrainConfig { method: crate::train::Method::parse("advbn").unwrap(), ..TrainConfig::default() }
    }

    /// The ops that shift the features by the multipliers in the state and evaluate the
    /// adversarial path's loss, with (`grads`) its gradient and one ascent step.
    fn probe(session: &mut Session, d: &Dual, batch: usize, grads: bool) -> (FeatureShift, Vec<crate::ops::Op>) {
        let shift = feature_shift(session, d, batch).unwrap();
        let attack = Part { from: vec![d.shifted], to: vec![d.adversarial_loss] };
        let built = &session.built;
        let mut ops = vec![shift.op(ShiftPass::Apply { out: built.value(d.shifted) })];
        ops.extend(built.forward_part(&attack, Mode::Eval, grads, LossSlots::Write));
        if grads {
            ops.extend(built.backward_part(&attack, Mode::Eval, false));
            ops.push(shift.op(ShiftPass::Ascend { grad: built.grad(d.shifted).unwrap() }));
        }
        (shift, ops)
    }

    /// dL/da and dL/db as the ascent step sums them, through the adversarial path of the whole
    /// PilotNet (ELU features, the clamp, BatchNorm in evaluation mode), against a central
    /// difference of the adversarial loss (MSE, labels far from the predictions for a loss
    /// that reacts) along a random direction of (a, b), on the CPU reference.
    #[test]
    fn the_multipliers_gradient_matches_a_directional_difference() {
        let batch = 3;
        let d = dual(Model::Pilotnet, batch, LossKind::Mse).unwrap();
        let net = dual(Model::Pilotnet, batch, LossKind::Mse).unwrap().net;
        let mut s = Session::new(Backend::cpu(), net, 5, Default::default()).unwrap();
        let x: Vec<f32> = (0..batch * frame::LEN).map(|i| 0.5 + 0.4 * ((i as f32) * 0.37).sin()).collect();
        s.set_images(&x, None).unwrap();
        s.set_labels(&[6.0, -5.0, 7.0]).unwrap();
        let features = Part { from: Vec::new(), to: vec![d.features] };
        let (shift, _) = probe(&mut s, &d, batch, false);
        let mut ops = s.built.forward_part(&features, Mode::Eval, false, LossSlots::Scratch);
        ops.push(shift.op(ShiftPass::Mean));
        s.compile("features", &ops).unwrap();
        s.run("features").unwrap();
        let c = shift.c;
        let multipliers: Vec<f32> = (0..2 * c).map(|k| 0.6 + 0.8 * ((k as f32 * 0.71).sin() * 0.5 + 0.5)).collect();
        let state = |m: &[f32]| [m, &vec![0.0; 2 * c][..]].concat();
        let (_, with_grads) = probe(&mut s, &d, batch, true);
        s.compile("gradient", &with_grads).unwrap();
        s.backend.write_f32(shift.state.buf, 0, &state(&multipliers)).unwrap();
        s.run("gradient").unwrap();
        let after = s.backend.read_f32(shift.state.buf).unwrap();
        let v: Vec<f32> = (0..2 * c).map(|k| if (k * 7919) % 13 < 6 { 1.0 } else { -1.0 }).collect();
        let analytic: f64 = after[2 * c..].iter().zip(&v).map(|(g, v)| (g * v) as f64).sum();
        let (_, loss_only) = probe(&mut s, &d, batch, false);
        s.compile("loss", &loss_only).unwrap();
        let h = 1e-2f32;
        let mut loss_at = |sign: f32| -> f64 {
            let m: Vec<f32> = multipliers.iter().zip(&v).map(|(m, v)| m + sign * h * v).collect();
            s.backend.write_f32(shift.state.buf, 0, &state(&m)).unwrap();
            s.run("loss").unwrap();
            s.losses().unwrap()[1].1 as f64
        };
        let numeric = (loss_at(1.0) - loss_at(-1.0)) / (2.0 * h as f64);
        assert!(analytic.abs() > 1e-3, "a gradient to compare: {analytic}");
        assert!((numeric - analytic).abs() <= 0.05 * analytic.abs(), "analytic {analytic} numeric {numeric}");
    }

    /// A Standard PilotNet's weights load into AdvBN's network (BatchNorms at the identity) as
    /// the same function, up to BatchNorm's eps; a file that lacks a convolution's tensor is
    /// refused by name.
    #[test]
    fn a_standard_run_loads_as_the_same_function() {
        let dir = std::env::temp_dir().join(format!("autojoin-advbn-init-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let batch = 2;
        let standard = Model::Pilotnet.net(batch, crate::models::Objective::Regression, LossKind::L1, false).unwrap();
        let mut plain = Session::new(Backend::cpu(), standard, 9, Default::default()).unwrap();
        let run = crate::run::RunDir::new(&dir);
        let identity =
            crate::run::Identity { method: "standard".into(), model: Model::Pilotnet, backbone: Model::Pilotnet.backbone() };
        run.save_model(&plain.built.graph.params, &plain.parameters().unwrap(), &identity, &[]).unwrap();
        let mut advbn = Session::new(Backend::cpu(), dual(Model::Pilotnet, batch, LossKind::L1).unwrap().net, 1, Default::default()).unwrap();
        let said = load_from(&dir, &mut advbn).unwrap();
        assert!(said.contains("took 18 tensors") && said.contains("bn1.weight") && said.contains("0 of the file's tensors left unused"), "{said}");
        let x: Vec<f32> = (0..batch * frame::LEN).map(|i| 0.5 + 0.4 * ((i as f32) * 0.13).sin()).collect();
        let predict = |s: &mut Session| {
            s.set_images(&x, None).unwrap();
            s.evaluate().unwrap();
            s.read(s.net.angle).unwrap()
        };
        let (a, b) = (predict(&mut plain), predict(&mut advbn));
        for (a, b) in a.iter().zip(&b) {
            assert!((a - b).abs() <= 1e-4 * a.abs().max(1e-2), "Standard {a}, AdvBN {b}");
        }
        let conv1 = plain.built.graph.params.by_name("conv1.weight").unwrap().clone();
        let values = plain.parameters().unwrap();
        let only = [("conv1.weight", conv1.shape.clone(), &values[conv1.offset..conv1.offset + conv1.len])];
        crate::models::save_tensors(&run.file(crate::run::MODEL), &only, None).unwrap();
        let err = load_from(&dir, &mut advbn).unwrap_err().to_string();
        assert!(err.contains("conv1.bias is missing"), "{err}");
        std::fs::remove_dir_all(dir).unwrap();
    }

    fn gpu_session(batch: usize) -> (Session, InputStage) {
        let (_, session, input) =
            super::super::test_session(&AdvBn, &config(), DeviceChoice::Gpu.open().unwrap(), 48, batch);
        (session, input)
    }

    /// With no ascent steps the adversarial path sees the clean features (a = b = 1).
    #[test]
    fn with_no_steps_the_adversarial_features_are_the_clean_ones() {
        let batch = 5;
        let (mut session, input) = gpu_session(batch);
        let d = dual(Model::Pilotnet, batch, LossKind::L1).unwrap();
        let ops = adversarial_step_ops(&config(), &mut session, &input, 0).unwrap();
        session.compile("probe", &ops).unwrap();
        input.set_batch(&mut session, &(0..batch).collect::<Vec<_>>()).unwrap();
        session.run("probe").unwrap();
        let (clean, shifted) = (session.read(d.features).unwrap(), session.read(d.shifted).unwrap());
        assert!(clean.iter().zip(&shifted).all(|(a, b)| (a - b).abs() <= 1e-6 * a.abs().max(1.0)));
        assert!(clean.iter().any(|&v| v != 0.0));
    }

    /// The phase change copies the clean BatchNorms after the cut into their twins; a phase-2
    /// step then leaves every parameter and statistic below the cut exactly as it was, moves
    /// the layers after it, and the ascent moved the multipliers off 1.
    #[test]
    fn phase_two_trains_only_the_layers_after_the_cut() {
        let batch = 6;
        let (mut session, input) = gpu_session(batch);
        let frames: Vec<usize> = (0..batch).collect();
        let phase = |program| Step { frames: frames.clone(), images: Images::Clean, program };
        for _ in 0..3 {
            run_step(&mut session, &input, &phase(TRAIN), &[], &[]).unwrap();
        }
        copy_clean_norms(&mut session).unwrap();
        session.reset_optimizer().unwrap();
        let params = session.built.graph.params.clone();
        let before = session.parameters().unwrap();
        let value = |values: &[f32], name: &str| {
            let p = params.by_name(name).unwrap_or_else(|| panic!("{name}"));
            values[p.offset..p.offset + p.len].to_vec()
        };
        for field in ["weight", "bias", "running_mean", "running_var", "num_batches_tracked"] {
            assert_eq!(value(&before, &format!("bn5_adv.{field}")), value(&before, &format!("bn5.{field}")));
        }
        assert_ne!(value(&before, "bn5.running_mean"), vec![0.0; 64], "phase 1 moved the statistics");
        run_step(&mut session, &input, &phase(ADVERSARIAL_STEP), &[], &[]).unwrap();
        let after = session.parameters().unwrap();
        let below_cut = ["conv1", "bn1", "conv2", "bn2", "conv3", "bn3", "conv4", "bn4"];
        let moved = |p: &crate::graph::Param| before[p.offset..p.offset + p.len] != after[p.offset..p.offset + p.len];
        for (_, p) in params.iter() {
            let layer = p.name.rsplit_once('.').unwrap().0;
            if below_cut.contains(&layer) {
                assert!(!moved(p), "{} changed in phase 2", p.name);
            } else {
                // Every layer after the cut moves (a single bias may see a zero gradient).
                let layer_moved = params.iter().any(|(_, q)| q.name.starts_with(&format!("{layer}.")) && moved(q));
                assert!(layer_moved, "{layer} did not change in phase 2");
            }
        }
        let c = 64;
        let state = session.scratch(MULTIPLIERS, 4 * c, DType::F32).unwrap();
        let multipliers = session.backend.read_f32(state).unwrap();
        assert!(multipliers[..2 * c].iter().all(|m| (LOW..=HIGH).contains(m)));
        assert!(multipliers[..2 * c].iter().any(|&m| m != 1.0), "the ascent moved the multipliers");
        let losses = session.losses().unwrap();
        assert_eq!(losses.iter().map(|(n, _)| n.as_str()).collect::<Vec<_>>(), ["regression", "adversarial"]);
    }
}
