//! Normalisation layers over `[c, h, w]`, each one or more parts that normalise a block of the
//! batch's samples and of the channels with parameters of their own:
//! - BatchNorm2d (PyTorch's `nn.BatchNorm2d`: eps 1e-5, momentum 0.1): training mode normalises
//!   with the batch's statistics and updates the running ones; evaluation mode uses the running
//!   statistics. `NAME.weight` and `NAME.bias` are trained; `NAME.running_mean`,
//!   `NAME.running_var` and `NAME.num_batches_tracked` are state, saved with the parameters.
//! - AugMax's DualBN and DuBIN: two BatchNorms, `NAME.bn.0` (main: clean images) for the first
//!   samples of the batch and `NAME.bn.1` (auxiliary: augmented ones) for the rest; DuBIN puts
//!   the first half of the channels through an affine InstanceNorm2d instead (`NAME.IN`:
//!   statistics over each sample's map, in both modes) and the rest through a DualBN
//!   (`NAME.BN.bn.0`, `NAME.BN.bn.1`), as IBN-Net's IBN-a layer does.

use std::ops::Range;

use crate::error::Result;
use crate::graph::{Backward, Context, DType, Extra, Forward, Graph, Init, Layer, Macs, Mode, ParamId, TensorId};
use crate::ops::nn::batchnorm::{BatchNorm as Bn, BatchNormOp, BnPass, Statistics};
use crate::ops::{Dest, Op, View};

/// One normalisation over a block of samples and channels.
#[derive(Debug)]
struct Part {
    /// The samples it normalises in training and in evaluation mode.
    samples: [Range<usize>; 2],
    channels: Range<usize>,
    gamma: ParamId,
    beta: ParamId,
    /// Running mean, variance and count (BatchNorm), or none (instance statistics).
    running: Option<[ParamId; 3]>,
}

#[derive(Debug)]
struct Norm {
    c: usize,
    hw: usize,
    parts: Vec<Part>,
}

impl Norm {
    /// Part `k`'s op parameters in `mode`, and where its block starts in the layer's tensors.
    fn bn(&self, cx: &Context<'_>, mode: Mode, k: usize) -> (Bn, usize) {
        let part = &self.parts[k];
        let samples = part.samples(mode);
        let statistics = match part.running {
            Some([mean, var, count]) => {
                Statistics::Batch { running_mean: cx.param(mean), running_var: cx.param(var), count: cx.param(count) }
            }
            None => Statistics::Instance,
        };
        let bn = Bn {
            n: samples.len(),
            c: part.channels.len(),
            hw: self.hw,
            stride: self.c,
            gamma: cx.param(part.gamma),
            beta: cx.param(part.beta),
            statistics,
            stats: cx.extra(k),
        };
        (bn, (samples.start * self.c + part.channels.start) * self.hw)
    }

    /// The parts with samples in `mode` (a route may send none to one).
    fn live(&self, mode: Mode) -> impl Iterator<Item = usize> + '_ {
        (0..self.parts.len()).filter(move |&k| !self.parts[k].samples(mode).is_empty())
    }
}

impl Part {
    fn samples(&self, mode: Mode) -> Range<usize> {
        self.samples[(mode == Mode::Eval) as usize].clone()
    }
}

fn shifted(v: View, by: usize) -> View {
    View::at(v.buf, v.offset + by)
}

