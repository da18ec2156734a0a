//! The layer graph and its autograd.
//!
//! A [`Graph`] is a list of nodes in topological order (construction order): each node names
//! its layer, its input tensors and its output tensor. What a layer computes lives in one place,
//! its [`Layer`] implementation in `layers/` (forward ops, backward ops for any number of inputs,
//! parameters with their initialisers, extra buffers, multiply-adds), next to the `Graph`
//! method that adds it. [`Graph::build`] allocates every buffer on a backend once (shapes are
//! static) and [`Built`] emits the op lists: the forward pass, then the backward pass as one
//! reverse walk. Gradients accumulate: the first contribution to a gradient buffer overwrites it
//! and later ones add to it, which makes fan-out (the encoder output feeding both head and
//! decoder) and shared parameters (the feedback loop runs the encoder twice) right without a
//! zeroing pass.

mod layer;
pub mod layers;
mod params;

use std::collections::HashSet;
use std::sync::Arc;

pub use layer::{Backward, Context, Extra, Forward, Layer, Macs, Mode};
pub use layers::{Bias, Route};

pub use params::{Init, Param, ParamId, ParamSet};

use crate::error::Result;
use crate::ops::elementwise::Elementwise;
use crate::ops::{Backend, BufId, DType, Op, View};

#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct TensorId(pub usize);

#[derive(Clone, Debug)]
pub struct Node {
    pub name: String,
    pub layer: Arc<dyn Layer>,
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
    /// While set, a layer's parameters are those of the same name already in the graph.
    sharing: bool,
    /// Whether [`Graph::build`] fuses activations into the layers that produce their inputs.
    fuse_epilogues: bool,
    /// Whether convolutions with a fused activation take its backward pass as a pass of their
    /// own (see [`Backend::prefers_derivative_passes`]); `build` turns it on where the backend
    /// prefers it.
    derivative_passes: bool,
    precision: Precision,
}

/// How activations are stored: gradients, parameters, Adam's moments and all arithmetic are
/// f32 either way.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, clap::ValueEnum, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Precision {
    #[default]
    F32,
    /// Activations (every layer output and image input with more than one element per sample;
    /// per-sample scalars such as predictions, labels and losses stay f32) in half precision.
    F16,
}

impl Precision {
    /// Refuse a precision `backend` cannot store.
    pub fn check(self, backend: &Backend) -> Result<()> {
        if self == Precision::F16 && !backend.has_f16() {
            return Err(crate::Error::invalid(format!(
                "--precision f16 needs half-precision storage in shaders (SHADER_F16), which {} lacks; use --precision f32",
                backend.name()
            )));
        }
        Ok(())
    }

    pub fn name(self) -> &'static str {
        match self {
            Precision::F32 => "f32",
            Precision::F16 => "f16",
        }
    }
}

impl Graph {
    pub fn new(batch: usize) -> Graph {
        Graph {
            batch,
            tensors: Vec::new(),
            storages: 0,
            nodes: Vec::new(),
            params: ParamSet::default(),
            sharing: false,
            fuse_epilogues: true,
            derivative_passes: false,
            precision: Precision::F32,
        }
    }

    /// Build with activations stored at `precision`.
    pub fn with_precision(mut self, precision: Precision) -> Graph {
        self.precision = precision;
        self
    }

    pub fn precision(&self) -> Precision {
        self.precision
    }

    /// The element type of each storage: halves under [`Precision::F16`] unless a tensor in it
    /// is a per-sample scalar or a loss's output.
    fn storage_dtypes(&self) -> Vec<DType> {
        let mut dtypes = vec![DType::F32; self.storages];
        if self.precision == Precision::F32 {
            return dtypes;
        }
        let mut scalar = vec![false; self.storages];
        for node in &self.nodes {
            if node.layer.loss().is_some() {
                scalar[self.tensors[node.output.0].storage] = true;
            }
        }
        for t in &self.tensors {
            scalar[t.storage] |= t.shape.iter().product::<usize>() <= 1;
        }
        for (dtype, scalar) in dtypes.iter_mut().zip(scalar) {
            if !scalar {
                *dtype = DType::F16;
            }
        }
        dtypes
    }

    /// Build with a fused activation's backward pass, in convolutions, as a pass over the
    /// layer's output gradient before the GEMMs that read it (the same values).
    pub fn with_derivative_passes(mut self) -> Graph {
        self.derivative_passes = true;
        self
    }

