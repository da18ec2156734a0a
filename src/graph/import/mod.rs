//! An ONNX graph as a network of this graph's layer kinds, with its weights: the way in for a
//! model trained elsewhere (PyTorch's `torch.onnx.export`, Keras through tf2onnx). Each ONNX
//! node becomes one of the layers below, or is refused by name, op type and what is read;
//! parameters take the layers' own names (`NAME.weight`, …), their values the initializers'.
//! The network splits at one tensor into the part below it (an encoder) and the part above
//! it (a head), built separately so that a decoder can be attached between them.

use std::collections::{HashMap, HashSet};

use super::{Bias, Graph, ParamSet, TensorId};
use crate::error::{Error, Result};
use crate::onnx::{ModelProto, NodeProto, TensorProto};

mod fold;

use crate::ops::nn::activation::{Kind, Slope};
use crate::ops::nn::batchnorm::EPS;
pub use fold::Units;

/// The operator-set versions read: those whose semantics of the ops below are the ones
/// implemented (opset 7 made broadcasting standard; 21 is the newest checked).
pub const OPSETS: std::ops::RangeInclusive<i64> = 7..=21;

/// The ONNX op types read.
pub const SUPPORTED: &str = "Conv, Gemm, MatMul (+ Add of a bias), Relu, Elu (alpha 1), Sigmoid, Tanh, LeakyRelu, \
BatchNormalization, MaxPool, AveragePool (over the whole map), GlobalAveragePool, Add, Flatten, \
Reshape (to a vector), Identity, Dropout, Constant, and Transpose of an NHWC input to NCHW";

/// What a node computes, in this graph's layer kinds.
#[derive(Clone, Debug, PartialEq)]
enum Form {
    Conv {
        co: usize,
        kernel: [usize; 2],
        stride: usize,
        pad: [usize; 4],
        bias: bool,
    },
    Linear {
        outputs: usize,
        bias: bool,
    },
    Activation(Kind),
    BatchNorm,
    MaxPool {
        k: usize,
        stride: usize,
        pad: usize,
    },
    /// AveragePool with this window, valid only where it covers the whole map.
    AveragePool {
        kernel: [usize; 2],
    },
    GlobalAveragePool,
    Add,
    Flatten,
    Identity,
}

/// One node of the imported network.
#[derive(Clone, Debug)]
struct Step {
    /// The ONNX node's name and op type, for messages.
    onnx: String,
    /// The layer's name (its parameters are `NAME.weight`, …).
    name: String,
    kind: Form,
    inputs: Vec<String>,
    output: String,
}

/// An ONNX model read as a network.
#[derive(Clone, Debug)]
pub struct OnnxNet {
    /// The graph input fed with images, and whether it is NHWC (a Transpose to NCHW follows it).
    pub input: String,
    pub nhwc: bool,
    /// The tensor the network's first layer reads: `input`, or the Transpose's output.
    first: String,
    pub output: String,
    /// The tensor where the network splits into the part below it and the part above it.
    pub cut: String,
    steps: Vec<Step>,
    /// Parameter values by their names in the built graph.
    weights: HashMap<String, Vec<f32>>,
}

/// A convolution's window: its layer's name, size, stride and padding `[top, bottom, left,
/// right]`.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Window {
    pub layer: String,
    pub kernel: [usize; 2],
    pub stride: usize,
    pub pad: [usize; 4],
}

/// The part of an [`OnnxNet`] a build adds.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Side {
    /// From the input to the cut.
    Below,
    /// From the cut to the output.
    Above,
}

fn refuse(node: &NodeProto, why: impl std::fmt::Display) -> Error {
    let name = if node.name.is_empty() { "(unnamed)" } else { node.name.as_str() };
    Error::invalid(format!("node {name} ({}): {why}", node.op_type))
}

fn ints(node: &NodeProto, name: &str) -> Option<Vec<i64>> {
    node.attribute(name).map(|a| a.ints.clone())
}

