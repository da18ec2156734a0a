//! Losses over a batch of `views` blocks of the same images (`ops::consistency`), inputs `[pred,
//! target]`:
//! - AugMix's (block 0 clean): two terms, "regression" (the task loss on block 0) and
//!   "consistency" (lambda times the divergence of every block's prediction from their mean);
//! - MaxUp's on one pass over every copy: the task loss of each image's worst block, one term
//!   reported under the node's name.

use crate::error::{Error, Result};
use crate::graph::layer::LossNode;
use crate::graph::{Backward, Forward, Graph, Layer, Macs, ParamId, TensorId};
use crate::ops::augment::consistency::{Consistency as ConsistencyOp, MAX_VIEWS, ViewPredictions, WorstView};
use crate::ops::nn::loss::LossKind;
use crate::ops::{Dest, Op, View};

/// The names of the consistency loss's two terms, in slot order.
pub const TERMS: &[&str] = &["regression", "consistency"];

/// How the views' predictions make the loss.
#[derive(Debug)]
enum Combine {
    Consistency { lambda: f32 },
    Worst,
}

#[derive(Debug)]
struct ViewLoss {
    kind: LossKind,
    views: usize,
    combine: Combine,
}

impl Layer for ViewLoss {
    fn forward(&self, cx: &mut Forward<'_>) -> Vec<Op> {
        let Dest { view: values, accumulate: accumulate_value } = cx.loss_slot();
        let grad = cx.seed_grad();
        let on = ViewPredictions {
            kind: self.kind,
            pred: cx.input(0),
            target: cx.input(1),
            samples: cx.batch() / self.views,
            views: self.views,
            weight: 1.0,
            grad,
            grad_scale: cx.grad_scale(),
        };
        vec![match self.combine {
            Combine::Consistency { lambda } => ConsistencyOp { on, lambda, values, accumulate_value }.op(),
            Combine::Worst => WorstView { on, value: values, accumulate_value }.op(),
        }]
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
        Some(match self.combine {
            Combine::Consistency { .. } => LossNode { terms: TERMS },
            Combine::Worst => LossNode::SINGLE,
        })
    }
}

impl Graph {
    /// The task loss `kind` on the first of `views` blocks of the batch plus `lambda` times the
    /// consistency of all blocks' predictions (one value per sample each).
    pub fn consistency_loss(
        &mut self,
        name: &str,
        kind: LossKind,
        lambda: f32,
        views: usize,
        pred: TensorId,
        target: TensorId,
    ) -> Result<TensorId> {
        self.view_loss(name, ViewLoss { kind, views, combine: Combine::Consistency { lambda } }, pred, target)
    }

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
        self.view_loss(name, ViewLoss { kind, views, combine: Combine::Worst }, pred, target)
    }

    fn view_loss(&mut self, name: &str, loss: ViewLoss, pred: TensorId, target: TensorId) -> Result<TensorId> {
        if self.sample_len(pred) != 1 || self.sample_len(target) != 1 {
            return Err(Error::invalid(format!("{name}: a loss over views compares one value per sample")));
        }
        let views = loss.views;
        if !(1..=MAX_VIEWS).contains(&views) || !self.batch.is_multiple_of(views) {
            return Err(Error::invalid(format!(
                "{name}: {views} views do not split a batch of {} (1 to {MAX_VIEWS} views)",
                self.batch
            )));
        }
        Ok(self.push(name, loss, vec![pred, target], vec![1]))
    }
}