    /// Whether the built graph's convolutions take their fused activations' backward passes on
    /// their own.
    pub fn derivative_passes(&self) -> bool {
        self.derivative_passes
    }

    /// Build with every activation a node of its own (the same values; for comparing dispatch
    /// counts and checking the fused epilogues).
    pub fn without_fused_epilogues(mut self) -> Graph {
        self.fuse_epilogues = false;
        self
    }

    /// Fuse each activation into the layer producing its input where that layer can take it as
    /// its epilogue and nothing else reads the pre-activation value: the producer then writes
    /// the activation's output (the two tensors share memory) and the activation node does
    /// nothing.
    fn fuse_activations(&mut self) {
        let mut uses = vec![0usize; self.tensors.len()];
        let mut producer = vec![None; self.tensors.len()];
        for (index, node) in self.nodes.iter().enumerate() {
            node.inputs.iter().for_each(|t| uses[t.0] += 1);
            producer[node.output.0] = Some(index);
        }
        for a in 0..self.nodes.len() {
            let Some(kind) = self.nodes[a].layer.activation() else {
                continue;
            };
            let x = self.nodes[a].inputs[0];
            let shared = self.tensors.iter().filter(|t| t.storage == self.tensors[x.0].storage).count();
            if uses[x.0] != 1 || shared != 1 || self.tensors[x.0].wants_grad {
                continue;
            }
            let Some(fused) = producer[x.0].and_then(|p| self.nodes[p].layer.with_activation(kind)) else {
                continue;
            };
            self.nodes[producer[x.0].expect("checked above")].layer = fused;
            self.nodes[a].layer = layers::fused_away();
            self.tensors[x.0].storage = self.tensors[self.nodes[a].output.0].storage;
        }
        // Number the storages still in use 0, 1, ... in order of first use.
        let mut renumbered = vec![None; self.storages];
        let mut next = 0;
        for t in &mut self.tensors {
            t.storage = *renumbered[t.storage].get_or_insert_with(|| {
                next += 1;
                next - 1
            });
        }
        self.storages = next;
    }

    /// Build with `layers` where every layer named like one already in the graph uses that
    /// layer's parameters (the same weights applied twice: AutoJoin's feedback loop). The
    /// autograd adds the gradients of both uses.
    pub fn sharing_parameters<T>(&mut self, layers: impl FnOnce(&mut Graph) -> T) -> T {
        let before = std::mem::replace(&mut self.sharing, true);
        let out = layers(self);
        self.sharing = before;
        out
    }

    /// The parameter `name` of `shape`: the existing one while sharing, else a new one.
    pub(crate) fn param(&mut self, name: &str, shape: &[usize], init: Init) -> ParamId {
        if self.sharing
            && let Some(id) = self.params.id_by_name(name)
        {
            assert_eq!(self.params.get(id).shape, shape, "a shared parameter {name} keeps its shape");
            return id;
        }
        self.params.add(name, shape, init)
    }

    /// A non-trained state tensor of a layer (shared like a parameter under `sharing_parameters`).
    pub(crate) fn state(&mut self, name: &str, shape: &[usize], init: Init) -> ParamId {
        if self.sharing
            && let Some(id) = self.params.id_by_name(name)
        {
            return id;
        }
        self.params.add_state(name, shape, init)
    }

    pub fn shape(&self, t: TensorId) -> &[usize] {
        &self.tensors[t.0].shape
    }

    /// Elements of one sample of `t`.
    pub fn sample_len(&self, t: TensorId) -> usize {
        self.shape(t).iter().product()
    }

    /// Whether a layer normalises with batch statistics in training mode (a sample's loss then
    /// depends on the rest of its batch).
    pub fn has_batch_statistics(&self) -> bool {
        self.nodes.iter().any(|n| n.layer.batch_statistics())
    }

    /// Add a node computing `layer` from `inputs`; its output has per-sample `shape`. Layer
    /// files call this from their own `Graph` methods.
    pub fn push(
        &mut self,
        name: &str,
        layer: impl Layer + 'static,
        inputs: Vec<TensorId>,
        shape: Vec<usize>,
    ) -> TensorId {
        let storage = if layer.aliases_input() {
            self.tensors[inputs[0].0].storage
        } else {
            self.storages += 1;
            self.storages - 1
        };
        self.tensors.push(TensorInfo { shape, storage, wants_grad: false });
        let output = TensorId(self.tensors.len() - 1);
        self.nodes.push(Node { name: name.to_string(), layer: Arc::new(layer), inputs, output });
        output
    }

