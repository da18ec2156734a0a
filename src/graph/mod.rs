//! The layer graph and its autograd.
//!
//! A [`Graph`] is a list of nodes in topological order (construction order): each node names
//! its layer, its input tensors and its output tensor, and knows its own forward and backward
//! ops. [`Graph::build`] allocates every buffer on a backend once (shapes are static) and
//! [`Built`] emits the op lists: the forward pass, then the backward pass as one reverse walk.
//! Gradients accumulate: the first contribution to a gradient buffer overwrites it and later
//! ones add to it, which makes fan-out (the encoder output feeding both head and decoder) and
//! shared parameters (the feedback loop runs the encoder twice) right without a zeroing pass.

mod params;

use std::collections::HashSet;

pub use params::{Param, ParamId, ParamSet};

use crate::error::{Error, Result};
use crate::ops::activation::{Activation, Kind};
use crate::ops::conv::{ConvGeom, ConvOp, Pass};
use crate::ops::linear::Linear;
use crate::ops::loss::{Loss, LossKind};
use crate::ops::reduce::SumAxis;
use crate::ops::{Backend, BufId, DType, Op, View};

#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct TensorId(pub usize);

/// What a node computes.
#[derive(Clone, Debug)]
pub enum Layer {
    /// Data the caller writes before a step (images, labels, targets).
    Input,
    Linear {
        inputs: usize,
        outputs: usize,
        weight: ParamId,
        bias: ParamId,
    },
    Conv {
        geom: ConvGeom,
        weight: ParamId,
        bias: ParamId,
    },
    /// A ConvTranspose2d, stored as the convolution it reverses (see `ops::conv`).
    ConvTranspose {
        geom: ConvGeom,
        weight: ParamId,
        bias: ParamId,
    },
    Activation(Kind),
    /// Same memory, new shape (flatten, unflatten).
    Reshape,
    /// `weight * mean loss(pred, target)`; inputs `[pred, target]`, output one scalar.
    Loss {
        kind: LossKind,
        weight: f32,
    },
}

#[derive(Clone, Debug)]
pub struct Node {
    pub name: String,
    pub layer: Layer,
    pub inputs: Vec<TensorId>,
    pub output: TensorId,
}

#[derive(Clone, Debug)]
struct TensorInfo {
    /// Per-sample shape (the batch is the graph's).
    shape: Vec<usize>,
    /// Tensors that share memory (reshapes) share a storage index.
    storage: usize,
    /// Input that the caller wants the gradient of (FGSM/PGD need d loss / d image).
    wants_grad: bool,
}

/// A network as a list of nodes over tensors, with its parameters.
#[derive(Clone, Debug)]
pub struct Graph {
    pub batch: usize,
    tensors: Vec<TensorInfo>,
    storages: usize,
    pub nodes: Vec<Node>,
    pub params: ParamSet,
}

impl Graph {
    pub fn new(batch: usize) -> Graph {
        Graph { batch, tensors: Vec::new(), storages: 0, nodes: Vec::new(), params: ParamSet::default() }
    }

    pub fn shape(&self, t: TensorId) -> &[usize] {
        &self.tensors[t.0].shape
    }

    /// Elements of one sample of `t`.
    pub fn sample_len(&self, t: TensorId) -> usize {
        self.shape(t).iter().product()
    }

    fn tensor(&mut self, shape: Vec<usize>, storage: Option<usize>) -> TensorId {
        let storage = storage.unwrap_or_else(|| {
            self.storages += 1;
            self.storages - 1
        });
        self.tensors.push(TensorInfo { shape, storage, wants_grad: false });
        TensorId(self.tensors.len() - 1)
    }

    fn push(&mut self, name: &str, layer: Layer, inputs: Vec<TensorId>, shape: Vec<usize>) -> TensorId {
        let storage = matches!(layer, Layer::Reshape).then(|| self.tensors[inputs[0].0].storage);
        let output = self.tensor(shape, storage);
        self.nodes.push(Node { name: name.to_string(), layer, inputs, output });
        output
    }

    pub fn input(&mut self, name: &str, shape: &[usize]) -> TensorId {
        self.push(name, Layer::Input, Vec::new(), shape.to_vec())
    }

    /// Ask for d loss / d `input` (an [`Layer::Input`] tensor).
    pub fn want_grad(&mut self, input: TensorId) {
        self.tensors[input.0].wants_grad = true;
    }

    pub fn linear(&mut self, name: &str, x: TensorId, outputs: usize) -> TensorId {
        let inputs = self.sample_len(x);
        let (weight, bias) = self.weight_and_bias(name, &[outputs, inputs], outputs, inputs);
        self.push(name, Layer::Linear { inputs, outputs, weight, bias }, vec![x], vec![outputs])
    }

