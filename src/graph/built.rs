//! A graph built on a backend: its buffers, and the op lists of its forward and backward
//! passes (whole, or of a [`Part`]).

use std::collections::HashSet;

use super::{Backward, Context, Forward, Graph, Mode, Node, ParamId, TensorId};
use crate::ops::nn::elementwise::Elementwise;
use crate::ops::{BufId, Dest, Op, View};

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

/// The parameters a network is built over.
pub(super) enum Parameters {
    /// Another network's buffers (a twin over the same weights).
    Shared(SharedParams),
    /// New buffers, initialised from `seed`.
    Fresh { seed: u64 },
}

/// The buffers two builds of one network share (see [`Graph::build_sharing`]).
pub(super) struct SharedParams {
    pub(super) params: BufId,
    pub(super) grads: BufId,
    pub(super) m: BufId,
    pub(super) v: BufId,
    pub(super) scalars: BufId,
    pub(super) loss_scale: Option<BufId>,
}

/// The flat buffers every parameter lives in, at its [`Param::offset`](super::Param::offset).
#[derive(Clone, Copy, Debug)]
pub struct ParamBuffers {
    pub params: BufId,
    pub grads: BufId,
    pub m: BufId,
    pub v: BufId,
    /// Adam's per-step `[lr, bc1, bc2]`.
    pub scalars: BufId,
    /// The dynamic loss scale's state where gradients are halves ([`Precision::F16`](super::Precision::F16); see
    /// [`crate::ops::nn::loss_scale`]).
    pub loss_scale: Option<BufId>,
    /// One slot per loss node, in graph order.
    pub losses: BufId,
    /// The same slots for passes whose losses must not count (see [`Built::forward_scratch`]).
    pub scratch_losses: BufId,
}

/// A graph with its buffers allocated on one backend.
pub struct Built {
    pub graph: Graph,
    pub(super) values: Vec<BufId>,
    pub(super) grads: Vec<Option<BufId>>,
    pub(super) flows: Vec<bool>,
    /// Per node, the extra buffers its layer asked for.
    pub(super) extras: Vec<Vec<BufId>>,
    pub buffers: ParamBuffers,
    /// Each loss node's output and its first slot.
    pub(super) losses: Vec<(TensorId, usize)>,
    /// The name of each slot of the loss buffer.
    pub(super) loss_names: Vec<String>,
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
    pub(super) fn loss_index(&self, t: TensorId) -> Option<usize> {
        self.losses.iter().find(|(l, _)| *l == t).map(|&(_, slot)| slot)
    }

    pub(super) fn context<'a>(&'a self, index: usize) -> Context<'a> {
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
            let dxs: Vec<Option<Dest>> = node
                .inputs
                .iter()
                .map(|&t| {
                    let stopped = stop.contains(&t) && !self.graph.tensors[t.0].wants_grad;
                    if stopped {
                        None
                    } else {
                        self.grad(t).map(|g| Dest { view: g, accumulate: !written.insert(g.buf) })
                    }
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
