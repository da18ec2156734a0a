//! A fully connected layer as matmuls and a column sum: forward and its three gradients.
//!
//! Shapes follow PyTorch: x `[batch, in]`, weight `[out, in]`, bias `[out]`, y `[batch, out]`.

use super::matmul::{Layout, Matmul};
use super::reduce::SumAxis;
use super::{Op, View};

#[derive(Clone, Copy, Debug)]
pub struct Linear {
    pub batch: usize,
    pub inputs: usize,
    pub outputs: usize,
    pub weight: View,
    pub bias: View,
}

impl Linear {
    /// y = x @ weightᵀ + bias
    pub fn forward(&self, x: View, y: View) -> Op {
        Matmul {
            b_layout: Layout::transposed(self.inputs),
            bias: Some(self.bias),
            ..Matmul::new(x, self.weight, y, self.batch, self.outputs, self.inputs)
        }
        .op()
    }

    /// dx (+)= dy @ weight
    pub fn backward_input(&self, dy: View, dx: View, accumulate: bool) -> Op {
        Matmul { accumulate, ..Matmul::new(dy, self.weight, dx, self.batch, self.inputs, self.outputs) }.op()
    }

    /// dweight (+)= dyᵀ @ x and dbias (+)= column sums of dy
    pub fn backward_params(&self, x: View, dy: View, dweight: View, dbias: View, accumulate: bool) -> [Op; 2] {
        let dw = Matmul {
            a_layout: Layout::transposed(self.outputs),
            accumulate,
            ..Matmul::new(dy, x, dweight, self.outputs, self.inputs, self.batch)
        };
        [dw.op(), SumAxis::columns(dy, dbias, self.batch, self.outputs, accumulate)]
    }
}
