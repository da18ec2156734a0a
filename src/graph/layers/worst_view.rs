//! MaxUp's loss on one pass over every copy (`ops::consistency::WorstView`): inputs `[pred,
//! target]` over a batch of `views` blocks of the same images; the value is the mean over images
//! of the task loss of each image's worst copy, reported under the node's name.

use crate::error::Result;
use crate::graph::layer::LossNode;
use crate::graph::{Backward, Forward, Graph, Layer, Macs, ParamId, TensorId};
use crate::ops::consistency::WorstView as WorstViewOp;
use crate::ops::loss::LossKind;
use crate::ops::{Op, View};

#[derive(Debug)]
struct WorstView {
    kind: LossKind,
    views: usize,
}

impl Layer for WorstView {
    fn forward(&self, cx: &mut Forward<'_>) -> Vec<Op> {
        let (value, accumulate_value) = cx.loss_slot();
        let grad = cx.seed_grad();
        vec![
            WorstViewOp {
                kind: self.kind,
                pred: cx.input(0),
                target: cx.input(1),
                samples: cx.batch() / self.views,
                views: self.views,
                weight: 1.0,
                grad,
                value,
                accumulate_value,
            }
            .op(),
        ]
    }
    fn backward(&self, _: &mut Backward<'_>, _: View, _: &[Option<(View, bool)>]) -> Vec<Op> {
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
    /// The task loss `kind` of each image's worst of `views` blocks of the batch, averaged over
    /// the images (one value per sample).
    pub fn worst_view_loss(
        &mut self,
        name: &str,
        kind: LossKind,
        views: usize,
        pred: TensorId,
        target: TensorId,
    ) -> Result<TensorId> {
        self.check_view_loss(name, views, pred, target)?;
        Ok(self.push(name, WorstView { kind, views }, vec![pred, target], vec![1]))
    }
}
