//! Models: the PilotNet and ResNet-50 encoders and regression heads, the AutoJoin decoder, and
//! a [`Session`] that owns one built network on a backend and runs training steps.

mod checkpoint;
mod imported;
pub mod resnet;
pub mod saliency;
mod session;

pub use checkpoint::{
    load_params, load_safetensors, load_tensors, load_tensors_metadata, not_finite, save_safetensors, save_tensors,
};
pub use imported::{Imported, ModelKey, loaded};
pub use session::{EVALUATE, Session, TRAIN, Twin};

use crate::error::Result;
use crate::frame;
use crate::graph::{Bias, Graph, TensorId};
use crate::ops::nn::activation::Kind;
use crate::ops::nn::loss::LossKind;

/// Width of PilotNet's encoder output z.
pub const LATENT: usize = 50;

/// `--model`: the backbone (encoder and head; the decoder is the same for both).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Model {
    /// Nvidia's PilotNet (docs/method.md, Models).
    #[default]
    Pilotnet,
    /// torchvision's ResNet-50.
    Resnet50,
}

crate::named::impl_named!(Model {
    Pilotnet = "pilotnet": "Nvidia's PilotNet (docs/method.md, Models)",
    Resnet50 = "resnet50": "torchvision's ResNet-50",
});

/// `--outputs`: what a model predicts. Steering always; throttle beside it where asked.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Output {
    Steering,
    Throttle,
}

crate::named::impl_named!(Output {
    Steering = "steering": "the steering angle (always first)",
    Throttle = "throttle": "the throttle recorded with each frame, from a head of its own",
});

/// A model's outputs as runs from before `--outputs` have them: steering alone.
pub fn steering_only() -> Vec<Output> {
    vec![Output::Steering]
}

/// A backbone's layers: PilotNet (plain, or with BatchNorm after each convolution as AdvBN
/// trains it), a ResNet of some shape (ResNet-50, or a narrow one in tests that follows the
/// same code path), or a model read from an ONNX file ([`Imported`]; `None` in a run's settings
/// before the run folder's copy of the file is read).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Backbone {
    PilotNet,
    PilotNetBn,
    ResNet(resnet::ResNetShape),
    Onnx(Option<ModelKey>),
}

impl Backbone {
    /// The backbones a run's model can have, by the name `config.json` records.
    const NAMED: [(&'static str, Backbone); 4] = [
        ("pilotnet", Backbone::PilotNet),
        ("pilotnet-bn", Backbone::PilotNetBn),
        ("resnet50", Backbone::ResNet(resnet::RESNET50)),
        ("resnet50-dubin", Backbone::ResNet(resnet::RESNET50_DUBIN)),
    ];

    /// Its name in `config.json`; `None` for a shape only tests build.
    pub fn name(self) -> Option<&'static str> {
        if let Backbone::Onnx(_) = self {
            return Some(ONNX);
        }
        Self::NAMED.iter().find(|(_, b)| *b == self).map(|(n, _)| *n)
    }

    /// The imported model, for a backbone read from an ONNX file.
    pub fn imported(self) -> Result<Option<std::sync::Arc<Imported>>> {
        match self {
            Backbone::Onnx(Some(key)) => Ok(Some(loaded(key))),
            Backbone::Onnx(None) => Err(crate::Error::invalid("the run's ONNX model (source.onnx) was not read")),
            _ => Ok(None),
        }
    }

    /// The imported model, which `what` needs.
    fn onnx_model(self) -> Result<std::sync::Arc<Imported>> {
        self.imported()?.ok_or_else(|| crate::Error::invalid("not an imported model"))
    }
}

/// The backbone name of a model read from an ONNX file.
pub const ONNX: &str = "onnx";

impl serde::Serialize for Backbone {
    fn serialize<S: serde::Serializer>(&self, s: S) -> std::result::Result<S::Ok, S::Error> {
        let name = self.name().ok_or_else(|| serde::ser::Error::custom(format!("{self:?} has no name")))?;
        s.serialize_str(name)
    }
}

impl<'de> serde::Deserialize<'de> for Backbone {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> std::result::Result<Backbone, D::Error> {
        let name = String::deserialize(d)?;
        if name == ONNX {
            return Ok(Backbone::Onnx(None));
        }
        Self::NAMED.iter().find(|(n, _)| *n == name).map(|(_, b)| *b).ok_or_else(|| {
            let names: Vec<&str> = Self::NAMED.iter().map(|(n, _)| *n).collect();
            serde::de::Error::custom(format!("unknown backbone {name:?}; one of {}", names.join(", ")))
        })
    }
}