    /// `NAME.weight` and `NAME.bias`, initialised from the same fan-in as PyTorch does.
    fn weight_and_bias(
        &mut self,
        name: &str,
        weight_shape: &[usize],
        bias_len: usize,
        fan_in: usize,
    ) -> (ParamId, ParamId) {
        let weight = self.params.add(&format!("{name}.weight"), weight_shape, fan_in);
        let bias = self.params.add(&format!("{name}.bias"), &[bias_len], fan_in);
        (weight, bias)
    }

    /// The `[c, h, w]` shape a convolution named `name` needs its input `x` to have.
    fn image_shape(&self, name: &str, x: TensorId) -> Result<[usize; 3]> {
        match *self.shape(x) {
            [c, h, w] => Ok([c, h, w]),
            _ => Err(Error::invalid(format!("{name}: input must be [c, h, w], got {:?}", self.shape(x)))),
        }
    }

    /// Conv2d with per-side padding `[top, bottom, left, right]`; x is `[ci, h, w]`.
    pub fn conv2d(
        &mut self,
        name: &str,
        x: TensorId,
        co: usize,
        kernel: [usize; 2],
        stride: usize,
        pad: [usize; 4],
    ) -> Result<TensorId> {
        let [ci, h, w] = self.image_shape(name, x)?;
        let geom = ConvGeom::conv(self.batch, ci, h, w, co, kernel, stride, pad)?;
        let (weight, bias) =
            self.weight_and_bias(name, &[co, ci, kernel[0], kernel[1]], co, ci * kernel[0] * kernel[1]);
        Ok(self.push(name, Layer::Conv { geom, weight, bias }, vec![x], vec![co, geom.oh, geom.ow]))
    }

    /// ConvTranspose2d as PyTorch defines it; weight `[ci, co, kh, kw]`.
    pub fn conv_transpose2d(
        &mut self,
        name: &str,
        x: TensorId,
        co: usize,
        kernel: [usize; 2],
        stride: usize,
        padding: [usize; 2],
        output_padding: [usize; 2],
    ) -> Result<TensorId> {
        let [ci, h, w] = self.image_shape(name, x)?;
        let geom = ConvGeom::transposed(self.batch, ci, h, w, co, kernel, stride, padding, output_padding)?;
        // PyTorch's fan-in for ConvTranspose2d is weight.size(1) * kh * kw = co * kh * kw.
        let (weight, bias) =
            self.weight_and_bias(name, &[ci, co, kernel[0], kernel[1]], co, co * kernel[0] * kernel[1]);
        Ok(self.push(name, Layer::ConvTranspose { geom, weight, bias }, vec![x], vec![co, geom.h, geom.w]))
    }

    pub fn activation(&mut self, kind: Kind, x: TensorId) -> TensorId {
        let shape = self.shape(x).to_vec();
        self.push(&format!("{kind:?}").to_lowercase(), Layer::Activation(kind), vec![x], shape)
    }

    pub fn reshape(&mut self, x: TensorId, shape: &[usize]) -> Result<TensorId> {
        if shape.iter().product::<usize>() != self.sample_len(x) {
            return Err(Error::invalid(format!("cannot reshape {:?} to {shape:?}", self.shape(x))));
        }
        Ok(self.push("reshape", Layer::Reshape, vec![x], shape.to_vec()))
    }

    pub fn loss(
        &mut self,
        name: &str,
        kind: LossKind,
        weight: f32,
        pred: TensorId,
        target: TensorId,
    ) -> Result<TensorId> {
        if self.sample_len(pred) != self.sample_len(target) {
            return Err(Error::invalid(format!(
                "{name}: prediction {:?} and target {:?} differ in size",
                self.shape(pred),
                self.shape(target)
            )));
        }
        Ok(self.push(name, Layer::Loss { kind, weight }, vec![pred, target], vec![1]))
    }

    /// Tensors through which a gradient flows: outputs of layers with parameters, of anything
    /// downstream of those, and inputs that asked for one.
    fn gradient_flags(&self) -> Vec<bool> {
        let mut flows = self.tensors.iter().map(|t| t.wants_grad).collect::<Vec<_>>();
        for node in &self.nodes {
            let has_params =
                matches!(node.layer, Layer::Linear { .. } | Layer::Conv { .. } | Layer::ConvTranspose { .. });
            let upstream = node.inputs.iter().any(|t| flows[t.0]);
            if !matches!(node.layer, Layer::Loss { .. } | Layer::Input) && (has_params || upstream) {
                flows[node.output.0] = true;
            }
        }
        flows
    }

