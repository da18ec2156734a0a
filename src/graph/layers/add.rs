//! The sum of two same-shaped tensors (a residual connection); each input's gradient is dy.

use crate::error::{Error, Result};
use crate::graph::{Backward, Forward, Graph, Layer, Macs, ParamId, TensorId};
use crate::ops::nn::elementwise::Elementwise;
use crate::ops::{Dest, Op, View};

#[derive(Debug)]
struct Add;

impl Layer for Add {
    fn forward(&self, cx: &mut Forward<'_>) -> Vec<Op> {
        vec![Elementwise::add(cx.input(0), cx.input(1), cx.output(), cx.output_len(), 1.0, 1.0)]
    }
    fn backward(&self, cx: &mut Backward<'_>, dy: View, dxs: &[Option<Dest>]) -> Vec<Op> {
        let n = cx.output_len();
        dxs.iter()
            .flatten()
            .map(
                |&Dest { view: dx, accumulate: acc }| {
                    if acc { Elementwise::axpy(dy, dx, n, 1.0) } else { Elementwise::scale(dy, dx, n, 1.0) }
                },
            )
            .collect()
    }
    fn params(&self) -> Vec<ParamId> {
        Vec::new()
    }
    fn macs(&self, _: usize) -> Macs {
        Macs::default()
    }
    fn export(&self, cx: &mut crate::graph::ExportNode<'_, '_>) -> Result<()> {
        let (a, b, y) = (cx.input(0).to_string(), cx.input(1).to_string(), cx.output().to_string());
        cx.push("Add", &[&a, &b], &[&y], Vec::new());
        Ok(())
    }
}

impl Graph {
    pub fn add(&mut self, name: &str, a: TensorId, b: TensorId) -> Result<TensorId> {
        if self.shape(a) != self.shape(b) {
            return Err(Error::invalid(format!("{name}: cannot add {:?} and {:?}", self.shape(a), self.shape(b))));
        }
        let shape = self.shape(a).to_vec();
        Ok(self.push(name, Add, vec![a, b], shape))
    }
}