    /// Ask for d loss / d `input` (an input tensor).
    pub fn want_grad(&mut self, input: TensorId) {
        self.tensors[input.0].wants_grad = true;
    }

    /// Tensors through which a gradient flows: outputs of layers with parameters, of anything
    /// downstream of those, and inputs that asked for one. A loss's output never takes one.
    fn gradient_flags(&self) -> Vec<bool> {
        let mut flows = self.tensors.iter().map(|t| t.wants_grad).collect::<Vec<_>>();
        for node in &self.nodes {
            let has_params = !node.layer.params().is_empty();
            let upstream = node.inputs.iter().any(|t| flows[t.0]);
            if node.layer.loss().is_none() && (has_params || upstream) {
                flows[node.output.0] = true;
            }
        }
        flows
    }

    /// Allocate every buffer of the graph on `backend` and initialise the parameters from `seed`
    /// (each parameter by its own initialiser).
    pub fn build(self, backend: &mut Backend, seed: u64) -> Result<Built> {
        let total = self.params.total().max(1);
        let params = SharedParams {
            params: backend.alloc(total, DType::F32, "parameters")?,
            grads: backend.alloc(total, DType::F32, "parameter gradients")?,
            m: backend.alloc(total, DType::F32, "adam m")?,
            v: backend.alloc(total, DType::F32, "adam v")?,
            scalars: backend.alloc(3, DType::F32, "adam step scalars")?,
            loss_scale: None,
        };
        backend.write_f32(params.params, 0, &self.params.initial_values(seed))?;
        self.allocate(backend, params)
    }

    /// Allocate the graph's own buffers on `backend` over the parameters (and their gradient
    /// and Adam buffers) of `other`, a graph with the same parameters: the same network at
    /// another batch size, trained as one (AugMax's inner steps at B beside its 3B step).
    pub fn build_sharing(self, backend: &mut Backend, other: &Built) -> Result<Built> {
        let same = self.params.len() == other.graph.params.len()
            && self
                .params
                .iter()
                .zip(other.graph.params.iter())
                .all(|((_, a), (_, b))| a.name == b.name && a.shape == b.shape && a.offset == b.offset);
        if !same {
            return Err(crate::Error::invalid("a graph can share only the parameters of a graph with the same ones"));
        }
        let b = other.buffers;
        let shared = SharedParams {
            params: b.params,
            grads: b.grads,
            m: b.m,
            v: b.v,
            scalars: b.scalars,
            loss_scale: b.loss_scale,
        };
        self.allocate(backend, shared)
    }

    /// Activations, gradients, extras and loss slots, over the given parameter buffers.
    fn allocate(mut self, backend: &mut Backend, mut shared: SharedParams) -> Result<Built> {
        self.derivative_passes |= backend.prefers_derivative_passes();
        if self.fuse_epilogues {
            self.fuse_activations();
        }
        self.precision.check(backend)?;
        if let Some(limit) = backend.max_binding_bytes() {
            self.check_fits(limit)?;
        }
        if self.precision == Precision::F16 && shared.loss_scale.is_none() {
            use crate::ops::loss_scale::State;
            let state = backend.alloc(State::WORDS, DType::U32, "loss scale")?;
            backend.write_u32(state, 0, &State::initial().words())?;
            shared.loss_scale = Some(state);
        }
        let flows = self.gradient_flags();
        let batch = self.batch;
        let dtypes = self.storage_dtypes();
        let mut values = vec![None; self.storages];
        let mut grads = vec![None; self.storages];
        for (i, t) in self.tensors.iter().enumerate() {
            let len = batch * t.shape.iter().product::<usize>();
            if values[t.storage].is_none() {
                values[t.storage] = Some(backend.alloc(len, dtypes[t.storage], "activation")?);
            }
            if flows[i] && grads[t.storage].is_none() {
                grads[t.storage] = Some(backend.alloc(len, dtypes[t.storage], "gradient")?);
            }
        }
        let mut extras = Vec::with_capacity(self.nodes.len());
        for node in &self.nodes {
            let mut bufs = Vec::new();
            for extra in node.layer.extras() {
                bufs.push(backend.alloc(extra.len, extra.dtype, extra.label)?);
            }
            extras.push(bufs);
        }
        // Each loss node's first slot; the slots' names.
        let mut losses = Vec::new();
        let mut loss_names = Vec::new();
        for node in &self.nodes {
            if let Some(loss) = node.layer.loss() {
                losses.push((node.output, loss_names.len()));
                if loss.terms.is_empty() {
                    loss_names.push(node.name.clone());
                } else {
                    loss_names.extend(loss.terms.iter().map(|t| t.to_string()));
                }
            }
        }
        let SharedParams { params, grads: param_grads, m, v, scalars, loss_scale } = shared;
        let buffers = ParamBuffers {
            params,
            grads: param_grads,
            m,
            v,
            scalars,
            loss_scale,
            losses: backend.alloc(loss_names.len().max(1), DType::F32, "loss values")?,
            scratch_losses: backend.alloc(loss_names.len().max(1), DType::F32, "scratch loss values")?,
        };
        let values = values.into_iter().map(|v| v.expect("every storage has a tensor")).collect();
        Ok(Built { graph: self, values, grads, flows, extras, buffers, losses, loss_names })
    }
}

