//! BatchNorm2d (PyTorch's `nn.BatchNorm2d`: eps 1e-5, momentum 0.1). Training mode normalises
//! with the batch's statistics and updates the running ones; evaluation mode uses the running
//! statistics. `NAME.weight` and `NAME.bias` are trained; `NAME.running_mean`,
//! `NAME.running_var` and `NAME.num_batches_tracked` are state, saved with the parameters.

use crate::error::Result;
use crate::graph::{Backward, DType, Extra, Forward, Graph, Init, Layer, Macs, Mode, ParamId, TensorId};
use crate::ops::batchnorm::{BatchNorm as Bn, BatchNormOp, BnPass};
use crate::ops::{Op, View};

#[derive(Debug)]
struct BatchNorm {
    c: usize,
    hw: usize,
    gamma: ParamId,
    beta: ParamId,
    running_mean: ParamId,
    running_var: ParamId,
    count: ParamId,
}

impl BatchNorm {
    fn bn(&self, cx: &crate::graph::Context<'_>) -> Bn {
        Bn {
            n: cx.batch(),
            c: self.c,
            hw: self.hw,
            gamma: cx.param(self.gamma),
            beta: cx.param(self.beta),
            running_mean: cx.param(self.running_mean),
            running_var: cx.param(self.running_var),
            count: cx.param(self.count),
            stats: cx.extra(0),
        }
    }
}

impl Layer for BatchNorm {
    fn forward(&self, cx: &mut Forward<'_>) -> Vec<Op> {
        let bn = self.bn(cx);
        let (x, y) = (cx.input(0), cx.output());
        match cx.mode {
            Mode::Train => vec![
                BatchNormOp::op(bn, BnPass::Stats { x }),
                BatchNormOp::op(bn, BnPass::Normalize { x, y, running: false }),
            ],
            Mode::Eval => vec![BatchNormOp::op(bn, BnPass::Normalize { x, y, running: true })],
        }
    }
    fn backward(&self, cx: &mut Backward<'_>, dy: View, dxs: &[Option<(View, bool)>]) -> Vec<Op> {
        let bn = self.bn(cx);
        let x = cx.input(0);
        let running = cx.mode == Mode::Eval;
        let dgamma = cx.wants_param_grads().then(|| {
            let (g, acc) = cx.param_grad(self.gamma);
            let (b, _) = cx.param_grad(self.beta);
            (g, b, acc)
        });
        let mut ops = vec![BatchNormOp::op(bn, BnPass::ReduceGrads { x, dy, running, dgamma })];
        if let Some((dx, accumulate)) = dxs[0] {
            ops.push(BatchNormOp::op(bn, BnPass::InputGrad { x, dy, dx, running, accumulate }));
        }
        ops
    }
    fn params(&self) -> Vec<ParamId> {
        vec![self.gamma, self.beta]
    }
    fn macs(&self, batch: usize) -> Macs {
        let n = batch * self.c * self.hw;
        Macs { forward: 2 * n, param_grads: 2 * n, input_grad: 2 * n }
    }
    fn batch_statistics(&self) -> bool {
        true
    }
    fn extras(&self) -> Vec<Extra> {
        vec![Extra { label: "batch-norm statistics", len: 4 * self.c, dtype: DType::F32 }]
    }
}

impl Graph {
    /// BatchNorm2d over the channels of `x` (`[c, h, w]`).
    pub fn batch_norm2d(&mut self, name: &str, x: TensorId) -> Result<TensorId> {
        let [c, h, w] = self.image_shape(name, x)?;
        let layer = BatchNorm {
            c,
            hw: h * w,
            gamma: self.param(&format!("{name}.weight"), &[c], Init::Constant(1.0)),
            beta: self.param(&format!("{name}.bias"), &[c], Init::Constant(0.0)),
            running_mean: self.state(&format!("{name}.running_mean"), &[c], Init::Constant(0.0)),
            running_var: self.state(&format!("{name}.running_var"), &[c], Init::Constant(1.0)),
            count: self.state(&format!("{name}.num_batches_tracked"), &[], Init::Constant(0.0)),
        };
        Ok(self.push(name, layer, vec![x], vec![c, h, w]))
    }
}
