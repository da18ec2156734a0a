//! What every layer kind provides, and what it may see while emitting its ops.

use std::collections::HashSet;
use std::ops::Deref;
use std::sync::Arc;

use super::{Built, Node, ParamId};
use crate::ops::nn::activation::Kind;
use crate::ops::{BufId, DType, Dest, Op, View};

/// How layers behave: training (batch statistics) or evaluation (running statistics). Whether
/// gradients are seeded is a separate choice (an attack wants gradients of a model in evaluation).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Mode {
    Train,
    Eval,
}

/// Multiply-adds of one pass over the batch, by part of the step.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Macs {
    pub forward: usize,
    /// Gradients of the layer's parameters.
    pub param_grads: usize,
    /// The gradient of its input (counted only where the input takes one).
    pub input_grad: usize,
}

/// An extra buffer a layer keeps beside its output: state saved by the forward pass for the
/// backward pass (argmax indices, batch statistics) or non-trained state (running statistics,
/// outside Adam). Allocated once, zero-filled, at [`super::Graph::build`].
#[derive(Clone, Copy, Debug)]
pub struct Extra {
    pub label: &'static str,
    /// Elements for the whole batch.
    pub len: usize,
    pub dtype: DType,
}

/// A loss node: its value goes to a slot of the loss buffer and its forward pass seeds the
/// gradient of its first input (the prediction). A loss of several terms (a task loss and a
/// consistency term) names them: each has its own slot, in that order, reported as
/// `terms[k]`; a loss of one term is reported under its node's name.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct LossNode {
    pub terms: &'static [&'static str],
}

impl LossNode {
    pub const SINGLE: LossNode = LossNode { terms: &[] };

    pub fn slots(self) -> usize {
        self.terms.len().max(1)
    }
}

/// One kind of layer: its forward and backward ops, parameters, extra buffers and cost, in one
/// place. A new kind is one file in `layers/` (this trait and a `Graph` method that adds it)
/// and one `mod` line.
pub trait Layer: std::fmt::Debug + Send + Sync {
    /// Ops that compute the node's output from its inputs.
    fn forward(&self, cx: &mut Forward<'_>) -> Vec<Op>;

    /// Ops that, from the output gradient `dy`, write the gradient of every parameter (through
    /// [`Backward::param_grad`]) and of every input given in `dxs` (one entry per input: where
    /// it goes and whether it adds to what is there, or `None` when that input takes none).
    fn backward(&self, cx: &mut Backward<'_>, dy: View, dxs: &[Option<Dest>]) -> Vec<Op>;

    /// The trained parameters (Adam updates them; the graph zeroes any no gradient reaches).
    fn params(&self) -> Vec<ParamId>;

    /// Multiply-adds at batch `batch`.
    fn macs(&self, batch: usize) -> Macs;

    /// Extra buffers, in the order [`Context::extra`] numbers them.
    fn extras(&self) -> Vec<Extra> {
        Vec::new()
    }

    /// Whether the output is the first input's memory under another shape.
    fn aliases_input(&self) -> bool {
        false
    }

    /// Whether training mode normalises with statistics over the batch (so a sample's output
    /// depends on the others in its batch).
    fn batch_statistics(&self) -> bool {
        false
    }

    /// `Some` for a loss node.
    fn loss(&self) -> Option<LossNode> {
        None
    }

    /// `Some` for an activation node: its kind, which a producer may fuse.
    fn activation(&self) -> Option<Kind> {
        None
    }

    /// This node in ONNX, in evaluation mode, for an exported model: the ONNX nodes that compute
    /// its output from its inputs (see [`super::ExportNode`]). Layers that only train (losses)
    /// have none.
    fn export(&self, cx: &mut super::ExportNode<'_, '_>) -> crate::error::Result<()> {
        Err(crate::error::Error::invalid(format!("{}: this layer kind has no ONNX form", cx.name())))
    }

    /// This layer applying `kind` to its output as it stores it (its GEMM epilogue), if it can:
    /// the graph then drops the activation node, a dispatch and a pass over memory fewer.
    fn with_activation(&self, _kind: Kind) -> Option<Arc<dyn Layer>> {
        None
    }
}

/// What a layer may read while emitting ops: its node's tensors and parameters.
pub struct Context<'a> {
    pub(super) built: &'a Built,
    pub(super) node: &'a Node,
    pub(super) extras: &'a [BufId],
}

impl Context<'_> {
    pub fn batch(&self) -> usize {
        self.built.graph.batch
    }
    /// The value of input `i`.
    pub fn input(&self, i: usize) -> View {
        self.built.value(self.node.inputs[i])
    }
    pub fn output(&self) -> View {
        self.built.value(self.node.output)
    }
    /// Elements of input `i` over the batch.
    pub fn input_len(&self, i: usize) -> usize {
        self.built.len(self.node.inputs[i])
    }
    pub fn output_len(&self) -> usize {
        self.built.len(self.node.output)
    }
    pub fn param(&self, id: ParamId) -> View {
        View::at(self.built.buffers.params, self.built.graph.params.get(id).offset)
    }
    /// Extra buffer `i` of [`Layer::extras`].
    pub fn extra(&self, i: usize) -> View {
        View::whole(self.extras[i])
    }
}