impl Graph {
    /// Refuse, before anything is allocated, a network whose largest tensor at this batch
    /// exceeds `limit` bytes per binding: the error names the tensor (the node writing it), its
    /// size, the limit, and the largest batch that fits.
    fn check_fits(&self, limit: u64) -> Result<()> {
        let dtypes = self.storage_dtypes();
        let per_sample = |t: &TensorInfo| {
            let bytes = if dtypes[t.storage] == DType::F16 { 2 } else { 4 };
            bytes * t.shape.iter().product::<usize>() as u64
        };
        let Some((largest, node)) = self
            .tensors
            .iter()
            .enumerate()
            .max_by_key(|(_, t)| per_sample(t))
            .map(|(i, t)| (t, self.nodes.iter().find(|n| n.output.0 == i)))
        else {
            return Ok(());
        };
        let bytes = per_sample(largest) * self.batch as u64;
        if bytes <= limit {
            return Ok(());
        }
        let name = node.map_or("a tensor", |n| n.name.as_str());
        let fits = limit / per_sample(largest).max(1);
        let mib = |b: u64| b as f64 / (1u64 << 20) as f64;
        Err(crate::Error::invalid(format!(
            "{name}'s output {:?} needs {:.1} MiB at batch {}; the adapter allows {:.1} MiB per storage binding; \
             the largest batch that fits is {fits}",
            largest.shape,
            mib(bytes),
            self.batch,
            mib(limit)
        )))
    }
}

/// A part of a network: the nodes its `to` tensors need, looking no further up than its `from`
/// tensors, which it takes as given (a head trained on the features of a frozen encoder).
#[derive(Clone, Debug, Default)]
pub struct Part {
    pub from: Vec<TensorId>,
    pub to: Vec<TensorId>,
}

/// Where a [`Built::forward_part`] puts its losses: written to their slots, added to them, or
/// to the scratch slots (a pass whose losses do not count).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum LossSlots {
    Write,
    Add,
    Scratch,
}

/// The buffers two builds of one network share (see [`Graph::build_sharing`]).
struct SharedParams {
    params: BufId,
    grads: BufId,
    m: BufId,
    v: BufId,
    scalars: BufId,
    loss_scale: Option<BufId>,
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
    /// The dynamic loss scale's state where gradients are halves ([`Precision::F16`]; see
    /// [`crate::ops::loss_scale`]).
    pub loss_scale: Option<BufId>,
    /// One slot per loss node, in graph order.
    pub losses: BufId,
    /// The same slots for passes whose losses must not count (see [`Built::forward_scratch`]).
    pub scratch_losses: BufId,
}

/// A graph with its buffers allocated on one backend.
pub struct Built {
    pub graph: Graph,
    values: Vec<BufId>,
    grads: Vec<Option<BufId>>,
    flows: Vec<bool>,
    /// Per node, the extra buffers its layer asked for.
    extras: Vec<Vec<BufId>>,
    pub buffers: ParamBuffers,
    /// Each loss node's output and its first slot.
    losses: Vec<(TensorId, usize)>,
    /// The name of each slot of the loss buffer.
    loss_names: Vec<String>,
}

