//! One file per layer kind: its [`super::Layer`] implementation and the `Graph` method that adds
//! it. Registering a kind is its `mod` line here.

mod activation;

use activation::export_activation;
mod add;
mod batchnorm;
mod consistency;
mod conv;
mod input;
mod linear;
mod loss;
mod pool;
mod reshape;

pub use batchnorm::Route;
pub(crate) use reshape::fused_away;

use super::{Context, Graph, Init, ParamId, TensorId};
use crate::error::{Error, Result};
use crate::ops::nn::activation::{Derivative, Kind};
use crate::ops::nn::reduce::SumAxis;
use crate::ops::{Dest, Op, View};

/// Whether a layer with weights also has a bias.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Bias {
    Yes,
    No,
}

impl Graph {
    /// `NAME.weight` and, with a bias, `NAME.bias`, both initialised from the same fan-in as
    /// PyTorch does.
    fn weight_and_bias(
        &mut self,
        name: &str,
        weight_shape: &[usize],
        bias_len: usize,
        fan_in: usize,
        bias: Bias,
    ) -> (ParamId, Option<ParamId>) {
        let init = Init::Uniform { fan_in };
        let weight = self.param(&format!("{name}.weight"), weight_shape, init);
        let bias = (bias == Bias::Yes).then(|| self.param(&format!("{name}.bias"), &[bias_len], init));
        (weight, bias)
    }

    /// The `[c, h, w]` shape a convolution named `name` needs its input `x` to have.
    fn image_shape(&self, name: &str, x: TensorId) -> Result<[usize; 3]> {
        match *self.shape(x) {
            [c, h, w] => Ok([c, h, w]),
            _ => Err(Error::invalid(format!("{name}: input must be [c, h, w], got {:?}", self.shape(x)))),
        }
    }
}

/// `dbias (+)= dy` summed over batch and pixels, for an `[n, channels, pixels]` gradient read
/// through `derivative` if given.
fn channel_bias_grad(
    dy: View,
    Dest { view: dbias, accumulate }: Dest,
    [n, channels, pixels]: [usize; 3],
    derivative: Option<Derivative>,
) -> Op {
    Op::SumAxis(SumAxis {
        x: dy,
        out: dbias,
        outer: n,
        mid: channels,
        inner: pixels,
        scale: 1.0,
        accumulate,
        derivative,
    })
}

/// How a layer with a fused `activation` reads its output's gradient: through the activation's
/// derivative at its output (the activation's backward pass, done by the ops that read dy).
fn output_derivative(cx: &Context<'_>, activation: Option<Kind>) -> Option<Derivative> {
    activation.map(|kind| Derivative { kind, y: cx.output() })
}

/// ONNX `op_type` from `inputs` to the node's output, through `activation` where the layer
/// applies one in its epilogue.
fn push_activated(
    cx: &mut crate::graph::ExportNode<'_, '_>,
    op_type: &str,
    inputs: &[&str],
    attributes: Vec<crate::onnx::AttributeProto>,
    activation: Option<Kind>,
) {
    let y = cx.output().to_string();
    match activation {
        None => cx.push(op_type, inputs, &[&y], attributes),
        Some(kind) => {
            let pre = cx.temporary("preactivation");
            cx.push(op_type, inputs, &[&pre], attributes);
            export_activation(cx, kind, &pre, &y);
        }
    }
}