/// The forward pass's view of a node.
pub struct Forward<'a> {
    pub at: Context<'a>,
    pub mode: Mode,
    /// Whether loss nodes seed gradients for a backward pass.
    pub(super) grads: bool,
    pub(super) accumulate_losses: bool,
    /// The buffer of loss slots this pass writes.
    pub(super) slots: BufId,
    pub(super) seeded: &'a mut HashSet<BufId>,
}

impl Forward<'_> {
    /// For a loss: where its value goes (its first slot, when it has several terms) and whether
    /// it adds to the slot.
    pub fn loss_slot(&self) -> Dest {
        let index = self.at.built.loss_index(self.at.node.output).expect("every loss node has a slot");
        Dest { view: View::at(self.slots, index), accumulate: self.accumulate_losses }
    }

    /// The loss-scale state a loss multiplies its gradient seed by (half-precision gradients).
    pub fn grad_scale(&self) -> Option<View> {
        self.at.built.buffers.loss_scale.map(View::whole)
    }

    /// For a loss before a backward pass: the gradient of its prediction (input 0) to seed, and
    /// whether it adds to a seed another loss wrote first. `None` without a backward pass or when
    /// the prediction takes no gradient.
    pub fn seed_grad(&mut self) -> Option<Dest> {
        if !self.grads {
            return None;
        }
        let g = self.at.built.grad(self.at.node.inputs[0])?;
        Some(Dest { view: g, accumulate: !self.seeded.insert(g.buf) })
    }
}

/// The backward pass's view of a node.
pub struct Backward<'a> {
    pub at: Context<'a>,
    /// The mode of the forward pass this one reverses.
    pub mode: Mode,
    pub(super) params_written: &'a mut HashSet<ParamId>,
    /// Whether parameter gradients are wanted (an attack wants only the input's).
    pub(super) params: bool,
}

impl Backward<'_> {
    /// Whether to emit the parameters' gradients (layers skip them when not).
    pub fn wants_param_grads(&self) -> bool {
        self.params
    }

    /// Where the gradient of `id` goes, and whether it adds to an earlier contribution (a
    /// parameter shared by several nodes).
    pub fn param_grad(&mut self, id: ParamId) -> Dest {
        let view = View::at(self.at.built.buffers.grads, self.at.built.graph.params.get(id).offset);
        Dest { view, accumulate: !self.params_written.insert(id) }
    }
}

impl<'a> Deref for Forward<'a> {
    type Target = Context<'a>;
    fn deref(&self) -> &Context<'a> {
        &self.at
    }
}

impl<'a> Deref for Backward<'a> {
    type Target = Context<'a>;
    fn deref(&self) -> &Context<'a> {
        &self.at
    }
}
