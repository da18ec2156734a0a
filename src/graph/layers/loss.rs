//! `weight * mean loss(pred, target)`: inputs `[pred, target]`; the scalar goes to the node's
//! slot of the loss buffer. A per-sample loss also writes each sample's `weight * mean` into
//! the node's own output tensor (`[1]` per sample), for recipes that pick among samples.

use crate::error::{Error, Result};
use crate::graph::layer::LossNode;
use crate::graph::{Backward, Forward, Graph, Layer, Macs, ParamId, TensorId};
use crate::ops::nn::loss::{Loss as LossOp, LossKind};
use crate::ops::{Dest, Op, View};

#[derive(Debug)]
struct Loss {
    kind: LossKind,
    weight: f32,
    per_sample: bool,
}

impl Layer for Loss {
    fn forward(&self, cx: &mut Forward<'_>) -> Vec<Op> {
        let Dest { view: value, accumulate: accumulate_value } = cx.loss_slot();
        let grad = cx.seed_grad();
        let per_sample = self.per_sample.then(|| (cx.output(), cx.batch()));
        vec![
            LossOp {
                kind: self.kind,
                pred: cx.input(0),
                target: cx.input(1),
                n: cx.input_len(0),
                weight: self.weight,
                grad,
                grad_scale: cx.grad_scale(),
                value,
                accumulate_value,
                per_sample,
            }
            .op(),
        ]
    }
    fn backward(&self, _: &mut Backward<'_>, _: View, _: &[Option<Dest>]) -> Vec<Op> {
        Vec::new() // the forward pass seeded the prediction's gradient
    }
    fn params(&self) -> Vec<ParamId> {
        Vec::new()
    }
    fn macs(&self, _: usize) -> Macs {
        Macs::default()
    }
    fn loss(&self) -> Option<LossNode> {
        Some(LossNode::SINGLE)
    }
}

impl Graph {
    pub fn loss(
        &mut self,
        name: &str,
        kind: LossKind,
        weight: f32,
        pred: TensorId,
        target: TensorId,
    ) -> Result<TensorId> {
        self.add_loss(name, Loss { kind, weight, per_sample: false }, pred, target)
    }

    /// As [`Graph::loss`], and each sample's loss in the returned tensor.
    pub fn loss_per_sample(
        &mut self,
        name: &str,
        kind: LossKind,
        weight: f32,
        pred: TensorId,
        target: TensorId,
    ) -> Result<TensorId> {
        self.add_loss(name, Loss { kind, weight, per_sample: true }, pred, target)
    }

    fn add_loss(&mut self, name: &str, loss: Loss, pred: TensorId, target: TensorId) -> Result<TensorId> {
        if self.sample_len(pred) != self.sample_len(target) {
            return Err(Error::invalid(format!(
                "{name}: prediction {:?} and target {:?} differ in size",
                self.shape(pred),
                self.shape(target)
            )));
        }
        Ok(self.push(name, loss, vec![pred, target], vec![1]))
    }
}
