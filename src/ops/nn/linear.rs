//! A fully connected layer as matmuls and a column sum: forward and its three gradients.
//!
//! Shapes follow PyTorch: x `[batch, in]`, weight `[out, in]`, optional bias `[out]`, y `[batch, out]`.

use super::activation::{Derivative, Kind};
use super::matmul::{Layout, Matmul};
use super::reduce::SumAxis;
use crate::ops::{Dest, Op, View};

#[derive(Clone, Copy, Debug)]
pub struct Linear {
    pub batch: usize,
    pub inputs: usize,
    pub outputs: usize,
    pub weight: View,
    pub bias: Option<View>,
}

impl Linear {
    /// y = x @ weightᵀ + bias
    pub fn forward(&self, x: View, y: View) -> Op {
        self.forward_with(x, y, None)
    }

    /// y = act(x @ weightᵀ + bias), the activation applied as y is stored.
    pub fn forward_with(&self, x: View, y: View, activation: Option<Kind>) -> Op {
        Matmul {
            b_layout: Layout::transposed(self.inputs),
            bias: self.bias,
            activation,
            ..Matmul::new(x, self.weight, y, self.batch, self.outputs, self.inputs)
        }
        .op()
    }

    /// dx (+)= dy @ weight, dy read through a derivative if given (a fused activation's).
    pub fn backward_input(&self, (dy, through): (View, Option<Derivative>), dx: View, accumulate: bool) -> Op {
        let product = Matmul::new(dy, self.weight, dx, self.batch, self.inputs, self.outputs);
        Matmul { accumulate, a_derivative: through, ..product }.op()
    }

    /// dweight (+)= dyᵀ @ x and dbias (+)= column sums of dy, dy read through a derivative if
    /// given; each gradient says where it goes and whether it adds to what is there.
    pub fn backward_params(
        &self,
        x: View,
        (dy, through): (View, Option<Derivative>),
        dweight: Dest,
        dbias: Option<Dest>,
    ) -> Vec<Op> {
        let dw = Matmul {
            a_layout: Layout::transposed(self.outputs),
            accumulate: dweight.accumulate,
            a_derivative: through,
            ..Matmul::new(dy, x, dweight.view, self.outputs, self.inputs, self.batch)
        };
        let db = dbias.map(|Dest { view: db, accumulate }| {
            Op::SumAxis(SumAxis {
                x: dy,
                out: db,
                outer: self.batch,
                mid: self.outputs,
                inner: 1,
                scale: 1.0,
                accumulate,
                derivative: through,
            })
        });
        std::iter::once(dw.op()).chain(db).collect()
    }
}
