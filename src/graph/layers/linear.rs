//! A fully connected layer, PyTorch's `nn.Linear`: weight `[out, in]`, optional bias `[out]`.

use std::sync::Arc;

use super::{Bias, output_derivative};
use crate::graph::{Backward, Forward, Graph, Layer, Macs, ParamId, TensorId};
use crate::ops::nn::activation::Kind;
use crate::ops::nn::linear::Linear as LinearOp;
use crate::ops::{Dest, Op, View};

#[derive(Clone, Debug)]
struct Linear {
    inputs: usize,
    outputs: usize,
    weight: ParamId,
    bias: Option<ParamId>,
    /// An activation fused into the epilogue (see [`Layer::with_activation`]).
    activation: Option<Kind>,
}

impl Linear {
    fn op(&self, cx: &crate::graph::Context<'_>) -> LinearOp {
        LinearOp {
            batch: cx.batch(),
            inputs: self.inputs,
            outputs: self.outputs,
            weight: cx.param(self.weight),
            bias: self.bias.map(|b| cx.param(b)),
        }
    }
}

impl Layer for Linear {
    fn forward(&self, cx: &mut Forward<'_>) -> Vec<Op> {
        vec![self.op(cx).forward_with(cx.input(0), cx.output(), self.activation)]
    }
    fn backward(&self, cx: &mut Backward<'_>, dy: View, dxs: &[Option<Dest>]) -> Vec<Op> {
        let layer = self.op(cx);
        let mut ops = Vec::new();
        // With a fused activation every op reads dy through the activation's derivative.
        let through = output_derivative(cx, self.activation);
        if cx.wants_param_grads() {
            let dweight = cx.param_grad(self.weight);
            let dbias = self.bias.map(|b| cx.param_grad(b));
            ops.extend(layer.backward_params(cx.input(0), (dy, through), dweight, dbias));
        }
        ops.extend(dxs[0].map(|Dest { view: dx, accumulate: acc }| layer.backward_input((dy, through), dx, acc)));
        ops
    }
    fn params(&self) -> Vec<ParamId> {
        std::iter::once(self.weight).chain(self.bias).collect()
    }
    fn macs(&self, batch: usize) -> Macs {
        let m = batch * self.inputs * self.outputs;
        Macs { forward: m, param_grads: m, input_grad: m }
    }
    fn with_activation(&self, kind: Kind) -> Option<Arc<dyn Layer>> {
        self.activation.is_none().then(|| Arc::new(Linear { activation: Some(kind), ..self.clone() }) as Arc<dyn Layer>)
    }
    /// ONNX `Gemm` with the weight transposed (PyTorch's `[out, in]`).
    fn export(&self, cx: &mut crate::graph::ExportNode<'_, '_>) -> crate::error::Result<()> {
        let mut inputs = vec![cx.input(0).to_string(), cx.param(self.weight)];
        inputs.extend(self.bias.map(|b| cx.param(b)));
        let inputs: Vec<&str> = inputs.iter().map(String::as_str).collect();
        let attributes = vec![crate::onnx::AttributeProto::int("transB", 1)];
        super::push_activated(cx, "Gemm", &inputs, attributes, self.activation);
        Ok(())
    }
}

impl Graph {
    pub fn linear(&mut self, name: &str, x: TensorId, outputs: usize, bias: Bias) -> TensorId {
        let inputs = self.sample_len(x);
        let (weight, bias) = self.weight_and_bias(name, &[outputs, inputs], outputs, inputs, bias);
        let layer = Linear { inputs, outputs, weight, bias, activation: None };
        self.push(name, layer, vec![x], vec![outputs])
    }
}