fn int(node: &NodeProto, name: &str, default: i64) -> i64 {
    node.attribute(name).map_or(default, |a| a.i)
}

fn float(node: &NodeProto, name: &str, default: f32) -> f32 {
    node.attribute(name).map_or(default, |a| a.f)
}

/// A list of non-negative integers as sizes.
fn sizes(node: &NodeProto, what: &str, values: &[i64]) -> Result<Vec<usize>> {
    values.iter().map(|&v| usize::try_from(v).map_err(|_| refuse(node, format!("{what} {values:?}")))).collect()
}

/// A 2-D window's size, stride and padding `[top, bottom, left, right]` (ONNX lists the pads
/// as begins then ends), refusing dilation, auto padding and unequal strides.
fn window(node: &NodeProto, kernel: &[usize]) -> Result<([usize; 2], usize, [usize; 4])> {
    let [kh, kw] = kernel[..] else { return Err(refuse(node, format!("a {}-D window (2-D is read)", kernel.len()))) };
    if let Some(pad) = node.attribute("auto_pad").map(|a| String::from_utf8_lossy(&a.s).to_string())
        && !matches!(pad.as_str(), "" | "NOTSET" | "VALID")
    {
        return Err(refuse(node, format!("auto_pad {pad} (give explicit pads)")));
    }
    if ints(node, "dilations").is_some_and(|d| d.iter().any(|&d| d != 1)) {
        return Err(refuse(node, "dilation (1 is read)"));
    }
    let strides = sizes(node, "strides", &ints(node, "strides").unwrap_or(vec![1, 1]))?;
    let stride = match strides[..] {
        [a, b] if a == b && a > 0 => a,
        _ => return Err(refuse(node, format!("strides {strides:?} (equal strides are read)"))),
    };
    let pads = sizes(node, "pads", &ints(node, "pads").unwrap_or(vec![0; 4]))?;
    let [top, left, bottom, right] = pads[..] else { return Err(refuse(node, format!("pads {pads:?}"))) };
    Ok(([kh, kw], stride, [top, bottom, left, right]))
}

/// The graph's initializers and Constant nodes' values.
struct Constants(HashMap<String, TensorProto>);

impl Constants {
    fn get(&self, name: &str) -> Option<&TensorProto> {
        self.0.get(name)
    }

    fn floats(&self, node: &NodeProto, name: &str) -> Result<(Vec<usize>, Vec<f32>)> {
        let t = self
            .get(name)
            .ok_or_else(|| refuse(node, format!("{name} is not a constant (weights are read from initializers)")))?;
        let values = t.to_f32().map_err(|e| refuse(node, format!("{name}: {e}")))?;
        let shape = t.shape().map_err(|e| refuse(node, format!("{name}: {e}")))?;
        Ok((shape, values))
    }
}

/// A name for layer `index`: a PyTorch parameter's prefix (`conv1` of `conv1.weight`), the node's
/// name with `/` as `.`, or the op type and index; unique among `taken`.
fn layer_name(node: &NodeProto, index: usize, taken: &mut HashSet<String>) -> String {
    let from_weight = node.input.get(1).and_then(|w| w.strip_suffix(".weight")).map(String::from);
    let from_node = Some(node.name.trim_matches('/').replace('/', ".")).filter(|n| !n.is_empty());
    let mut name = from_weight.or(from_node).unwrap_or_else(|| format!("{}{index}", node.op_type.to_lowercase()));
    if taken.contains(&name) {
        name = format!("{name}_{index}");
    }
    taken.insert(name.clone());
    name
}