impl Model {
    pub fn backbone(self) -> Backbone {
        match self {
            Model::Pilotnet => Backbone::PilotNet,
            Model::Resnet50 => Backbone::ResNet(resnet::RESNET50),
        }
    }

    /// The whole network for `objective` at `batch` (see [`Backbone::net`]).
    pub fn net(self, batch: usize, objective: Objective, loss: LossKind, per_sample: bool) -> Result<Net> {
        self.backbone().net(batch, objective, loss, per_sample)
    }
}

/// Which parts the network has and how its losses are weighted.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Objective {
    /// Encoder + head, L1 regression loss only (Standard, FSRI).
    Regression,
    /// Encoder + head + decoder: lambda1 * MSE(reconstruction, clean) + lambda2 * L1(angle, label),
    /// and with lambda3 > 0 the feedback loop: + lambda3 * L1(head(encoder(reconstruction)), label),
    /// the encoder and head the same layers (shared parameters) as the main pass's.
    Joint { lambda1: f32, lambda2: f32, lambda3: f32 },
    /// Encoder + head over `views` blocks of the same images (block 0 clean; AugMix, AugMax):
    /// the regression loss on block 0 plus lambda times the consistency of all blocks.
    Consistency { lambda: f32, views: usize },
    /// Encoder + head over `views` blocks of copies of the same images (MaxUp on a network with
    /// batch statistics): the regression loss of each image's worst copy.
    WorstOf { views: usize },
}

/// A PilotNet graph and the tensors a caller touches.
#[derive(Clone, Debug)]
pub struct Net {
    pub graph: Graph,
    pub tensors: NetTensors,
}

/// The tensors of a [`Net`] a caller touches.
#[derive(Clone, Copy, Debug)]
pub struct NetTensors {
    /// The (possibly perturbed) image fed forward, `[3, 66, 200]`.
    pub image: TensorId,
    /// Labels, `[1]` per sample.
    pub label: TensorId,
    /// The reconstruction target (the clean image), when there is a decoder.
    pub clean: Option<TensorId>,
    pub z: TensorId,
    pub angle: TensorId,
    pub reconstruction: Option<TensorId>,
    pub regression_loss: TensorId,
    pub reconstruction_loss: Option<TensorId>,
    /// The second output, where the network has one ([`Net::with_throttle`]), and its target.
    pub throttle: Option<TensorId>,
    pub throttle_label: Option<TensorId>,
    /// The recorded speed over [`SPEED_SCALE`], where the throttle head takes it as an input.
    pub speed: Option<TensorId>,
}

/// The speed the throttle head's input divides a recorded speed by: the Udacity simulator's
/// top speed, 30 mph, so that its input lies in [0, 1].
pub const SPEED_SCALE: f32 = 30.0;

/// The throttle head's parameters are named `throttle.fc1.*` and `throttle.fc2.*`.
pub const THROTTLE_HEAD: &str = "throttle";

impl Net {
    /// This network with a second output, the throttle: a head of its own on z (fc 10, ELU,
    /// fc 1), beside the steering head, and `weight` x L1(throttle, recorded throttle) beside
    /// the network's other losses (its target is a second label, `throttle_label`). With
    /// `speed`, the head's input is z and the recorded speed (an input `speed`, over
    /// [`SPEED_SCALE`]) side by side: fc1 of the pair is fc1 of z plus `throttle.speed` (no bias)
    /// of the speed. Steering's layers, losses and parameters stay what they were.
    pub fn with_throttle(mut self, weight: f32, speed: bool) -> Result<Net> {
        let g = &mut self.graph;
        let target = g.input("throttle_label", &[1]);
        let mut h = g.linear(&format!("{THROTTLE_HEAD}.fc1"), self.tensors.z, 10, Bias::Yes);
        if speed {
            let s = g.input("speed", &[1]);
            let from_speed = g.linear(&format!("{THROTTLE_HEAD}.speed"), s, 10, Bias::No);
            h = g.add("throttle.fc1+speed", h, from_speed)?;
            self.tensors.speed = Some(s);
        }
        let h = g.activation(Kind::Elu, h);
        let throttle = g.linear(&format!("{THROTTLE_HEAD}.fc2"), h, 1, Bias::Yes);
        g.loss("throttle", LossKind::L1, weight, throttle, target)?;
        self.tensors.throttle = Some(throttle);
        self.tensors.throttle_label = Some(target);
        Ok(self)
    }
}