    /// Allocate every buffer of the graph on `backend` and initialise the parameters from `seed`
    /// (PyTorch's default initialisation).
    pub fn build(self, backend: &mut Backend, seed: u64) -> Result<Built> {
        let flows = self.gradient_flags();
        let batch = self.batch;
        let mut values = vec![None; self.storages];
        let mut grads = vec![None; self.storages];
        for (i, t) in self.tensors.iter().enumerate() {
            let len = batch * t.shape.iter().product::<usize>();
            if values[t.storage].is_none() {
                values[t.storage] = Some(backend.alloc(len, DType::F32, "activation")?);
            }
            if flows[i] && grads[t.storage].is_none() {
                grads[t.storage] = Some(backend.alloc(len, DType::F32, "gradient")?);
            }
        }
        let losses: Vec<TensorId> =
            self.nodes.iter().filter(|n| matches!(n.layer, Layer::Loss { .. })).map(|n| n.output).collect();
        let total = self.params.total().max(1);
        let buffers = ParamBuffers {
            params: backend.alloc(total, DType::F32, "parameters")?,
            grads: backend.alloc(total, DType::F32, "parameter gradients")?,
            m: backend.alloc(total, DType::F32, "adam m")?,
            v: backend.alloc(total, DType::F32, "adam v")?,
            scalars: backend.alloc(3, DType::F32, "adam step scalars")?,
            losses: backend.alloc(losses.len().max(1), DType::F32, "loss values")?,
        };
        backend.write_f32(buffers.params, 0, &self.params.initial_values(seed))?;
        let values = values.into_iter().map(|v| v.expect("every storage has a tensor")).collect();
        Ok(Built { graph: self, values, grads, flows, buffers, losses })
    }
}

/// The flat buffers every parameter lives in, at its [`Param::offset`].
#[derive(Clone, Copy, Debug)]
pub struct ParamBuffers {
    pub params: BufId,
    pub grads: BufId,
    pub m: BufId,
    pub v: BufId,
    /// Adam's per-step `[lr, bc1, bc2]`.
    pub scalars: BufId,
    /// One slot per loss node, in graph order.
    pub losses: BufId,
}

/// A graph with its buffers allocated on one backend.
pub struct Built {
    pub graph: Graph,
    values: Vec<BufId>,
    grads: Vec<Option<BufId>>,
    flows: Vec<bool>,
    pub buffers: ParamBuffers,
    losses: Vec<TensorId>,
}

impl Built {
    pub fn value(&self, t: TensorId) -> View {
        View::whole(self.values[self.graph.tensors[t.0].storage])
    }

    pub fn grad(&self, t: TensorId) -> Option<View> {
        self.grads[self.graph.tensors[t.0].storage].map(View::whole)
    }

    fn param(&self, id: ParamId) -> View {
        View::at(self.buffers.params, self.graph.params.get(id).offset)
    }

    fn param_grad(&self, id: ParamId) -> View {
        View::at(self.buffers.grads, self.graph.params.get(id).offset)
    }

    /// Elements of `t` for the whole batch.
    pub fn len(&self, t: TensorId) -> usize {
        self.graph.batch * self.graph.sample_len(t)
    }

    /// The slot of loss `t` in the loss-values buffer.
    pub fn loss_slot(&self, t: TensorId) -> Option<View> {
        self.losses.iter().position(|&l| l == t).map(|i| View::at(self.buffers.losses, i))
    }

    /// The forward pass. Loss nodes write their value (added to the slot when
    /// `accumulate_losses`) and, when `with_grads`, seed their prediction's gradient.
    pub fn forward(&self, with_grads: bool, accumulate_losses: bool) -> Vec<Op> {
        let mut ops = Vec::new();
        let mut seeded = HashSet::new();
        let b = self.graph.batch;
        for node in &self.graph.nodes {
            let y = self.value(node.output);
            let x = node.inputs.first().map(|&t| self.value(t));
            match &node.layer {
                Layer::Input | Layer::Reshape => {}
                Layer::Linear { inputs, outputs, weight, bias } => {
                    let layer = Linear {
                        batch: b,
                        inputs: *inputs,
                        outputs: *outputs,
                        weight: self.param(*weight),
                        bias: self.param(*bias),
                    };
                    ops.push(layer.forward(x.unwrap(), y));
                }
                Layer::Conv { geom, weight, bias } => ops.push(ConvOp::op(
                    *geom,
                    Pass::Forward { x: x.unwrap(), weight: self.param(*weight), bias: Some(self.param(*bias)), y },
                    false,
                )),
                Layer::ConvTranspose { geom, weight, bias } => ops.push(ConvOp::op(
                    *geom,
                    Pass::BackwardInput {
                        dy: x.unwrap(),
                        weight: self.param(*weight),
                        bias: Some(self.param(*bias)),
                        dx: y,
                    },
                    false,
                )),
                Layer::Activation(kind) => ops.push(Activation::forward(*kind, x.unwrap(), y, self.len(node.output))),
                Layer::Loss { kind, weight } => {
                    let pred = node.inputs[0];
                    let grad = match (with_grads, self.grad(pred)) {
                        (true, Some(g)) => Some((g, !seeded.insert(g.buf))),
                        _ => None,
                    };
                    ops.push(
                        Loss {
                            kind: *kind,
                            pred: self.value(pred),
                            target: self.value(node.inputs[1]),
                            n: self.len(pred),
                            weight: *weight,
                            grad,
                            value: self.loss_slot(node.output).expect("every loss has a slot"),
                            accumulate_value: accumulate_losses,
                        }
                        .op(),
                    );
                }
            }
        }
        ops
    }

