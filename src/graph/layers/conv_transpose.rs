//! ConvTranspose2d as PyTorch defines it, stored as the convolution it reverses (see
//! `ops::conv`): its forward pass is that convolution's input gradient and its input gradient
//! that convolution's forward pass. Weight `[ci, co, kh, kw]`, optional bias `[co]`.

use super::{Bias, channel_bias_grad};
use crate::error::Result;
use crate::graph::{Backward, Forward, Graph, Layer, Macs, ParamId, TensorId};
use crate::ops::conv::{ConvGeom, ConvOp, Pass};
use crate::ops::{Op, View};

#[derive(Debug)]
struct ConvTranspose {
    geom: ConvGeom,
    weight: ParamId,
    bias: Option<ParamId>,
}

impl Layer for ConvTranspose {
    fn forward(&self, cx: &mut Forward<'_>) -> Vec<Op> {
        let pass = Pass::BackwardInput {
            dy: cx.input(0),
            weight: cx.param(self.weight),
            bias: self.bias.map(|b| cx.param(b)),
            dx: cx.output(),
        };
        vec![ConvOp::op(self.geom, pass, false)]
    }
    fn backward(&self, cx: &mut Backward<'_>, dy: View, dxs: &[Option<(View, bool)>]) -> Vec<Op> {
        // The layer's input is the geometry's y and its output the geometry's x.
        let g = self.geom;
        let (dweight, acc) = cx.param_grad(self.weight);
        let mut ops = vec![ConvOp::op(g, Pass::BackwardWeight { x: dy, dy: cx.input(0), dweight }, acc)];
        if let Some(b) = self.bias {
            ops.push(channel_bias_grad(dy, cx.param_grad(b), g.n, g.ci, g.h * g.w));
        }
        if let Some((dx, acc)) = dxs[0] {
            ops.push(ConvOp::op(g, Pass::Forward { x: dy, weight: cx.param(self.weight), bias: None, y: dx }, acc));
        }
        ops
    }
    fn params(&self) -> Vec<ParamId> {
        std::iter::once(self.weight).chain(self.bias).collect()
    }
    fn macs(&self, _: usize) -> Macs {
        let m = self.geom.macs();
        Macs { forward: m, param_grads: m, input_grad: m }
    }
}

impl Graph {
    /// ConvTranspose2d with symmetric `padding` per axis and `output_padding`; x is `[ci, h, w]`.
    #[allow(clippy::too_many_arguments)]
    pub fn conv_transpose2d(
        &mut self,
        name: &str,
        x: TensorId,
        co: usize,
        kernel: [usize; 2],
        stride: usize,
        padding: [usize; 2],
        output_padding: [usize; 2],
        bias: Bias,
    ) -> Result<TensorId> {
        let [ci, h, w] = self.image_shape(name, x)?;
        let geom = ConvGeom::transposed(self.batch, ci, h, w, co, kernel, stride, padding, output_padding)?;
        // PyTorch's fan-in for ConvTranspose2d is weight.size(1) * kh * kw = co * kh * kw.
        let fan_in = co * kernel[0] * kernel[1];
        let (weight, bias) = self.weight_and_bias(name, &[ci, co, kernel[0], kernel[1]], co, fan_in, bias);
        Ok(self.push(name, ConvTranspose { geom, weight, bias }, vec![x], vec![co, geom.h, geom.w]))
    }
}