impl OnnxNet {
    /// Read `bytes` (a `.onnx` file's) as a network, refusing what it cannot compute: the first
    /// node of an op type or form it does not read, named with what is read; a model of another
    /// opset or with several inputs or outputs. `cut`: the tensor where it splits (the default
    /// is the input of its first Flatten or Reshape).
    pub fn parse(bytes: &[u8], cut: Option<&str>) -> Result<OnnxNet> {
        let model = ModelProto::from_bytes(bytes).map_err(|e| Error::invalid(format!("not an ONNX model: {e}")))?;
        let opset = model.default_opset().ok_or_else(|| Error::invalid("the model imports no ONNX operator set"))?;
        if !OPSETS.contains(&opset) {
            return Err(Error::invalid(format!(
                "operator set {opset}; opsets {} to {} are read (re-export with one of them)",
                OPSETS.start(),
                OPSETS.end()
            )));
        }
        let graph = model.graph.ok_or_else(|| Error::invalid("the model has no graph"))?;
        let mut constants = Constants(graph.initializer.iter().map(|t| (t.name.clone(), t.clone())).collect());
        let inputs: Vec<_> = graph.input.iter().filter(|i| constants.get(&i.name).is_none()).collect();
        let [input] = inputs[..] else {
            let names: Vec<&str> = inputs.iter().map(|i| i.name.as_str()).collect();
            return Err(Error::invalid(format!("inputs {names:?}: a model with one input (the image) is read")));
        };
        let [output] = &graph.output[..] else {
            let names: Vec<&str> = graph.output.iter().map(|o| o.name.as_str()).collect();
            return Err(Error::invalid(format!("outputs {names:?}: a model with one output (the angle) is read")));
        };
        let mut uses: HashMap<&str, usize> = HashMap::new();
        for node in &graph.node {
            node.input.iter().filter(|i| !i.is_empty()).for_each(|i| *uses.entry(i.as_str()).or_default() += 1);
        }
        let mut net = OnnxNet {
            input: input.name.clone(),
            nhwc: false,
            first: input.name.clone(),
            output: output.name.clone(),
            cut: String::new(),
            steps: Vec::new(),
            weights: HashMap::new(),
        };
        let mut taken = HashSet::new();
        for (index, node) in graph.node.iter().enumerate() {
            if !node.domain.is_empty() && node.domain != "ai.onnx" {
                return Err(refuse(node, format!("domain {} (ONNX's own ops are read: {SUPPORTED})", node.domain)));
            }
            net.read_node(node, index, &mut constants, &uses, &mut taken)?;
        }
        net.cut = match cut {
            Some(name) => {
                if !net.steps.iter().any(|s| s.output == name) {
                    return Err(Error::setting(
                        "--encoder-output",
                        format!("--encoder-output {name}: no node of the model computes a tensor of that name"),
                    ));
                }
                name.to_string()
            }
            None => {
                net.steps.iter().find(|s| s.kind == Form::Flatten).map(|s| s.inputs[0].clone()).ok_or_else(|| {
                    Error::invalid(
                        "the model has no Flatten or Reshape to a vector; name the encoder's output (--encoder-output)",
                    )
                })?
            }
        };
        net.check_split()?;
        Ok(net)
    }