/// PilotNet's convolutions: (name, out channels, kernel, stride). The first four are the
/// features below AdvBN's cut.
const PILOTNET_CONVS: [(&str, usize, usize, usize); 5] =
    [("conv1", 24, 5, 2), ("conv2", 36, 5, 2), ("conv3", 48, 5, 2), ("conv4", 64, 3, 1), ("conv5", 64, 3, 1)];
const PILOTNET_CUT: usize = 4;

/// PilotNet's conv `index` (0-based) and its ELU; with `norm`, a BatchNorm between them named
/// `bn{index + 1}{suffix}` (the AutoJoin authors' `nvidia_advbn`).
fn pilotnet_conv(g: &mut Graph, h: TensorId, index: usize, norm: Option<&str>) -> Result<TensorId> {
    let (name, co, k, stride) = PILOTNET_CONVS[index];
    let mut h = g.conv2d(name, h, co, [k, k], stride, [0; 4], Bias::Yes)?;
    if let Some(suffix) = norm {
        h = g.batch_norm2d(&format!("bn{}{suffix}", index + 1), h)?;
    }
    Ok(g.activation(Kind::Elu, h))
}

/// PilotNet's layers from the cut to z: conv5, then fc1 and fc2, ELU after each.
fn pilotnet_after_cut(g: &mut Graph, f: TensorId, norm: Option<&str>) -> Result<TensorId> {
    let h = pilotnet_conv(g, f, PILOTNET_CUT, norm)?;
    let flat = g.sample_len(h);
    let h = g.reshape(h, &[flat])?;
    let h = g.linear("fc1", h, 100, Bias::Yes);
    let h = g.activation(Kind::Elu, h);
    let h = g.linear("fc2", h, LATENT, Bias::Yes);
    Ok(g.activation(Kind::Elu, h))
}

/// Regression head: fc 50 -> 10, ELU, fc 10 -> 1.
pub fn head(g: &mut Graph, z: TensorId) -> TensorId {
    let h = g.linear("fc3", z, 10, Bias::Yes);
    let h = g.activation(Kind::Elu, h);
    g.linear("fc4", h, 1, Bias::Yes)
}

/// Decoder: fc 50 -> 4160, ReLU, 64x5x13, four stride-2 ConvTranspose2d to 3x66x200, Sigmoid.
/// An encoder output that is a map (an imported model's last convolution) is read flattened.
pub fn decoder(g: &mut Graph, z: TensorId) -> Result<TensorId> {
    let z = match g.shape(z).len() {
        1 => z,
        _ => {
            let len = g.sample_len(z);
            g.reshape(z, &[len])?
        }
    };
    let h = g.linear("decoder.fc", z, 64 * 5 * 13, Bias::Yes);
    let h = g.activation(Kind::Relu, h);
    let mut h = g.reshape(h, &[64, 5, 13])?;
    let layers = [
        ("decoder.deconv1", 32, [1, 1], [0, 0], Kind::Relu),
        ("decoder.deconv2", 16, [1, 1], [0, 0], Kind::Relu),
        ("decoder.deconv3", 8, [1, 0], [0, 0], Kind::Relu),
        ("decoder.deconv4", 3, [1, 0], [1, 1], Kind::Sigmoid),
    ];
    for (name, co, padding, output_padding, act) in layers {
        h = g.conv_transpose2d(name, h, co, [3, 3], 2, padding, output_padding, Bias::Yes)?;
        h = g.activation(act, h);
    }
    Ok(h)
}

/// PilotNet for one objective at one batch size, with the L1 regression loss.
pub fn pilotnet(batch: usize, objective: Objective) -> Result<Net> {
    Backbone::PilotNet.net(batch, objective, LossKind::L1, false)
}

