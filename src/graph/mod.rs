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

mod built;
mod export;
mod import;
mod layer;
pub mod layers;
mod params;
#[cfg(test)]
mod tests;

use std::sync::Arc;

pub use layer::{Backward, Context, Extra, Forward, Layer, Macs, Mode};
pub use layers::{Bias, Route};

pub use built::{Built, LossSlots, ParamBuffers, Part};
use built::{Parameters, SharedParams};
pub use export::ExportNode;
pub use import::{OPSETS, OnnxNet, SUPPORTED, Side, Units};
pub use params::{Init, Param, ParamId, ParamSet};

use crate::error::Result;
use crate::ops::{Backend, DType};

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
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Precision {
    #[default]
    F32,
    /// Activations (every layer output and image input with more than one element per sample;
    /// per-sample scalars such as predictions, labels and losses stay f32) in half precision.
    F16,
}

crate::named::impl_named!(Precision {
    F32 = "f32": "every tensor in f32",
    F16 = "f16": "activations in half precision (predictions, labels and losses stay f32)",
});

impl Precision {
    /// Refuse a precision `backend` cannot store.
    pub fn check(self, backend: &Backend) -> Result<()> {
        if self == Precision::F16 && !backend.has_f16() {
            return Err(crate::Error::setting(
                "--precision",
                format!(
                    "--precision f16 needs half-precision storage in shaders (SHADER_F16), which {} lacks; use --precision f32",
                    backend.name()
                ),
            ));
        }
        Ok(())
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
            let Some(kind) = self.nodes[a].layer.activation().filter(|k| k.fusable()) else {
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
        self.allocate(backend, Parameters::Fresh { seed })
    }

    /// The parameters, their gradients and Adam's moments, initialised from `seed`.
    fn allocate_params(&self, backend: &mut Backend, seed: u64) -> Result<SharedParams> {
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
        Ok(params)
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
        self.allocate(backend, Parameters::Shared(shared))
    }

    /// Activations, gradients, extras and loss slots, over the given parameter buffers or new
    /// ones, once the network is known to fit the backend.
    fn allocate(mut self, backend: &mut Backend, parameters: Parameters) -> Result<Built> {
        self.derivative_passes |= backend.prefers_derivative_passes();
        if self.fuse_epilogues {
            self.fuse_activations();
        }
        self.precision.check(backend)?;
        if let Some(limit) = backend.max_binding_bytes() {
            self.check_fits(limit)?;
        }
        if let Some((budget, from)) = backend.memory_budget() {
            self.check_memory(budget, &from, matches!(parameters, Parameters::Fresh { .. }))?;
        }
        let mut shared = match parameters {
            Parameters::Shared(shared) => shared,
            Parameters::Fresh { seed } => self.allocate_params(backend, seed)?,
        };
        if self.precision == Precision::F16 && shared.loss_scale.is_none() {
            use crate::ops::nn::loss_scale::State;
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
    /// Bytes the network's buffers take per sample of the batch (activations and their
    /// gradients, as `allocate` lays them out) and beyond that (its extras; with `params`, the
    /// parameters, their gradients and Adam's two moments).
    fn footprint(&self, params: bool) -> (u64, u64) {
        let flows = self.gradient_flags();
        let dtypes = self.storage_dtypes();
        let (mut valued, mut graded) = (vec![false; self.storages], vec![false; self.storages]);
        let mut per_sample = 0u64;
        for (i, t) in self.tensors.iter().enumerate() {
            let bytes = if dtypes[t.storage] == DType::F16 { 2 } else { 4 } * t.shape.iter().product::<usize>() as u64;
            if !std::mem::replace(&mut valued[t.storage], true) {
                per_sample += bytes;
            }
            if flows[i] && !std::mem::replace(&mut graded[t.storage], true) {
                per_sample += bytes;
            }
        }
        let extras: u64 = self.nodes.iter().flat_map(|n| n.layer.extras()).map(|e| 4 * e.len as u64).sum();
        (per_sample, extras + if params { 16 * self.params.total() as u64 } else { 0 })
    }

    /// Refuse, before its buffers are allocated, a network that needs more than `budget` bytes
    /// (`from` says whose figure that is): the error says how much it needs and the largest
    /// batch that fits.
    fn check_memory(&self, budget: u64, from: &str, params: bool) -> Result<()> {
        let (per_sample, fixed) = self.footprint(params);
        let need = fixed + per_sample * self.batch as u64;
        if need <= budget {
            return Ok(());
        }
        let mib = |b: u64| b as f64 / (1u64 << 20) as f64;
        let fits = budget.saturating_sub(fixed) / per_sample.max(1);
        let advice = if fits == 0 {
            "no batch fits: the parameters and Adam's moments alone take more".to_string()
        } else {
            format!("the largest batch that fits is {fits} (--batch-size)")
        };
        let message = format!(
            "the network needs {:.0} MiB at batch {} ({:.1} MiB a sample, {:.0} MiB besides); {from} allows {:.0} MiB; \
             {advice}",
            mib(need),
            self.batch,
            mib(per_sample),
            mib(fixed),
            mib(budget)
        );
        Err(crate::Error::out_of_memory(message, Some(fits as usize)))
    }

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
        let message = format!(
            "{name}'s output {:?} needs {:.1} MiB at batch {}; the adapter allows {:.1} MiB per storage binding; \
             the largest batch that fits is {fits}",
            largest.shape,
            mib(bytes),
            self.batch,
            mib(limit)
        );
        Err(crate::Error::out_of_memory(message, Some(fits as usize)))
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
