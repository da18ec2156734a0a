//! Conv2d and ConvTranspose2d, PyTorch's `nn.Conv2d` (per-side padding; weight
//! `[co, ci, kh, kw]`) and `nn.ConvTranspose2d` (weight `[ci, co, kh, kw]`), each with an
//! optional bias. One kind: a transposed convolution is stored as the convolution it reverses
//! (see `ops::conv`), so its forward pass is that convolution's input gradient and its input
//! gradient that convolution's forward pass.

use std::sync::Arc;

use super::{Bias, channel_bias_grad, output_derivative};
use crate::error::Result;
use crate::graph::{Backward, ExportNode, Forward, Graph, Layer, Macs, ParamId, TensorId};
use crate::ops::nn::activation::{Activation, Kind};
use crate::ops::nn::conv::{ConvGeom, ConvInput, ConvOp, Pass};
use crate::ops::{Dest, Op, View};

#[derive(Clone, Debug)]
struct Conv {
    geom: ConvGeom,
    weight: ParamId,
    bias: Option<ParamId>,
    /// Whether the layer's input is the geometry's y (a transposed convolution) or its x.
    transposed: bool,
    /// An activation fused into the epilogue (see [`Layer::with_activation`]).
    activation: Option<Kind>,
}

impl Conv {
    /// The geometry's map from `input` to `output`, with `bias`: forward for a convolution, the
    /// input gradient for a transposed one.
    fn apply(&self, input: View, weight: View, bias: Option<View>, output: View) -> Pass {
        if self.transposed {
            Pass::BackwardInput { dy: input, weight, bias, dx: output }
        } else {
            Pass::Forward { x: input, weight, bias, y: output }
        }
    }

    /// The reverse map, from an output gradient to an input gradient.
    fn reverse(&self, dy: View, weight: View, dx: View) -> Pass {
        if self.transposed {
            Pass::Forward { x: dy, weight, bias: None, y: dx }
        } else {
            Pass::BackwardInput { dy, weight, bias: None, dx }
        }
    }
}

impl Layer for Conv {
    fn forward(&self, cx: &mut Forward<'_>) -> Vec<Op> {
        let pass = self.apply(cx.input(0), cx.param(self.weight), self.bias.map(|b| cx.param(b)), cx.output());
        vec![ConvOp::activated(self.geom, pass, self.activation)]
    }
    fn backward(&self, cx: &mut Backward<'_>, dy: View, dxs: &[Option<Dest>]) -> Vec<Op> {
        let g = self.geom;
        let mut ops = Vec::new();
        // dy is the geometry's x-side for a transposed convolution, its y-side otherwise; with a
        // fused activation every op reads it through the activation's derivative, or a pass
        // scales it by the derivative first (no other op reads this layer's output gradient).
        let mut derivative = output_derivative(cx, self.activation);
        if let Some(d) = derivative.filter(|_| cx.built.graph.derivative_passes()) {
            let len = if self.transposed { g.x_len() } else { g.y_len() };
            ops.push(Activation::scale_by_derivative(d, dy, len));
            derivative = None;
        }
        let side = if self.transposed { ConvInput::X } else { ConvInput::Dy };
        let through = derivative.map(|d| (side, d));
        if cx.wants_param_grads() {
            let Dest { view: dweight, accumulate: acc } = cx.param_grad(self.weight);
            // The weight gradient pairs the geometry's x with its y's gradient, whichever side is ours.
            let (x, gy) = if self.transposed { (dy, cx.input(0)) } else { (cx.input(0), dy) };
            ops.push(ConvOp::through(g, Pass::BackwardWeight { x, dy: gy, dweight }, acc, through));
            if let Some(b) = self.bias {
                let (channels, pixels) = if self.transposed { (g.ci, g.h * g.w) } else { (g.co, g.oh * g.ow) };
                ops.push(channel_bias_grad(dy, cx.param_grad(b), [g.n, channels, pixels], derivative));
            }
        }
        if let Some(Dest { view: dx, accumulate: acc }) = dxs[0] {
            ops.push(ConvOp::through(g, self.reverse(dy, cx.param(self.weight), dx), acc, through));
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
    fn with_activation(&self, kind: Kind) -> Option<Arc<dyn Layer>> {
        self.activation.is_none().then(|| Arc::new(Conv { activation: Some(kind), ..self.clone() }) as Arc<dyn Layer>)
    }
    /// ONNX `Conv`; padding at the bottom and right is what the output size needs (PyTorch
    /// drops the rows a stride leaves over, which ONNX's floor does too).
    fn export(&self, cx: &mut ExportNode<'_, '_>) -> Result<()> {
        use crate::onnx::AttributeProto;
        let g = self.geom;
        if self.transposed {
            return Err(crate::Error::invalid(format!("{}: transposed convolutions are not exported", cx.name())));
        }
        let beyond = |out: usize, size: usize, k: usize, start: isize| {
            (((out - 1) * g.stride + k) as isize - size as isize - start).max(0) as i64
        };
        let pads = [
            g.pad_top as i64,
            g.pad_left as i64,
            beyond(g.oh, g.h, g.kh, g.pad_top),
            beyond(g.ow, g.w, g.kw, g.pad_left),
        ];
        let attributes = vec![
            AttributeProto::ints("kernel_shape", &[g.kh as i64, g.kw as i64]),
            AttributeProto::ints("strides", &[g.stride as i64; 2]),
            AttributeProto::ints("pads", &pads),
        ];
        let mut inputs = vec![cx.input(0).to_string(), cx.param(self.weight)];
        inputs.extend(self.bias.map(|b| cx.param(b)));
        let inputs: Vec<&str> = inputs.iter().map(String::as_str).collect();
        super::push_activated(cx, "Conv", &inputs, attributes, self.activation);
        Ok(())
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
        Ok(self.add_conv(name, x, geom, bias, false))
    }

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
        Ok(self.add_conv(name, x, geom, bias, true))
    }

    /// The node of a convolution with geometry `geom`, run forwards or transposed. PyTorch's
    /// weight layouts are both the geometry's `[co, ci, kh, kw]` (Conv2d `[out, in, ..]`,
    /// ConvTranspose2d `[in, out, ..]`), and both fan-ins are the geometry's `ci * kh * kw`
    /// (ConvTranspose2d's is weight.size(1) * kh * kw).
    fn add_conv(&mut self, name: &str, x: TensorId, geom: ConvGeom, bias: Bias, transposed: bool) -> TensorId {
        let (g, k) = (geom, geom.kh * geom.kw);
        let out_shape = if transposed { vec![g.ci, g.h, g.w] } else { vec![g.co, g.oh, g.ow] };
        let (weight, bias) = self.weight_and_bias(name, &[g.co, g.ci, g.kh, g.kw], out_shape[0], g.ci * k, bias);
        self.push(name, Conv { geom, weight, bias, transposed, activation: None }, vec![x], out_shape)
    }
}