impl Backbone {
    /// The layers below AdvBN's cut: PilotNet's conv1-4, ResNet's stem and stage 1.
    pub fn features(self, g: &mut Graph, x: TensorId) -> Result<TensorId> {
        match self {
            Backbone::PilotNet | Backbone::PilotNetBn => {
                let mut h = x;
                for index in 0..PILOTNET_CUT {
                    h = pilotnet_conv(g, h, index, self.norm(""))?;
                }
                Ok(h)
            }
            Backbone::ResNet(shape) => resnet::features(g, x, shape),
            Backbone::Onnx(_) => Err(no_cut()),
        }
    }

    /// The layers from the cut to z, every BatchNorm named with `bn_suffix` (AdvBN's
    /// adversarial twins of the clean ones: the same convolutions and linear layers under
    /// [`Graph::sharing_parameters`], their own normalisation).
    pub fn after_cut(self, g: &mut Graph, f: TensorId, bn_suffix: &str) -> Result<TensorId> {
        match self {
            Backbone::PilotNet | Backbone::PilotNetBn => pilotnet_after_cut(g, f, self.norm(bn_suffix)),
            Backbone::ResNet(shape) => resnet::after_cut(g, f, shape, bn_suffix),
            Backbone::Onnx(_) => Err(no_cut()),
        }
    }

    /// PilotNet's BatchNorm naming, where it has BatchNorm.
    fn norm(self, suffix: &str) -> Option<&str> {
        (self == Backbone::PilotNetBn).then_some(suffix)
    }

    /// The encoder to z (PilotNet, docs/method.md, Models: five convs and two linear layers, ELU after
    /// every layer).
    fn encoder(self, g: &mut Graph, x: TensorId) -> Result<TensorId> {
        if let Backbone::Onnx(_) = self {
            return self.onnx_model()?.net.build(g, crate::graph::Side::Below, x);
        }
        let f = self.features(g, x)?;
        self.after_cut(g, f, "")
    }

    pub fn head(self, g: &mut Graph, z: TensorId) -> Result<TensorId> {
        match self {
            Backbone::PilotNet | Backbone::PilotNetBn => Ok(head(g, z)),
            Backbone::ResNet(_) => Ok(resnet::head(g, z)),
            Backbone::Onnx(_) => self.onnx_model()?.net.build(g, crate::graph::Side::Above, z),
        }
    }

    /// The network for one objective at one batch size with the regression loss `loss`; with
    /// `per_sample`, each sample's regression loss is kept in the loss tensor (MaxUp picks by
    /// it).
    pub fn net(self, batch: usize, objective: Objective, loss: LossKind, per_sample: bool) -> Result<Net> {
        build_net(self, batch, objective, loss, per_sample)
    }

    /// The network that evaluates a model of this backbone at `batch` (encoder and head), with
    /// the throttle head where `throttle` (taking the speed where `speed`). The throttle loss's
    /// weight matters to training only.
    pub fn inference_net(self, batch: usize, throttle: bool, speed: bool) -> Result<Net> {
        let net = self.net(batch, Objective::Regression, LossKind::L1, false)?;
        if throttle { net.with_throttle(1.0, speed) } else { Ok(net) }
    }

    /// The least value of the activation at the cut (ELU: -1, ReLU: 0); none for an imported
    /// model, which has no cut (AdvBN does not train one).
    pub fn feature_floor(self) -> Option<f32> {
        match self {
            Backbone::PilotNet | Backbone::PilotNetBn => Some(-1.0),
            Backbone::ResNet(_) => Some(0.0),
            Backbone::Onnx(_) => None,
        }
    }
}

/// The refusal of AdvBN's cut in an imported model.
fn no_cut() -> crate::Error {
    crate::Error::invalid("an imported model has no AdvBN cut (features below it, the rest above)")
}