    /// Add `node` as a step (or fold it into the one before it: a MatMul's bias).
    fn read_node(
        &mut self,
        node: &NodeProto,
        index: usize,
        constants: &mut Constants,
        uses: &HashMap<&str, usize>,
        taken: &mut HashSet<String>,
    ) -> Result<()> {
        let [output] = &node.output[..] else {
            if node.op_type == "Dropout" || node.op_type == "MaxPool" {
                if node.output.iter().skip(1).any(|o| uses.contains_key(o.as_str())) {
                    return Err(refuse(node, "its second output is used (only the first is read)"));
                }
                return self.read_node(
                    &NodeProto { output: node.output[..1].to_vec(), ..node.clone() },
                    index,
                    constants,
                    uses,
                    taken,
                );
            }
            return Err(refuse(node, format!("{} outputs (one is read)", node.output.len())));
        };
        let x = node.input.first().cloned().unwrap_or_default();
        let mut step = |kind: Form, inputs: Vec<String>, this: &mut OnnxNet| {
            let name = layer_name(node, index, taken);
            this.steps.push(Step {
                onnx: format!("{} ({})", node.name, node.op_type),
                name,
                kind,
                inputs,
                output: output.clone(),
            });
            this.steps.last().map(|s| s.name.clone()).unwrap_or_default()
        };
        match node.op_type.as_str() {
            "Constant" => {
                let value = node
                    .attribute("value")
                    .and_then(|a| a.t.clone())
                    .ok_or_else(|| refuse(node, "a Constant without a tensor `value`"))?;
                constants.0.insert(output.clone(), TensorProto { name: output.clone(), ..value });
            }
            "Conv" => {
                if int(node, "group", 1) != 1 {
                    return Err(refuse(node, "grouped convolution (group 1 is read)"));
                }
                let (shape, w) = constants.floats(node, &node.input[1])?;
                let [co, _, kh, kw] = shape[..] else { return Err(refuse(node, format!("weight {shape:?}"))) };
                let (kernel, stride, pad) = window(node, &[kh, kw])?;
                let bias =
                    node.input.get(2).filter(|b| !b.is_empty()).map(|b| constants.floats(node, b)).transpose()?;
                let name = step(Form::Conv { co, kernel, stride, pad, bias: bias.is_some() }, vec![x], self);
                self.weights.insert(format!("{name}.weight"), w);
                if let Some((_, b)) = bias {
                    self.weights.insert(format!("{name}.bias"), b);
                }
            }
            "Gemm" | "MatMul" => {
                let gemm = node.op_type == "Gemm";
                if gemm && int(node, "transA", 0) != 0 {
                    return Err(refuse(node, "transA 1 (the input as rows is read)"));
                }
                let (shape, b) = constants.floats(node, &node.input[1])?;
                let [rows, cols] = shape[..] else {
                    return Err(refuse(node, format!("weight {shape:?} (a matrix is read)")));
                };
                let transposed = gemm && int(node, "transB", 0) != 0;
                let (outputs, inputs) = if transposed { (rows, cols) } else { (cols, rows) };
                let alpha = if gemm { float(node, "alpha", 1.0) } else { 1.0 };
                // This graph's linear weight is [out, in], as PyTorch's.
                let weight: Vec<f32> = (0..outputs * inputs)
                    .map(|i| {
                        let (o, k) = (i / inputs, i % inputs);
                        alpha * if transposed { b[o * inputs + k] } else { b[k * outputs + o] }
                    })
                    .collect();
                let c = node
                    .input
                    .get(2)
                    .filter(|c| !c.is_empty() && gemm)
                    .map(|c| constants.floats(node, c))
                    .transpose()?;
                let beta = float(node, "beta", 1.0);
                let bias = c
                    .map(|(shape, c)| match shape.iter().product::<usize>() {
                        n if n == outputs => Ok(c.iter().map(|v| beta * v).collect::<Vec<f32>>()),
                        _ => Err(refuse(node, format!("bias {shape:?} for {outputs} outputs"))),
                    })
                    .transpose()?;
                let name = step(Form::Linear { outputs, bias: bias.is_some() }, vec![x], self);
                self.weights.insert(format!("{name}.weight"), weight);
                if let Some(b) = bias {
                    self.weights.insert(format!("{name}.bias"), b);
                }
            }
            "Add" => {
                let constant = node.input.iter().position(|i| constants.get(i).is_some());
                match constant {
                    None => {
                        step(Form::Add, node.input.clone(), self);
                    }
                    Some(k) => self.fold_bias(node, &node.input[1 - k], &node.input[k], constants, uses)?,
                }
            }
            "Relu" => {
                step(Form::Activation(Kind::Relu), vec![x], self);
            }
            "Sigmoid" => {
                step(Form::Activation(Kind::Sigmoid), vec![x], self);
            }
            "Tanh" => {
                step(Form::Activation(Kind::Tanh), vec![x], self);
            }
            "LeakyRelu" => {
                let alpha = float(node, "alpha", 0.01);
                let slope = Slope::new(alpha)
                    .ok_or_else(|| refuse(node, format!("alpha {alpha} (a positive slope is read)")))?;
                step(Form::Activation(Kind::LeakyRelu(slope)), vec![x], self);
            }
            "Elu" => {
                let alpha = float(node, "alpha", 1.0);
                if alpha != 1.0 {
                    return Err(refuse(node, format!("alpha {alpha} (1 is read)")));
                }
                step(Form::Activation(Kind::Elu), vec![x], self);
            }
            "BatchNormalization" => {
                if int(node, "training_mode", 0) != 0 {
                    return Err(refuse(node, "training_mode 1 (an inference graph is read)"));
                }
                let eps = float(node, "epsilon", 1e-5);
                let [scale, bias, mean, var] =
                    [1, 2, 3, 4].map(|i| node.input.get(i).map(|n| constants.floats(node, n)));
                let (Some(scale), Some(bias), Some(mean), Some(var)) = (scale, bias, mean, var) else {
                    return Err(refuse(node, "fewer than five inputs"));
                };
                // Running variance held for this graph's epsilon: the same normalisation.
                let var: Vec<f32> = var?.1.iter().map(|v| v + eps - EPS).collect();
                if var.iter().any(|v| *v < 0.0) {
                    return Err(refuse(node, format!("epsilon {eps} with a variance below {EPS} - epsilon")));
                }
                let name = step(Form::BatchNorm, vec![x], self);
                for (what, values) in
                    [("weight", scale?.1), ("bias", bias?.1), ("running_mean", mean?.1), ("running_var", var)]
                {
                    self.weights.insert(format!("{name}.{what}"), values);
                }
                self.weights.insert(format!("{name}.num_batches_tracked"), vec![0.0]);
            }
            "MaxPool" | "AveragePool" => {
                if int(node, "ceil_mode", 0) != 0 {
                    return Err(refuse(node, "ceil_mode 1 (0 is read)"));
                }
                let kernel = sizes(node, "kernel_shape", &ints(node, "kernel_shape").unwrap_or_default())?;
                let (kernel, stride, pad) = window(node, &kernel)?;
                let kind = if node.op_type == "AveragePool" {
                    if pad != [0; 4] {
                        return Err(refuse(node, "padding (an average over the whole map is read)"));
                    }
                    Form::AveragePool { kernel }
                } else {
                    match (kernel, pad) {
                        ([kh, kw], [p, q, r, s]) if kh == kw && p == q && q == r && r == s => {
                            Form::MaxPool { k: kh, stride, pad: p }
                        }
                        _ => {
                            return Err(refuse(
                                node,
                                format!("window {kernel:?}, pads {pad:?} (square windows, equal pads are read)"),
                            ));
                        }
                    }
                };
                step(kind, vec![x], self);
            }
            "GlobalAveragePool" => {
                step(Form::GlobalAveragePool, vec![x], self);
            }
            "Flatten" => {
                if int(node, "axis", 1) != 1 {
                    return Err(refuse(node, "axis other than 1 (each sample to a vector is read)"));
                }
                step(Form::Flatten, vec![x], self);
            }
            "Reshape" => {
                let shape = constants
                    .get(&node.input[1])
                    .ok_or_else(|| refuse(node, "a shape computed at run time (a constant shape is read)"))?;
                let shape = shape.to_i64().map_err(|e| refuse(node, e))?;
                if !matches!(shape[..], [first, rest] if (first == 0 || first == -1 || first > 0) && (rest == -1 || rest > 0))
                {
                    return Err(refuse(node, format!("shape {shape:?} (each sample to a vector, [N, -1], is read)")));
                }
                step(Form::Flatten, vec![x], self);
            }
            "Identity" | "Dropout" => {
                step(Form::Identity, vec![x], self);
            }
            "Transpose" if x == self.first && self.steps.is_empty() => {
                if ints(node, "perm").as_deref() != Some(&[0, 3, 1, 2]) {
                    return Err(refuse(node, "a transpose of the input other than NHWC to NCHW (perm 0,3,1,2)"));
                }
                self.nhwc = true;
                self.first = output.clone();
            }
            other => return Err(refuse(node, format!("op type {other} is not read; the ops read are {SUPPORTED}"))),
        }
        Ok(())
    }

