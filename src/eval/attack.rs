//! FGSM and PGD (L-infinity, pixels in [0, 1]) crafted on the GPU against a source model in
//! evaluation mode, whose parameters are never updated. The settings are ours (the paper's
//! authors published no attack code): FGSM x' = clip01(x + eps sign grad); PGD with `steps` steps
//! of alpha = 2.5 eps / steps from a uniform random start in the eps-ball, each step projected
//! back onto the ball and [0, 1]. The loss is the source network's own L1 loss against the true
//! label: for a single-output regressor the sign of d loss / d x is the same under L1 and MSE.

use std::path::Path;

use crate::data::Dataset;
use crate::device::DeviceChoice;
use crate::error::{Error, Result};
use crate::frame;
use crate::graph::Mode;
use crate::input::InputStage;
use crate::models::{self, Session};
use crate::ops::adversarial::attack::{Attack, Form};
use crate::ops::nn::elementwise::Elementwise;
use crate::ops::{BufId, DType, Op, View};
use crate::run::RunDir;

/// The paper's epsilons (appendix).
pub const EPSILONS: [f32; 5] = [0.01, 0.025, 0.05, 0.075, 0.1];
/// PGD steps by default.
pub const PGD_STEPS: usize = 10;
/// PGD's step size as a multiple of eps / steps.
const PGD_STEP_SCALE: f32 = 2.5;

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum AttackMethod {
    Fgsm,
    Pgd,
}

crate::named::impl_named!(AttackMethod {
    Fgsm = "fgsm": "one signed-gradient step of size epsilon",
    Pgd = "pgd": "projected gradient descent: signed steps within the epsilon ball",
});

/// How the attack suites are crafted.
#[derive(Clone, Debug, PartialEq)]
pub struct AttackSettings {
    /// The run whose model crafts the images (transfer); `None`: the model under test (white-box).
    pub from: Option<std::path::PathBuf>,
    pub epsilons: Vec<f32>,
    pub pgd_steps: usize,
}

impl Default for AttackSettings {
    fn default() -> Self {
        AttackSettings { from: None, epsilons: EPSILONS.to_vec(), pgd_steps: PGD_STEPS }
    }
}

impl AttackSettings {
    pub fn validate(&self) -> Result<()> {
        if let Some(e) = self.epsilons.iter().find(|e| !(0.0..=1.0).contains(*e)) {
            return Err(Error::setting("--epsilons", format!("--epsilons: {e} is outside [0, 1]")));
        }
        if self.epsilons.is_empty() || self.pgd_steps == 0 {
            return Err(Error::setting(
                "--epsilons",
                "--epsilons needs at least one value and --pgd-steps must be positive",
            ));
        }
        if let Some(from) = &self.from {
            let model = RunDir::new(from).file(crate::run::MODEL);
            std::fs::File::open(&model).map_err(|e| Error::io(&model, e))?;
        }
        Ok(())
    }
}

/// The attack on the image now in `session`'s input (which must take a gradient): keep it in
/// `clean`, then the gradient passes (evaluation mode, no update) and steps, turning the input
/// into the adversarial image in place.
pub fn attack_ops(
    session: &Session,
    clean: View,
    method: AttackMethod,
    epsilon: f32,
    steps: usize,
    key: u32,
) -> Vec<Op> {
    let s = session;
    let x = s.built.value(s.net.image);
    let grad = s.built.grad(s.net.image).expect("the attacked input takes a gradient");
    let n = s.built.len(s.net.image);
    let mut ops = vec![Elementwise::scale(x, clean, n, 1.0)];
    let attack = |form| Attack { form, x, x0: clean, n, epsilon }.op();
    let (passes, alpha) = match method {
        AttackMethod::Fgsm => (1, epsilon),
        AttackMethod::Pgd => {
            ops.push(attack(Form::Start { key }));
            (steps, PGD_STEP_SCALE * epsilon / steps as f32)
        }
    };
    for _ in 0..passes {
        ops.extend(s.input_gradient_ops(Mode::Eval));
        ops.push(attack(Form::Step { grad, alpha }));
    }
    ops
}

/// A source model on the GPU with its own copy of the frames it attacks.
pub struct Crafter {
    session: Session,
    input: InputStage,
    clean: BufId,
}