impl Built {
    pub fn value(&self, t: TensorId) -> View {
        View::whole(self.values[self.graph.tensors[t.0].storage])
    }

    pub fn grad(&self, t: TensorId) -> Option<View> {
        self.grads[self.graph.tensors[t.0].storage].map(View::whole)
    }

    /// Elements of `t` for the whole batch.
    pub fn len(&self, t: TensorId) -> usize {
        self.graph.batch * self.graph.sample_len(t)
    }

    /// The loss nodes in graph order, which is the order of their slots in the loss buffer.
    pub fn loss_nodes(&self) -> impl Iterator<Item = &Node> {
        self.graph.nodes.iter().filter(|n| n.layer.loss().is_some())
    }

    /// The name of each slot of the loss buffer, in order.
    pub fn loss_names(&self) -> &[String] {
        &self.loss_names
    }

    /// The first slot of loss `t` in the loss-values buffer.
    fn loss_index(&self, t: TensorId) -> Option<usize> {
        self.losses.iter().find(|(l, _)| *l == t).map(|&(_, slot)| slot)
    }

    fn context<'a>(&'a self, index: usize) -> Context<'a> {
        Context { built: self, node: &self.graph.nodes[index], extras: &self.extras[index] }
    }

    /// The forward pass in `mode`. Loss nodes write their value (added to the slot when
    /// `accumulate_losses`) and, with `grads`, seed their prediction's gradient for
    /// [`Built::backward`].
    pub fn forward(&self, mode: Mode, grads: bool, accumulate_losses: bool) -> Vec<Op> {
        self.forward_into(None, mode, grads, accumulate_losses, self.buffers.losses)
    }

    /// A forward pass without gradients whose loss values go to the scratch slots: it does not
    /// count in the losses a step reports (MaxUp scoring its copies). Per-sample losses are
    /// written as usual.
    pub fn forward_scratch(&self, mode: Mode) -> Vec<Op> {
        self.forward_into(None, mode, false, false, self.buffers.scratch_losses)
    }

    /// The forward pass of `part` only, its losses written as `slots` says.
    pub fn forward_part(&self, part: &Part, mode: Mode, grads: bool, slots: LossSlots) -> Vec<Op> {
        let nodes = self.part_nodes(part);
        let (accumulate, buf) = match slots {
            LossSlots::Write => (false, self.buffers.losses),
            LossSlots::Add => (true, self.buffers.losses),
            LossSlots::Scratch => (false, self.buffers.scratch_losses),
        };
        self.forward_into(Some(&nodes), mode, grads, accumulate, buf)
    }

    fn forward_into(
        &self,
        nodes: Option<&[bool]>,
        mode: Mode,
        grads: bool,
        accumulate_losses: bool,
        slots: BufId,
    ) -> Vec<Op> {
        let mut ops = Vec::new();
        let mut seeded = HashSet::new();
        for (index, node) in self.graph.nodes.iter().enumerate() {
            if nodes.is_some_and(|n| !n[index]) {
                continue;
            }
            let mut cx =
                Forward { at: self.context(index), mode, grads, accumulate_losses, slots, seeded: &mut seeded };
            ops.extend(node.layer.forward(&mut cx));
        }
        ops
    }

    /// Which nodes `part` runs: those its `to` tensors need, looking no further up than its
    /// `from` tensors.
    fn part_nodes(&self, part: &Part) -> Vec<bool> {
        let mut needed = vec![false; self.graph.tensors.len()];
        for t in &part.to {
            needed[t.0] = true;
        }
        let mut nodes = vec![false; self.graph.nodes.len()];
        for (index, node) in self.graph.nodes.iter().enumerate().rev() {
            if needed[node.output.0] && !part.from.contains(&node.output) {
                nodes[index] = true;
                for t in &node.inputs {
                    needed[t.0] = true;
                }
            }
        }
        nodes
    }

    /// The backward pass: one reverse walk from the losses. With `params`, gradients of
    /// parameters go to the flat gradient buffer (a parameter no gradient reaches gets zero);
    /// without, only tensors' gradients are computed (an attack's input gradient).
    pub fn backward(&self, mode: Mode, params: bool) -> Vec<Op> {
        self.backward_into(None, &[], mode, params)
    }

    /// The backward pass of `part` (after its [`Built::forward_part`] with gradients): from
    /// its losses down to its `from` tensors, of which only inputs that asked for a gradient
    /// get one. Parameters outside the part get zero, so an update leaves them as they are
    /// (a frozen encoder).
    pub fn backward_part(&self, part: &Part, mode: Mode, params: bool) -> Vec<Op> {
        let nodes = self.part_nodes(part);
        self.backward_into(Some(&nodes), &part.from, mode, params)
    }

    fn backward_into(&self, nodes: Option<&[bool]>, stop: &[TensorId], mode: Mode, params: bool) -> Vec<Op> {
        let runs = |index: usize| nodes.is_none_or(|n| n[index]);
        let mut ops = Vec::new();
        // Gradient buffers written so far: the first write overwrites, later ones add. Loss nodes
        // seeded their prediction's gradient in the forward pass.
        let mut written: HashSet<BufId> = HashSet::new();
        for (index, node) in self.graph.nodes.iter().enumerate() {
            if runs(index) && node.layer.loss().is_some() {
                written.extend(self.grad(node.inputs[0]).map(|g| g.buf));
            }
        }
        let mut params_written: HashSet<ParamId> = HashSet::new();
        for (index, node) in self.graph.nodes.iter().enumerate().rev() {
            if !runs(index) {
                continue;
            }
            let Some(dy) = self.grad(node.output) else {
                continue;
            };
            if !written.contains(&dy.buf) {
                continue; // nothing flows back through this node
            }
            let dxs: Vec<Option<(View, bool)>> = node
                .inputs
                .iter()
                .map(|&t| {
                    let stopped = stop.contains(&t) && !self.graph.tensors[t.0].wants_grad;
                    if stopped { None } else { self.grad(t).map(|g| (g, !written.insert(g.buf))) }
                })
                .collect();
            let mut cx = Backward { at: self.context(index), mode, params_written: &mut params_written, params };
            ops.extend(node.layer.backward(&mut cx, dy, &dxs));
        }
        for (id, p) in self.graph.params.iter() {
            if params && !params_written.contains(&id) {
                ops.push(Elementwise::fill(View::at(self.buffers.grads, p.offset), p.len, 0.0));
            }
        }
        ops
    }

    /// Whether a gradient flows through `t`.
    pub fn has_grad(&self, t: TensorId) -> bool {
        self.flows[t.0]
    }

    /// Multiply-adds of one training step (see [`Graph::step_macs`]).
    pub fn step_macs(&self) -> usize {
        self.graph.macs_with(&self.flows)
    }
}