    /// The backward pass: one reverse walk from the losses. Gradients of parameters go to the
    /// flat gradient buffer; a parameter or tensor that receives no gradient is left alone.
    pub fn backward(&self) -> Vec<Op> {
        let mut ops = Vec::new();
        // Gradient buffers written so far: the first write overwrites, later ones add.
        let mut written: HashSet<BufId> = HashSet::new();
        let mut params_written: HashSet<ParamId> = HashSet::new();
        for node in &self.graph.nodes {
            if let Layer::Loss { .. } = node.layer {
                written.extend(self.grad(node.inputs[0]).map(|g| g.buf));
            }
        }
        let b = self.graph.batch;
        for node in self.graph.nodes.iter().rev() {
            let Some(dy) = self.grad(node.output) else {
                continue;
            };
            if !written.contains(&dy.buf) || matches!(node.layer, Layer::Loss { .. }) {
                continue; // nothing flows back through this node
            }
            let input = node.inputs.first().copied();
            // The input gradient, if the input takes one, and whether it accumulates.
            let dx = |written: &mut HashSet<BufId>| -> Option<(View, bool)> {
                let g = self.grad(input?)?;
                Some((g, !written.insert(g.buf)))
            };
            let mut param_acc = |p: ParamId| !params_written.insert(p);
            match &node.layer {
                Layer::Input | Layer::Reshape | Layer::Loss { .. } => {}
                Layer::Linear { inputs, outputs, weight, bias } => {
                    let layer = Linear {
                        batch: b,
                        inputs: *inputs,
                        outputs: *outputs,
                        weight: self.param(*weight),
                        bias: self.param(*bias),
                    };
                    // A weight and its bias are always shared together, so one flag serves both.
                    let acc = param_acc(*weight) | param_acc(*bias);
                    ops.extend(layer.backward_params(
                        self.value(input.unwrap()),
                        dy,
                        self.param_grad(*weight),
                        self.param_grad(*bias),
                        acc,
                    ));
                    if let Some((dx, acc)) = dx(&mut written) {
                        ops.push(layer.backward_input(dy, dx, acc));
                    }
                }
                Layer::Conv { geom, weight, bias } => {
                    let x = self.value(input.unwrap());
                    let (acc_w, acc_b) = (param_acc(*weight), param_acc(*bias));
                    ops.push(ConvOp::op(
                        *geom,
                        Pass::BackwardWeight { x, dy, dweight: self.param_grad(*weight) },
                        acc_w,
                    ));
                    ops.push(bias_grad(dy, self.param_grad(*bias), geom.n, geom.co, geom.oh * geom.ow, acc_b));
                    if let Some((dx, acc)) = dx(&mut written) {
                        ops.push(ConvOp::op(
                            *geom,
                            Pass::BackwardInput { dy, weight: self.param(*weight), bias: None, dx },
                            acc,
                        ));
                    }
                }
                Layer::ConvTranspose { geom, weight, bias } => {
                    // The layer's input is the geometry's y and its output the geometry's x.
                    let x = self.value(input.unwrap());
                    let (acc_w, acc_b) = (param_acc(*weight), param_acc(*bias));
                    ops.push(ConvOp::op(
                        *geom,
                        Pass::BackwardWeight { x: dy, dy: x, dweight: self.param_grad(*weight) },
                        acc_w,
                    ));
                    ops.push(bias_grad(dy, self.param_grad(*bias), geom.n, geom.ci, geom.h * geom.w, acc_b));
                    if let Some((dx, acc)) = dx(&mut written) {
                        ops.push(ConvOp::op(
                            *geom,
                            Pass::Forward { x: dy, weight: self.param(*weight), bias: None, y: dx },
                            acc,
                        ));
                    }
                }
                Layer::Activation(kind) => {
                    if let Some((dx, acc)) = dx(&mut written) {
                        ops.push(Activation::backward(
                            *kind,
                            self.value(node.output),
                            dy,
                            dx,
                            self.len(node.output),
                            acc,
                        ));
                    }
                }
            }
        }
        // A parameter no gradient reaches gets a zero gradient: its Adam moments stay zero and
        // the update leaves it unchanged.
        for (id, p) in self.graph.params.iter() {
            if !params_written.contains(&id) {
                ops.push(crate::ops::elementwise::Elementwise::fill(
                    View::at(self.buffers.grads, p.offset),
                    p.len,
                    0.0,
                ));
            }
        }
        ops
    }

