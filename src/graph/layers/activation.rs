//! ELU, ReLU, Sigmoid, Tanh and LeakyReLU; the backward pass reads the forward output.

use crate::graph::{Backward, Forward, Graph, Layer, Macs, ParamId, TensorId};
use crate::ops::nn::activation::{Activation as ActivationOp, Kind};
use crate::ops::{Dest, Op, View};

#[derive(Debug)]
struct Activation(Kind);

impl Layer for Activation {
    fn forward(&self, cx: &mut Forward<'_>) -> Vec<Op> {
        vec![ActivationOp::forward(self.0, cx.input(0), cx.output(), cx.output_len())]
    }
    fn backward(&self, cx: &mut Backward<'_>, dy: View, dxs: &[Option<Dest>]) -> Vec<Op> {
        let n = cx.output_len();
        dxs[0]
            .map(|Dest { view: dx, accumulate: acc }| ActivationOp::backward(self.0, cx.output(), dy, dx, n, acc))
            .into_iter()
            .collect()
    }
    fn params(&self) -> Vec<ParamId> {
        Vec::new()
    }
    fn macs(&self, _: usize) -> Macs {
        Macs::default()
    }
    fn activation(&self) -> Option<Kind> {
        Some(self.0)
    }
    fn export(&self, cx: &mut crate::graph::ExportNode<'_, '_>) -> crate::error::Result<()> {
        let (x, y) = (cx.input(0).to_string(), cx.output().to_string());
        export_activation(cx, self.0, &x, &y);
        Ok(())
    }
}

/// `kind` from `x` to `y` in ONNX (ELU with PyTorch's alpha of 1).
pub(super) fn export_activation(cx: &mut crate::graph::ExportNode<'_, '_>, kind: Kind, x: &str, y: &str) {
    match kind {
        Kind::Elu => cx.push("Elu", &[x], &[y], vec![crate::onnx::AttributeProto::float("alpha", 1.0)]),
        Kind::Relu => cx.push("Relu", &[x], &[y], Vec::new()),
        Kind::Sigmoid => cx.push("Sigmoid", &[x], &[y], Vec::new()),
        Kind::Tanh => cx.push("Tanh", &[x], &[y], Vec::new()),
        Kind::LeakyRelu(slope) => {
            cx.push("LeakyRelu", &[x], &[y], vec![crate::onnx::AttributeProto::float("alpha", slope.get())])
        }
    }
}

impl Graph {
    pub fn activation(&mut self, kind: Kind, x: TensorId) -> TensorId {
        let shape = self.shape(x).to_vec();
        self.push(kind.name(), Activation(kind), vec![x], shape)
    }
}