    /// A bias `bias` added to `x`: into the bias-less linear layer that computes `x` and feeds
    /// nothing else (PyTorch's MatMul + Add).
    fn fold_bias(
        &mut self,
        node: &NodeProto,
        x: &str,
        bias: &str,
        constants: &Constants,
        uses: &HashMap<&str, usize>,
    ) -> Result<()> {
        let (_, values) = constants.floats(node, bias)?;
        let step = self.steps.iter_mut().rev().find(|s| s.output == x);
        match step {
            Some(Step { kind: Form::Linear { outputs, bias: has @ false }, name, output, .. })
                if uses.get(x) == Some(&1) && values.len() == *outputs =>
            {
                *has = true;
                self.weights.insert(format!("{name}.bias"), values);
                *output = node.output[0].clone();
                Ok(())
            }
            _ => Err(refuse(node, "an Add of a constant is read only as the bias of the MatMul before it")),
        }
    }

    /// Every step above the cut reads only the cut or what is computed above it.
    fn check_split(&self) -> Result<()> {
        let below = self.side(Side::Below);
        let mut known: HashSet<&str> = HashSet::from([self.cut.as_str()]);
        for step in self.steps.iter().filter(|s| !below.contains(&s.output)) {
            if let Some(input) = step.inputs.iter().find(|i| !known.contains(i.as_str())) {
                return Err(Error::setting(
                    "--encoder-output",
                    format!(
                        "node {}, above the encoder's output {}, reads {input} from below it; choose another --encoder-output",
                        step.onnx, self.cut
                    ),
                ));
            }
            known.insert(&step.output);
        }
        if !known.contains(self.output.as_str()) {
            return Err(Error::invalid(format!(
                "the output {} is not computed from the encoder's output {}",
                self.output, self.cut
            )));
        }
        Ok(())
    }