    /// Whether a gradient flows through `t`.
    pub fn has_grad(&self, t: TensorId) -> bool {
        self.flows[t.0]
    }
}

fn bias_grad(dy: View, dbias: View, n: usize, channels: usize, pixels: usize, accumulate: bool) -> Op {
    Op::SumAxis(SumAxis { x: dy, out: dbias, outer: n, mid: channels, inner: pixels, scale: 1.0, accumulate })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A small graph with every layer kind, a fan-out (z feeds two branches) and two losses:
    /// the autograd's parameter and input gradients against central finite differences.
    #[test]
    fn autograd_matches_finite_differences() {
        let mut g = Graph::new(2);
        let x = g.input("x", &[2, 6, 7]);
        let label = g.input("label", &[1]);
        let target = g.input("target", &[18]);
        g.want_grad(x);
        let h = g.conv2d("conv", x, 3, [3, 3], 2, [1, 0, 0, 1]).unwrap();
        let h = g.activation(Kind::Elu, h);
        let n = g.sample_len(h);
        let h = g.reshape(h, &[n]).unwrap();
        let z = g.linear("fc", h, 4);
        let z = g.activation(Kind::Elu, z);
        let angle = g.linear("head", z, 1);
        let d = g.linear("dec", z, 2 * 2 * 3);
        let d = g.activation(Kind::Relu, d);
        let d = g.reshape(d, &[2, 2, 3]).unwrap();
        let d = g.conv_transpose2d("deconv", d, 1, [3, 3], 2, [1, 1], [0, 1]).unwrap();
        let recon = g.activation(Kind::Sigmoid, d);
        assert_eq!(g.shape(recon), &[1, 3, 6]);
        let recon = g.reshape(recon, &[18]).unwrap();
        g.loss("mse", LossKind::Mse, 2.0, recon, target).unwrap();
        g.loss("l1", LossKind::L1, 0.5, angle, label).unwrap();

        let mut backend = Backend::cpu();
        let built = g.build(&mut backend, 7).unwrap();
        let wave = |n: usize, s: f32| (0..n).map(|i| ((i as f32 + 1.0) * s).sin()).collect::<Vec<f32>>();
        let x_len = built.len(x);
        backend.write_f32(built.value(x).buf, 0, &wave(x_len, 0.37)).unwrap();
        backend.write_f32(built.value(label).buf, 0, &[0.3, -0.2]).unwrap();
        let t_len = built.len(target);
        backend
            .write_f32(built.value(target).buf, 0, &wave(t_len, 0.91).iter().map(|v| 0.5 + 0.4 * v).collect::<Vec<_>>())
            .unwrap();

        let mut ops = built.forward(true, false);
        ops.extend(built.backward());
        backend.execute(&ops).unwrap();
        let param_grads = backend.read_f32(built.buffers.grads).unwrap();
        let input_grad = backend.read_f32(built.grad(x).unwrap().buf).unwrap();
        let forward = built.forward(false, false);
        let loss = |b: &Backend| -> f64 {
            b.execute(&forward).unwrap();
            b.read_f32(built.buffers.losses).unwrap().iter().map(|&v| v as f64).sum()
        };
        let mut check = |buf: BufId, analytic: &[f32], what: &str| {
            let numeric = crate::ops::numeric_gradient(&mut backend, buf, 1e-2, &loss).unwrap();
            for (i, (&a, n)) in analytic.iter().zip(numeric).enumerate() {
                let a = a as f64;
                assert!((n - a).abs() <= 2e-3 + 2e-2 * a.abs(), "{what}[{i}]: analytic {a} numeric {n}");
            }
        };
        check(built.buffers.params, &param_grads, "parameter gradient");
        check(built.value(x).buf, &input_grad, "input gradient");
    }
}
