//! AugMix's loss (`ops::consistency`): inputs `[pred, target]` over a batch of `views` blocks
//! of the same images (block 0 clean); two terms, "regression" (the task loss on block 0) and
//! "consistency" (lambda times the divergence of every block's prediction from their mean).

use crate::error::{Error, Result};
use crate::graph::layer::LossNode;
use crate::graph::{Backward, Forward, Graph, Layer, Macs, ParamId, TensorId};
use crate::ops::consistency::{Consistency as ConsistencyOp, MAX_VIEWS};
use crate::ops::loss::LossKind;
use crate::ops::{Op, View};

/// The names of the two terms, in slot order.
pub const TERMS: &[&str] = &["regression", "consistency"];

#[derive(Debug)]
struct Consistency {
    kind: LossKind,
    lambda: f32,
    views: usize,
}

impl Layer for Consistency {
    fn forward(&self, cx: &mut Forward<'_>) -> Vec<Op> {
        let (values, accumulate_value) = cx.loss_slot();
        let grad = cx.seed_grad();
        vec![
            ConsistencyOp {
                kind: self.kind,
                pred: cx.input(0),
                target: cx.input(1),
                samples: cx.batch() / self.views,
                views: self.views,
                weight: 1.0,
                lambda: self.lambda,
                grad,
                values,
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
        Some(LossNode { terms: TERMS })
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
        self.check_view_loss(name, views, pred, target)?;
        Ok(self.push(name, Consistency { kind, lambda, views }, vec![pred, target], vec![1]))
    }
}

impl Graph {
    /// A loss over `views` blocks of the batch compares one value per sample, and the views
    /// split the batch.
    pub(super) fn check_view_loss(&self, name: &str, views: usize, pred: TensorId, target: TensorId) -> Result<()> {
        if self.sample_len(pred) != 1 || self.sample_len(target) != 1 {
            return Err(Error::invalid(format!("{name}: a loss over views compares one value per sample")));
        }
        if !(1..=MAX_VIEWS).contains(&views) || !self.batch.is_multiple_of(views) {
            return Err(Error::invalid(format!(
                "{name}: {views} views do not split a batch of {} (1 to {MAX_VIEWS} views)",
                self.batch
            )));
        }
        Ok(())
    }
}