    /// The outputs of the steps on `side` of the cut.
    fn side(&self, side: Side) -> HashSet<String> {
        let mut needed = HashSet::from([self.cut.clone()]);
        for step in self.steps.iter().rev() {
            if needed.contains(&step.output) {
                needed.extend(step.inputs.iter().cloned());
            }
        }
        let below: HashSet<String> =
            self.steps.iter().filter(|s| needed.contains(&s.output)).map(|s| s.output.clone()).collect();
        match side {
            Side::Below => below,
            Side::Above => self.steps.iter().filter(|s| !below.contains(&s.output)).map(|s| s.output.clone()).collect(),
        }
    }

    /// The step that reads the input first and the one that computes the output (where the
    /// input's and the output's units are folded in, see [`OnnxNet::fold`]).
    fn ends(&self) -> Result<(&Step, &Step)> {
        let first = self
            .steps
            .iter()
            .find(|s| s.inputs.contains(&self.first))
            .ok_or_else(|| Error::invalid("no node reads the input"))?;
        let last = self
            .steps
            .iter()
            .rev()
            .find(|s| s.output == self.output)
            .ok_or_else(|| Error::invalid("no node computes the output"))?;
        Ok((first, last))
    }

    /// The parameter values of a built graph's `params`, by name.
    pub fn values(&self, params: &ParamSet) -> Result<Vec<f32>> {
        let mut values = vec![0.0; params.total()];
        for (_, p) in params.iter() {
            let Some(v) = self.weights.get(&p.name) else { continue };
            if v.len() != p.len {
                return Err(Error::invalid(format!("{}: {} values for {:?}", p.name, v.len(), p.shape)));
            }
            values[p.offset..p.offset + p.len].copy_from_slice(v);
        }
        Ok(values)
    }