impl Layer for Norm {
    fn forward(&self, cx: &mut Forward<'_>) -> Vec<Op> {
        let mut ops = Vec::new();
        for k in self.live(cx.mode) {
            let (bn, at) = self.bn(cx, cx.mode, k);
            let (x, y) = (shifted(cx.input(0), at), shifted(cx.output(), at));
            let running = cx.mode == Mode::Eval && bn.statistics != Statistics::Instance;
            if !running {
                ops.push(BatchNormOp::op(bn, BnPass::Stats { x }));
            }
            ops.push(BatchNormOp::op(bn, BnPass::Normalize { x, y, running }));
        }
        ops
    }
    fn backward(&self, cx: &mut Backward<'_>, dy: View, dxs: &[Option<Dest>]) -> Vec<Op> {
        let running = cx.mode == Mode::Eval;
        let mut ops = Vec::new();
        for k in self.live(cx.mode) {
            let (bn, at) = self.bn(cx, cx.mode, k);
            let (x, dy) = (shifted(cx.input(0), at), shifted(dy, at));
            let part = &self.parts[k];
            let dgamma = cx.wants_param_grads().then(|| {
                let Dest { view: g, accumulate: acc } = cx.param_grad(part.gamma);
                let Dest { view: b, .. } = cx.param_grad(part.beta);
                (g, b, acc)
            });
            ops.push(BatchNormOp::op(bn, BnPass::ReduceGrads { x, dy, running, dgamma }));
            if let Some(Dest { view: dx, accumulate }) = dxs[0] {
                let dx = shifted(dx, at);
                ops.push(BatchNormOp::op(bn, BnPass::InputGrad { x, dy, dx, running, accumulate }));
            }
        }
        ops
    }
    fn params(&self) -> Vec<ParamId> {
        self.parts.iter().flat_map(|p| [p.gamma, p.beta]).collect()
    }
    fn macs(&self, batch: usize) -> Macs {
        let n = batch * self.c * self.hw;
        Macs { forward: 2 * n, param_grads: 2 * n, input_grad: 2 * n }
    }
    fn batch_statistics(&self) -> bool {
        self.parts.iter().any(|p| p.running.is_some())
    }
    fn extras(&self) -> Vec<Extra> {
        let stats = |p: &Part| match p.running {
            Some(_) => 4 * p.channels.len(),
            None => 4 * p.samples[0].len().max(1) * p.channels.len(),
        };
        self.parts
            .iter()
            .map(|p| Extra { label: "normalisation statistics", len: stats(p), dtype: DType::F32 })
            .collect()
    }
    /// In evaluation mode: ONNX `BatchNormalization` with the running statistics, or
    /// `InstanceNormalization`, for each part every sample goes through; parts over some of the
    /// channels (DuBIN) normalise a `Slice` of them, joined by a `Concat` in channel order.
    fn export(&self, cx: &mut crate::graph::ExportNode<'_, '_>) -> Result<()> {
        use crate::onnx::{AttributeProto, TensorProto};
        let (x, y) = (cx.input(0).to_string(), cx.output().to_string());
        let mut parts: Vec<&Part> = self.live(Mode::Eval).map(|k| &self.parts[k]).collect();
        parts.sort_by_key(|p| p.channels.start);
        let whole = parts.len() == 1 && parts[0].channels == (0..self.c);
        let mut pieces = Vec::new();
        for (k, part) in parts.iter().enumerate() {
            let source = if whole {
                x.clone()
            } else {
                let [starts, ends, axes] = [
                    cx.temporary(&format!("part{k}.starts")),
                    cx.temporary(&format!("part{k}.ends")),
                    cx.temporary(&format!("part{k}.axes")),
                ];
                let starts = cx.constant(TensorProto::int64s(&starts, &[part.channels.start as i64]));
                let ends = cx.constant(TensorProto::int64s(&ends, &[part.channels.end as i64]));
                let axes = cx.constant(TensorProto::int64s(&axes, &[1]));
                let slice = cx.temporary(&format!("part{k}.input"));
                cx.push("Slice", &[&x, &starts, &ends, &axes], &[&slice], Vec::new());
                slice
            };
            let out = if whole { y.clone() } else { cx.temporary(&format!("part{k}")) };
            let (gamma, beta) = (cx.param(part.gamma), cx.param(part.beta));
            let epsilon = vec![AttributeProto::float("epsilon", crate::ops::nn::batchnorm::EPS)];
            match part.running {
                Some([mean, var, _]) => {
                    let (mean, var) = (cx.param(mean), cx.param(var));
                    cx.push("BatchNormalization", &[&source, &gamma, &beta, &mean, &var], &[&out], epsilon);
                }
                None => cx.push("InstanceNormalization", &[&source, &gamma, &beta], &[&out], epsilon),
            }
            pieces.push(out);
        }
        if !whole {
            let pieces: Vec<&str> = pieces.iter().map(String::as_str).collect();
            cx.push("Concat", &pieces, &[&y], vec![AttributeProto::int("axis", 1)]);
        }
        Ok(())
    }
}