impl Crafter {
    /// The best model of `run` at `batch`, with the input gradient on, over `data`.
    pub fn new(run: &Path, data: &Dataset, batch: usize, device: DeviceChoice) -> Result<Crafter> {
        let mut net = super::regression_net(run, batch)?;
        net.graph.want_grad(net.tensors.image);
        let mut session = Session::new(device.open()?, net, 0, Default::default())?;
        let weights = RunDir::new(run).load_model(&session.built.graph.params)?;
        session.set_parameters(&weights)?;
        session.drop_program(models::TRAIN);
        let input = InputStage::new(&mut session, data, batch)?;
        let clean = session.backend.alloc(batch * frame::LEN, DType::F32, "attack clean image")?;
        Ok(Crafter { session, input, clean })
    }

    /// One program: gather the batch, then the attack (see [`attack_ops`]), one submission.
    fn ops(&self, method: AttackMethod, epsilon: f32, steps: usize, key: u32) -> Vec<Op> {
        let mut ops = self.input.ops(&self.session, false);
        ops.extend(attack_ops(&self.session, View::whole(self.clean), method, epsilon, steps, key));
        ops
    }

    /// Adversarial versions (CHW f32 in [0, 1], the network input) of the frames at `indices`
    /// (exactly one batch); `key` seeds PGD's random start.
    pub fn craft(
        &mut self,
        indices: &[usize],
        method: AttackMethod,
        epsilon: f32,
        steps: usize,
        key: u32,
    ) -> Result<Vec<f32>> {
        let ops = self.ops(method, epsilon, steps, key);
        self.session.compile("attack", &ops)?;
        self.input.set_batch(&mut self.session, indices)?;
        self.session.run("attack")?;
        let adversarial = self.session.read(self.session.net.image)?;
        self.session.drop_program("attack");
        Ok(adversarial)
    }

    /// The source model's predictions and mean L1 loss on the network input now in place.
    pub fn predict(&mut self) -> Result<(Vec<f32>, f32)> {
        self.session.reset_losses()?;
        self.session.compile("predict", &self.session.forward_ops(Mode::Eval))?;
        self.session.run("predict")?;
        let angles = self.session.read(self.session.net.angle)?;
        let loss = self.session.losses()?.iter().map(|(_, v)| v).sum();
        Ok((angles, loss))
    }

    /// Write a batch of network inputs (to predict on them).
    pub fn set_images(&mut self, images: &[f32]) -> Result<()> {
        self.session.set_images(images, None)
    }

    pub fn batch(&self) -> usize {
        self.session.batch()
    }
}

/// One attacked image and what the source model makes of it.
#[derive(Clone, Debug)]
pub struct AttackedImage {
    /// HWC RGB u8 at the network's 200 x 66.
    pub image: Vec<u8>,
    /// The source model's steering-wheel angles (degrees) on the clean and the attacked image.
    pub before: f32,
    pub after: f32,
}

/// Attack the frame in `path`, whose true steering-wheel angle is `label_degrees`, with the best
/// model of `run`.
#[allow(clippy::too_many_arguments)]
pub fn attack_image(
    run: &Path,
    path: &Path,
    label_degrees: f32,
    method: AttackMethod,
    epsilon: f32,
    steps: usize,
    seed: u32,
    device: DeviceChoice,
) -> Result<AttackedImage> {
    AttackSettings { from: None, epsilons: vec![epsilon], pgd_steps: steps }.validate()?;
    if !label_degrees.is_finite() {
        return Err(Error::setting("--label", format!("--label {label_degrees} is not a finite angle")));
    }
    // Cut as the run's own frames were.
    let frame = frame::load(path, RunDir::new(run).settings()?.load.crop)?;
    let label = label_degrees / crate::data::STEERING_RATIO;
    let data = Dataset {
        images: frame.clone(),
        labels: vec![label],
        names: vec![path.display().to_string()],
        roles: None,
        views: None,
        throttle: None,
        speed: None,
    };
    let mut crafter = Crafter::new(run, &data, 1, device)?;
    let adversarial = crafter.craft(&[0], method, epsilon, steps, seed)?;
    let degrees = |(angles, _): (Vec<f32>, f32)| angles[0] * crate::data::STEERING_RATIO;
    crafter.set_images(&frame::to_network(&frame))?;
    let before = degrees(crafter.predict()?);
    crafter.set_images(&adversarial)?;
    let after = degrees(crafter.predict()?);
    Ok(AttackedImage { image: frame::from_network(&adversarial), before, after })
}