    /// The convolutions below the cut, shallowest first. Refused where a pool shrinks the map
    /// between them (VisualBackProp follows convolutions' windows only).
    pub fn convolutions(&self) -> Result<Vec<Window>> {
        let below = self.side(Side::Below);
        let mut convs = Vec::new();
        for step in self.steps.iter().filter(|s| below.contains(&s.output)) {
            match step.kind {
                Form::Conv { kernel, stride, pad, .. } => {
                    convs.push(Window { layer: step.name.clone(), kernel, stride, pad })
                }
                Form::MaxPool { .. } | Form::AveragePool { .. } | Form::GlobalAveragePool => {
                    return Err(Error::invalid(format!(
                        "node {} pools below the encoder's output; VisualBackProp follows convolutions only",
                        step.onnx
                    )));
                }
                _ => {}
            }
        }
        Ok(convs)
    }

    /// Whether `name` is one of the imported network's parameters.
    pub fn has_param(&self, name: &str) -> bool {
        self.weights.contains_key(name)
    }

    /// Add the steps on `side` of the cut to `g`, reading `from` (the image for the part below
    /// the cut, the cut for the part above it); returns the cut or the output.
    pub fn build(&self, g: &mut Graph, side: Side, from: TensorId) -> Result<TensorId> {
        let on_side = self.side(side);
        let start = if side == Side::Below { &self.first } else { &self.cut };
        let mut tensors: HashMap<&str, TensorId> = HashMap::from([(start.as_str(), from)]);
        for step in self.steps.iter().filter(|s| on_side.contains(&s.output)) {
            let input = |i: usize| {
                tensors.get(step.inputs[i].as_str()).copied().ok_or_else(|| {
                    Error::invalid(format!("node {}: input {} is not computed", step.onnx, step.inputs[i]))
                })
            };
            let x = input(0)?;
            let at = |e: Error| Error::invalid(format!("node {}: {e}", step.onnx));
            let bias = |b: bool| if b { Bias::Yes } else { Bias::No };
            let y = match step.kind {
                Form::Conv { co, kernel, stride, pad, bias: b } => {
                    g.conv2d(&step.name, x, co, kernel, stride, pad, bias(b)).map_err(at)?
                }
                Form::Linear { outputs, bias: b } => {
                    if g.shape(x).len() != 1 {
                        return Err(at(Error::invalid(format!(
                            "a linear layer of a {:?} input (flatten it first)",
                            g.shape(x)
                        ))));
                    }
                    g.linear(&step.name, x, outputs, bias(b))
                }
                Form::Activation(kind) => g.activation(kind, x),
                Form::BatchNorm => g.batch_norm2d(&step.name, x).map_err(at)?,
                Form::MaxPool { k, stride, pad } => g.max_pool2d(&step.name, x, k, stride, pad).map_err(at)?,
                Form::AveragePool { kernel } => match *g.shape(x) {
                    [_, h, w] if kernel == [h, w] => g.global_avg_pool(&step.name, x).map_err(at)?,
                    ref shape => {
                        return Err(at(Error::invalid(format!(
                            "a {kernel:?} average of a {shape:?} map (one over the whole map is read)"
                        ))));
                    }
                },
                Form::GlobalAveragePool => g.global_avg_pool(&step.name, x).map_err(at)?,
                Form::Add => g.add(&step.name, x, input(1)?).map_err(at)?,
                Form::Flatten if g.shape(x).len() == 1 => x,
                Form::Flatten => {
                    let len = g.sample_len(x);
                    g.reshape(x, &[len]).map_err(at)?
                }
                Form::Identity => x,
            };
            tensors.insert(&step.output, y);
        }
        let end = if side == Side::Below { &self.cut } else { &self.output };
        tensors.get(end.as_str()).copied().ok_or_else(|| Error::invalid(format!("{end} is not computed")))
    }
}
