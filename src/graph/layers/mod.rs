//! One file per layer kind: its [`super::Layer`] implementation and the `Graph` method that adds
//! it. Registering a kind is its `mod` line here.

mod activation;
mod add;
mod batchnorm;
mod consistency;
mod conv;
mod input;
mod linear;
mod loss;
mod pool;
mod reshape;

pub(crate) use reshape::fused_away;

use super::{Backward, Extra, Graph, Init, ParamId, TensorId};
use crate::error::{Error, Result};
use crate::ops::activation::{Activation, Kind};
use crate::ops::reduce::SumAxis;
use crate::ops::{DType, Op, View};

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

/// `dbias (+)= dy` summed over batch and pixels, for an `[n, channels, pixels]` gradient.
fn channel_bias_grad(dy: View, (dbias, accumulate): (View, bool), n: usize, channels: usize, pixels: usize) -> Op {
    Op::SumAxis(SumAxis { x: dy, out: dbias, outer: n, mid: channels, inner: pixels, scale: 1.0, accumulate })
}

/// The extra buffer a layer with a fused activation keeps for its backward pass: the gradient
/// before the activation, `len` elements.
fn pre_activation_scratch(activation: Option<Kind>, len: usize) -> Vec<Extra> {
    activation.map(|_| Extra { label: "pre-activation gradient", len, dtype: DType::F32 }).into_iter().collect()
}

/// The gradient a layer's own backward ops start from: `dy` itself, or, with a fused activation,
/// `dy` times the activation's derivative at the layer's output, written to its scratch (extra 0).
fn pre_activation_grad(cx: &Backward<'_>, activation: Option<Kind>, dy: View, ops: &mut Vec<Op>) -> View {
    let Some(kind) = activation else {
        return dy;
    };
    let scratch = cx.extra(0);
    ops.push(Activation::backward(kind, cx.output(), dy, scratch, cx.output_len(), false));
    scratch
}