impl Graph {
    /// Multiply-adds of one training step: every node's forward pass and parameter gradients,
    /// and its input gradient where its input takes one (known before any allocation, so a
    /// benchmark can size its work).
    pub fn step_macs(&self) -> usize {
        self.macs_with(&self.gradient_flags())
    }

    fn macs_with(&self, flows: &[bool]) -> usize {
        self.nodes
            .iter()
            .map(|node| {
                let m = node.layer.macs(self.batch);
                let input_grad = node.inputs.first().is_some_and(|&t| flows[t.0]);
                m.forward + m.param_grads + if input_grad { m.input_grad } else { 0 }
            })
            .sum()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::ops::activation::Kind;
    use crate::ops::elementwise::Elementwise;
    use crate::ops::loss::LossKind;

    /// A small graph with every layer kind, layers with and without bias, a fan-out (z feeds
    /// two branches), a residual add, and two losses: the autograd's parameter and input
    /// gradients against central finite differences.
    #[test]
    fn autograd_matches_finite_differences() {
        let mut g = Graph::new(2);
        let x = g.input("x", &[2, 6, 7]);
        let label = g.input("label", &[1]);
        let target = g.input("target", &[18]);
        g.want_grad(x);
        let h = g.conv2d("conv", x, 3, [3, 3], 2, [1, 0, 0, 1], Bias::Yes).unwrap();
        let h = g.activation(Kind::Elu, h);
        let n = g.sample_len(h);
        let h = g.reshape(h, &[n]).unwrap();
        let z = g.linear("fc", h, 4, Bias::Yes);
        let z = g.activation(Kind::Elu, z);
        let skip = g.linear("skip", z, 4, Bias::No);
        let z = g.add("residual", z, skip).unwrap();
        let angle = g.linear("head", z, 1, Bias::Yes);
        let d = g.linear("dec", z, 2 * 2 * 3, Bias::No);
        let d = g.activation(Kind::Relu, d);
        let d = g.reshape(d, &[2, 2, 3]).unwrap();
        let d = g.conv_transpose2d("deconv", d, 1, [3, 3], 2, [1, 1], [0, 1], Bias::Yes).unwrap();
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

        assert!(built.graph.params.by_name("skip.bias").is_none() && built.graph.params.by_name("dec.bias").is_none());
        let mut ops = built.forward(Mode::Train, true, false);
        ops.extend(built.backward(Mode::Train, true));
        backend.execute(&ops).unwrap();
        let param_grads = backend.read_f32(built.buffers.grads).unwrap();
        let input_grad = backend.read_f32(built.grad(x).unwrap().buf).unwrap();
        let forward = built.forward(Mode::Eval, false, false);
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

    /// A part runs only the nodes its targets need: the forward pass of a head from given
    /// features computes what the whole pass computes there; its backward pass gives the head's
    /// parameters the whole pass's gradients, stops at the features (no gradient into the
    /// layers below, whose parameters get zero) and leaves the other loss's slot alone.
    #[test]
    fn a_part_runs_and_differentiates_only_what_its_targets_need() {
        let mut g = Graph::new(3);
        let x = g.input("x", &[5]);
        let label = g.input("label", &[1]);
        let h = g.linear("below", x, 4, Bias::Yes);
        let f = g.activation(Kind::Elu, h);
        let angle = g.linear("head", f, 1, Bias::Yes);
        let loss = g.loss("task", LossKind::Mse, 1.0, angle, label).unwrap();
        let other = g.linear("other", x, 1, Bias::No);
        g.loss("other", LossKind::Mse, 1.0, other, label).unwrap();
        let mut backend = Backend::cpu();
        let built = g.build(&mut backend, 3).unwrap();
        let xs: Vec<f32> = (0..15).map(|i| (i as f32 * 0.9).sin()).collect();
        backend.write_f32(built.value(x).buf, 0, &xs).unwrap();
        backend.write_f32(built.value(label).buf, 0, &[2.0, -1.0, 0.5]).unwrap();
        let mut whole = built.forward(Mode::Train, true, false);
        whole.extend(built.backward(Mode::Train, true));
        backend.execute(&whole).unwrap();
        let (grads, losses) =
            (backend.read_f32(built.buffers.grads).unwrap(), backend.read_f32(built.buffers.losses).unwrap());
        let features = backend.read_f32(built.value(f).buf).unwrap();

        backend.write_f32(built.buffers.losses, 0, &[-7.0, -7.0]).unwrap();
        backend.write_f32(built.buffers.grads, 0, &vec![f32::NAN; built.graph.params.total()]).unwrap();
        backend.write_f32(built.value(f).buf, 0, &[0.0; 12]).unwrap();
        let below = Part { from: Vec::new(), to: vec![f] };
        backend.execute(&built.forward_part(&below, Mode::Eval, false, LossSlots::Write)).unwrap();
        assert_eq!(backend.read_f32(built.value(f).buf).unwrap(), features);
        let head = Part { from: vec![f], to: vec![loss] };
        let mut ops = built.forward_part(&head, Mode::Train, true, LossSlots::Write);
        ops.extend(built.backward_part(&head, Mode::Train, true));
        backend.execute(&ops).unwrap();
        assert!(built.grad(h).is_some(), "the layer below takes a gradient in the whole pass");
        let part_losses = backend.read_f32(built.buffers.losses).unwrap();
        assert_eq!(part_losses, [losses[0], -7.0], "the part writes its own loss only");
        let part_grads = backend.read_f32(built.buffers.grads).unwrap();
        for (_, p) in built.graph.params.iter() {
            let got = &part_grads[p.offset..p.offset + p.len];
            if p.name.starts_with("head.") {
                assert_eq!(got, &grads[p.offset..p.offset + p.len], "{}", p.name);
            } else {
                assert!(got.iter().all(|&v| v == 0.0), "{} outside the part gets zero: {got:?}", p.name);
            }
        }
    }

    /// A tensor over the adapter's binding limit is refused before anything is allocated, by
    /// name, size, limit and the largest batch that fits.
    #[test]
    fn a_tensor_over_the_binding_limit_is_refused_with_the_batch_that_fits() {
        let mut g = Graph::new(30);
        let x = g.input("x", &[10]);
        g.linear("wide", x, 1000, Bias::No);
        let err = g.check_fits(100_000).unwrap_err().to_string();
        assert!(err.contains("wide") && err.contains("[1000]") && err.contains("batch 30"), "{err}");
        assert!(err.contains("largest batch that fits is 25"), "{err}");
        assert!(g.check_fits(120_000).is_ok());
        // Halves take half the bytes, so twice the batch fits.
        let g = g.with_precision(Precision::F16);
        assert!(g.check_fits(60_000).is_ok());
        let err = g.check_fits(50_000).unwrap_err().to_string();
        assert!(err.contains("largest batch that fits is 25"), "{err}");
    }

    /// A layer that keeps an extra buffer: ReLU that saves its output for the backward pass.
    #[derive(Debug)]
    struct SavedRelu;

    impl Layer for SavedRelu {
        fn forward(&self, cx: &mut Forward<'_>) -> Vec<Op> {
            let n = cx.output_len();
            vec![
                crate::ops::activation::Activation::forward(Kind::Relu, cx.input(0), cx.output(), n),
                Elementwise::scale(cx.output(), cx.extra(0), n, 1.0),
            ]
        }
        fn backward(&self, cx: &mut Backward<'_>, dy: View, dxs: &[Option<(View, bool)>]) -> Vec<Op> {
            let n = cx.output_len();
            let saved = cx.extra(0);
            dxs[0]
                .map(|(dx, acc)| crate::ops::activation::Activation::backward(Kind::Relu, saved, dy, dx, n, acc))
                .into_iter()
                .collect()
        }
        fn params(&self) -> Vec<ParamId> {
            Vec::new()
        }
        fn macs(&self, _: usize) -> Macs {
            Macs::default()
        }
        fn extras(&self) -> Vec<Extra> {
            vec![Extra { label: "saved relu output", len: 3 * 5, dtype: DType::F32 }]
        }
    }

    /// Extra buffers reach the layer in both passes; a per-sample loss writes each sample's
    /// share into its output tensor (their mean is the scalar loss); a bias-free layer has no
    /// bias parameter.
    #[test]
    fn extra_buffers_and_per_sample_losses() {
        let mut g = Graph::new(3);
        let x = g.input("x", &[4]);
        let target = g.input("target", &[5]);
        let h = g.linear("fc", x, 5, Bias::No);
        let h = g.push("saved_relu", SavedRelu, vec![h], vec![5]);
        let loss = g.loss_per_sample("mse", LossKind::Mse, 2.0, h, target).unwrap();
        assert_eq!(g.params.len(), 1, "fc.weight only");
        let mut backend = Backend::cpu();
        let built = g.build(&mut backend, 1).unwrap();
        let xs: Vec<f32> = (0..12).map(|i| (i as f32 * 0.7).sin()).collect();
        backend.write_f32(built.value(x).buf, 0, &xs).unwrap();
        let mut ops = built.forward(Mode::Train, true, false);
        ops.extend(built.backward(Mode::Train, true));
        backend.execute(&ops).unwrap();
        let y = backend.read_f32(built.value(h).buf).unwrap();
        let saved = backend.read_f32(built.extras[built.graph.nodes.len() - 2][0]).unwrap();
        assert_eq!(y, saved, "the forward pass filled the extra buffer");
        let per_sample = backend.read_f32(built.value(loss).buf).unwrap();
        for (s, value) in per_sample.iter().enumerate() {
            let expected = 2.0 * y[s * 5..(s + 1) * 5].iter().map(|v| v * v).sum::<f32>() / 5.0;
            assert!((value - expected).abs() <= 1e-6 * expected.max(1.0), "sample {s}: {value} vs {expected}");
        }
        let total = backend.read_f32(built.buffers.losses).unwrap()[0];
        let mean = per_sample.iter().sum::<f32>() / 3.0;
        assert!((total - mean).abs() <= 1e-6 * mean.max(1.0), "{total} vs mean of samples {mean}");
        assert!(backend.read_f32(built.buffers.grads).unwrap().iter().any(|&g| g != 0.0), "gradients flowed");
    }
}