/// Which of a DualBN's two BatchNorms the samples of a batch go through in training mode: the
/// first `main` of every `of` equal blocks (views) of the batch through the main one, the rest
/// through the auxiliary one. In evaluation mode every sample goes through the main one (AugMax
/// tests on route M), but under [`Route::AUX`], which sends every sample through the auxiliary
/// one in both modes (AugMax's inner steps).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Route {
    pub main: usize,
    pub of: usize,
}

impl Route {
    /// Every sample through the main BatchNorm (evaluation, clean training).
    pub const MAIN: Route = Route { main: 1, of: 1 };
    /// Every sample through the auxiliary one (AugMax's inner steps).
    pub const AUX: Route = Route { main: 0, of: 1 };

    /// Samples through the main BatchNorm in each mode, of `batch`.
    fn main_samples(self, batch: usize) -> [usize; 2] {
        let eval = if self == Route::AUX { 0 } else { batch };
        [batch * self.main / self.of, eval]
    }
}

impl Graph {
    /// An affine part named `prefix` over `samples` (in training and evaluation mode) x
    /// `channels`, with running statistics unless `instance`.
    fn norm_part(&mut self, prefix: &str, samples: [Range<usize>; 2], channels: Range<usize>, instance: bool) -> Part {
        let c = channels.len();
        let running = (!instance).then(|| {
            [
                self.state(&format!("{prefix}.running_mean"), &[c], Init::Constant(0.0)),
                self.state(&format!("{prefix}.running_var"), &[c], Init::Constant(1.0)),
                self.state(&format!("{prefix}.num_batches_tracked"), &[], Init::Constant(0.0)),
            ]
        });
        Part {
            samples,
            channels,
            gamma: self.param(&format!("{prefix}.weight"), &[c], Init::Constant(1.0)),
            beta: self.param(&format!("{prefix}.bias"), &[c], Init::Constant(0.0)),
            running,
        }
    }

    fn push_norm(&mut self, name: &str, x: TensorId, [c, h, w]: [usize; 3], parts: Vec<Part>) -> TensorId {
        self.push(name, Norm { c, hw: h * w, parts }, vec![x], vec![c, h, w])
    }

    /// BatchNorm2d over the channels of `x` (`[c, h, w]`).
    pub fn batch_norm2d(&mut self, name: &str, x: TensorId) -> Result<TensorId> {
        let shape = self.image_shape(name, x)?;
        let part = self.norm_part(name, [0..self.batch, 0..self.batch], 0..shape[0], false);
        Ok(self.push_norm(name, x, shape, vec![part]))
    }

    /// AugMax's DualBN over the channels of `x` (`[c, h, w]`), or with `instance`, its DuBIN:
    /// the first half of the channels (rounded down) through an InstanceNorm2d. `route` sends
    /// the batch's samples to the main or the auxiliary BatchNorm.
    pub fn dual_norm2d(&mut self, name: &str, x: TensorId, instance: bool, route: Route) -> Result<TensorId> {
        let shape = self.image_shape(name, x)?;
        let (c, n) = (shape[0], self.batch);
        let half = if instance { c / 2 } else { 0 };
        let mut parts = Vec::new();
        let dual = if instance {
            parts.push(self.norm_part(&format!("{name}.IN"), [0..n, 0..n], 0..half, true));
            format!("{name}.BN.bn")
        } else {
            format!("{name}.bn")
        };
        let [train, eval] = route.main_samples(n);
        parts.push(self.norm_part(&format!("{dual}.0"), [0..train, 0..eval], half..c, false));
        parts.push(self.norm_part(&format!("{dual}.1"), [train..n, eval..n], half..c, false));
        Ok(self.push_norm(name, x, shape, parts))
    }
}