fn build_net(backbone: Backbone, batch: usize, objective: Objective, loss: LossKind, per_sample: bool) -> Result<Net> {
    let mut g = Graph::new(batch);
    let image = g.input("image", &frame::SHAPE);
    let label = g.input("label", &[1]);
    let z = backbone.encoder(&mut g, image)?;
    let angle = backbone.head(&mut g, z)?;
    let regression = |g: &mut Graph, weight: f32| {
        if per_sample {
            g.loss_per_sample("regression", loss, weight, angle, label)
        } else {
            g.loss("regression", loss, weight, angle, label)
        }
    };
    let (clean, reconstruction, reconstruction_loss, regression_loss) = match objective {
        Objective::Regression => (None, None, None, regression(&mut g, 1.0)?),
        Objective::Joint { lambda1, lambda2, lambda3 } => {
            let clean = g.input("clean", &frame::SHAPE);
            let recon = decoder(&mut g, z)?;
            let recon_loss = g.loss("reconstruction", LossKind::Mse, lambda1, recon, clean)?;
            let regression_loss = regression(&mut g, lambda2)?;
            if lambda3 > 0.0 {
                let fed_back = g.sharing_parameters(|g| -> Result<TensorId> {
                    let z = backbone.encoder(g, recon)?;
                    backbone.head(g, z)
                })?;
                g.loss("feedback", loss, lambda3, fed_back, label)?;
            }
            (Some(clean), Some(recon), Some(recon_loss), regression_loss)
        }
        Objective::Consistency { lambda, views } => {
            (None, None, None, g.consistency_loss("views", loss, lambda, views, angle, label)?)
        }
        Objective::WorstOf { views } => (None, None, None, g.worst_view_loss("regression", loss, views, angle, label)?),
    };
    let tensors = NetTensors {
        image,
        label,
        clean,
        z,
        angle,
        reconstruction,
        regression_loss,
        reconstruction_loss,
        throttle: None,
        throttle_label: None,
        speed: None,
    };
    Ok(Net { graph: g, tensors })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::graph::Init;

    /// Every intermediate shape of docs/method.md (Models), and PyTorch's parameter names and layouts.
    #[test]
    fn pilotnet_shapes_and_parameter_names() {
        let net = pilotnet(4, Objective::Joint { lambda1: 1.0, lambda2: 10.0, lambda3: 0.0 }).unwrap();
        let g = &net.graph;
        let shapes: Vec<(String, Vec<usize>)> = g
            .nodes
            .iter()
            .filter(|n| {
                n.name.starts_with("conv")
                    || n.name.starts_with("fc")
                    || n.name.starts_with("decoder")
                    || n.name == "reshape"
            })
            .map(|n| (n.name.clone(), g.shape(n.output).to_vec()))
            .collect();
        let expected: Vec<(&str, Vec<usize>)> = vec![
            ("conv1", vec![24, 31, 98]),
            ("conv2", vec![36, 14, 47]),
            ("conv3", vec![48, 5, 22]),
            ("conv4", vec![64, 3, 20]),
            ("conv5", vec![64, 1, 18]),
            ("reshape", vec![1152]),
            ("fc1", vec![100]),
            ("fc2", vec![50]),
            ("fc3", vec![10]),
            ("fc4", vec![1]),
            ("decoder.fc", vec![4160]),
            ("reshape", vec![64, 5, 13]),
            ("decoder.deconv1", vec![32, 9, 25]),
            ("decoder.deconv2", vec![16, 17, 49]),
            ("decoder.deconv3", vec![8, 33, 99]),
            ("decoder.deconv4", vec![3, 66, 200]),
        ];
        let got: Vec<(&str, Vec<usize>)> = shapes.iter().map(|(n, s)| (n.as_str(), s.clone())).collect();
        assert_eq!(got, expected);
        assert_eq!(g.shape(net.tensors.z), &[LATENT]);
        let p = |name: &str| g.params.by_name(name).unwrap_or_else(|| panic!("{name}")).shape.clone();
        assert_eq!(p("conv1.weight"), vec![24, 3, 5, 5]);
        assert_eq!(p("conv5.bias"), vec![64]);
        assert_eq!(p("fc1.weight"), vec![100, 1152]);
        assert_eq!(p("fc4.weight"), vec![1, 10]);
        assert_eq!(p("decoder.fc.weight"), vec![4160, 50]);
        assert_eq!(p("decoder.deconv1.weight"), vec![64, 32, 3, 3]);
        assert_eq!(p("decoder.deconv4.weight"), vec![8, 3, 3, 3]);
        assert_eq!(g.params.len(), 2 * (5 + 2 + 2 + 1 + 4));
    }

    /// The feedback loop adds a loss node and no parameters (its encoder and head are the main
    /// pass's); with lambda3 = 0 the network is AutoJoin's as it was. Its parameter gradient,
    /// through both uses of every shared layer and the decoder between them, matches a central
    /// difference along a random direction on the CPU reference.
    #[test]
    fn the_feedback_loop_shares_the_encoder_and_its_gradient_matches_a_difference() {
        use crate::graph::Mode;
        use crate::ops::Backend;
        let plain = pilotnet(1, Objective::Joint { lambda1: 1.0, lambda2: 10.0, lambda3: 0.0 }).unwrap();
        let fed = pilotnet(1, Objective::Joint { lambda1: 1.0, lambda2: 10.0, lambda3: 2.0 }).unwrap();
        assert_eq!(fed.graph.params.total(), plain.graph.params.total());
        let losses = |net: &Net| -> Vec<String> {
            net.graph.nodes.iter().filter(|n| n.layer.loss().is_some()).map(|n| n.name.clone()).collect()
        };
        assert_eq!(losses(&plain), ["reconstruction", "regression"]);
        assert_eq!(losses(&fed), ["reconstruction", "regression", "feedback"]);
        let mut s = Session::new(Backend::cpu(), fed, 4, Default::default()).unwrap();
        let x: Vec<f32> = (0..frame::LEN).map(|i| 0.5 + 0.4 * ((i as f32) * 0.37).sin()).collect();
        s.set_labels(&[3.0]).unwrap();
        s.set_images(&x, None).unwrap();
        s.compile("gradient", &s.gradient_ops(Mode::Eval)).unwrap();
        s.run("gradient").unwrap();
        let grad = s.backend.read_f32(s.built.buffers.grads).unwrap();
        let theta = s.parameters().unwrap();
        let v: Vec<f32> = (0..theta.len()).map(|i| if (i * 7919) % 13 < 6 { 1.0 } else { -1.0 }).collect();
        let analytic: f64 = grad.iter().zip(&v).map(|(g, v)| (g * v) as f64).sum();
        let h = 1e-4f32;
        let mut loss_at = |sign: f32| -> f64 {
            let probe: Vec<f32> = theta.iter().zip(&v).map(|(t, v)| t + sign * h * v).collect();
            s.set_parameters(&probe).unwrap();
            s.reset_losses().unwrap();
            s.evaluate().unwrap();
            s.losses().unwrap().iter().map(|(_, l)| *l as f64).sum()
        };
        let numeric = (loss_at(1.0) - loss_at(-1.0)) / (2.0 * h as f64);
        assert!(analytic.abs() > 1e-2, "a gradient to compare: {analytic}");
        assert!((numeric - analytic).abs() <= 0.05 * analytic.abs(), "analytic {analytic} numeric {numeric}");
    }

    #[test]
    fn regression_net_has_no_decoder() {
        let net = pilotnet(2, Objective::Regression).unwrap();
        assert!(net.tensors.reconstruction.is_none() && net.tensors.clean.is_none());
        assert!(net.graph.params.iter().all(|(_, p)| !p.name.starts_with("decoder.")));
    }

    #[test]
    fn initialisation_follows_pytorch_bounds_and_the_seed() {
        let net = pilotnet(1, Objective::Joint { lambda1: 1.0, lambda2: 10.0, lambda3: 0.0 }).unwrap();
        let params = &net.graph.params;
        let a = params.initial_values(3);
        assert_eq!(a, params.initial_values(3));
        assert_ne!(a, params.initial_values(4));
        for (_, p) in params.iter() {
            let bound = p.init.bound();
            let values = &a[p.offset..p.offset + p.len];
            assert!(values.iter().all(|v| v.abs() <= bound), "{} exceeds ±{bound}", p.name);
            // Drawn uniformly: the largest magnitude comes close to the bound on big tensors.
            if p.len > 1000 {
                assert!(values.iter().any(|v| v.abs() > 0.9 * bound), "{} looks too narrow", p.name);
            }
        }
        // ConvTranspose2d fan-in is weight.size(1) * kh * kw (out channels), as in PyTorch.
        assert_eq!(params.by_name("decoder.deconv1.weight").unwrap().init, Init::Uniform { fan_in: 32 * 9 });
    }

    /// d loss / d image through the whole PilotNet (what FGSM/PGD follow) against a central
    /// difference along a random direction v: (L(x + h v) - L(x - h v)) / 2h = <grad, v>,
    /// on the CPU reference. The label is far from the prediction, so L1 is smooth there.
    /// Every PilotNet activation follows a convolution or a linear layer, so the build fuses each
    /// into its producer (forward: the epilogue; backward: its ops read dy through the
    /// derivative): two ops fewer per activation, and the same losses and gradients, bit for
    /// bit, as with separate activation nodes.
    #[test]
    fn fused_epilogues_compute_what_separate_activations_do() {
        use crate::graph::Mode;
        use crate::ops::Backend;
        let objective = Objective::Joint { lambda1: 1.0, lambda2: 10.0, lambda3: 0.0 };
        let activations =
            pilotnet(2, objective).unwrap().graph.nodes.iter().filter(|n| n.layer.activation().is_some()).count();
        let conv_count = |net: &Net| net.graph.nodes.iter().filter(|n| n.name.contains("conv")).count();
        let convs = conv_count(&pilotnet(2, objective).unwrap());
        // Fused (into the epilogue, the backward pass inside the GEMMs' loads), fused with the
        // convolutions' backward passes as passes of their own, or separate.
        let step = |fuse: bool, passes: bool| {
            let mut net = pilotnet(2, objective).unwrap();
            if !fuse {
                net.graph = net.graph.without_fused_epilogues();
            }
            if passes {
                net.graph = net.graph.with_derivative_passes();
            }
            let mut s = Session::new(Backend::cpu(), net, 4, Default::default()).unwrap();
            let x: Vec<f32> = (0..2 * frame::LEN).map(|i| 0.5 + 0.4 * ((i as f32) * 0.37).sin()).collect();
            s.set_labels(&[3.0, -2.0]).unwrap();
            s.set_images(&x, None).unwrap();
            let ops = s.gradient_ops(Mode::Train);
            s.compile("gradient", &ops).unwrap();
            s.run("gradient").unwrap();
            let grads = s.backend.read_f32(s.built.buffers.grads).unwrap();
            (ops.len(), s.losses().unwrap(), grads)
        };
        let (fused, passes, separate) = (step(true, false), step(true, true), step(false, false));
        assert!(activations >= 10, "PilotNet with a decoder has {activations} activations");
        assert_eq!(fused.0 + 2 * activations, separate.0, "no activation op forward or backward");
        // Every convolution has a fused activation (conv1 a weight gradient, if no input one).
        assert_eq!(convs, 9, "PilotNet's and the decoder's convolutions");
        assert_eq!(fused.0 + convs, passes.0, "one derivative pass per convolution");
        for (what, other) in [("separate", &separate), ("with derivative passes", &passes)] {
            assert_eq!(fused.1, other.1, "losses, {what}");
            assert!(fused.2.iter().zip(&other.2).all(|(a, b)| a.to_bits() == b.to_bits()), "gradients differ, {what}");
        }
    }

    #[test]
    fn the_input_gradient_of_the_whole_network_matches_a_directional_difference() {
        use crate::graph::Mode;
        use crate::ops::Backend;
        let mut net = pilotnet(1, Objective::Regression).unwrap();
        net.graph.want_grad(net.tensors.image);
        let t = net.tensors;
        let mut s = Session::new(Backend::cpu(), net, 2, Default::default()).unwrap();
        let x: Vec<f32> = (0..frame::LEN).map(|i| 0.5 + 0.4 * ((i as f32) * 0.37).sin()).collect();
        let v: Vec<f32> = (0..frame::LEN).map(|i| if (i * 7919) % 13 < 6 { 1.0 } else { -1.0 }).collect();
        s.set_labels(&[5.0]).unwrap();
        s.set_images(&x, None).unwrap();
        s.compile("gradient", &s.gradient_ops(Mode::Eval)).unwrap();
        s.run("gradient").unwrap();
        let grad = s.backend.read_f32(s.built.grad(t.image).unwrap().buf).unwrap();
        let analytic: f64 = grad.iter().zip(&v).map(|(g, v)| (g * v) as f64).sum();
        let h = 1e-3f32;
        let mut loss_at = |sign: f32| -> f64 {
            let probe: Vec<f32> = x.iter().zip(&v).map(|(x, v)| x + sign * h * v).collect();
            s.set_images(&probe, None).unwrap();
            s.reset_losses().unwrap();
            s.evaluate().unwrap();
            s.losses().unwrap()[0].1 as f64
        };
        let numeric = (loss_at(1.0) - loss_at(-1.0)) / (2.0 * h as f64);
        assert!(analytic.abs() > 1e-3, "a gradient to compare: {analytic}");
        assert!((numeric - analytic).abs() <= 0.05 * analytic.abs(), "analytic {analytic} numeric {numeric}");
    }
}
