//! Conv2d, PyTorch's `nn.Conv2d` with per-side padding: weight `[co, ci, kh, kw]`, optional bias.

use super::{Bias, channel_bias_grad};
use crate::error::Result;
use crate::graph::{Backward, Forward, Graph, Layer, Macs, ParamId, TensorId};
use crate::ops::conv::{ConvGeom, ConvOp, Pass};
use crate::ops::{Op, View};

#[derive(Debug)]
struct Conv {
    geom: ConvGeom,
    weight: ParamId,
    bias: Option<ParamId>,
}

impl Layer for Conv {
    fn forward(&self, cx: &mut Forward<'_>) -> Vec<Op> {
        let pass = Pass::Forward {
            x: cx.input(0),
            weight: cx.param(self.weight),
            bias: self.bias.map(|b| cx.param(b)),
            y: cx.output(),
        };
        vec![ConvOp::op(self.geom, pass, false)]
    }
    fn backward(&self, cx: &mut Backward<'_>, dy: View, dxs: &[Option<(View, bool)>]) -> Vec<Op> {
        let g = self.geom;
        let (dweight, acc) = cx.param_grad(self.weight);
        let mut ops = vec![ConvOp::op(g, Pass::BackwardWeight { x: cx.input(0), dy, dweight }, acc)];
        if let Some(b) = self.bias {
            ops.push(channel_bias_grad(dy, cx.param_grad(b), g.n, g.co, g.oh * g.ow));
        }
        if let Some((dx, acc)) = dxs[0] {
            ops.push(ConvOp::op(g, Pass::BackwardInput { dy, weight: cx.param(self.weight), bias: None, dx }, acc));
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
    /// Conv2d with per-side padding `[top, bottom, left, right]`; x is `[ci, h, w]`.
    #[allow(clippy::too_many_arguments)]
    pub fn conv2d(
        &mut self,
        name: &str,
        x: TensorId,
        co: usize,
        kernel: [usize; 2],
        stride: usize,
        pad: [usize; 4],
        bias: Bias,
    ) -> Result<TensorId> {
        let [ci, h, w] = self.image_shape(name, x)?;
        let geom = ConvGeom::conv(self.batch, ci, h, w, co, kernel, stride, pad)?;
        let fan_in = ci * kernel[0] * kernel[1];
        let (weight, bias) = self.weight_and_bias(name, &[co, ci, kernel[0], kernel[1]], co, fan_in, bias);
        Ok(self.push(name, Conv { geom, weight, bias }, vec![x], vec![co, geom.oh, geom.ow]))
    }
}
