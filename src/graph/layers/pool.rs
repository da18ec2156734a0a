//! MaxPool2d (square window; the argmax of every output kept for the backward pass) and global
//! average pooling (AdaptiveAvgPool2d(1) then flatten: `[c, h, w]` to `[c]`).

use crate::error::{Error, Result};
use crate::graph::{Backward, DType, Extra, Forward, Graph, Layer, Macs, ParamId, TensorId};
use crate::ops::nn::pool::{PoolGeom, PoolOp, PoolPass};
use crate::ops::{Dest, Op, View};

#[derive(Debug)]
struct Pool {
    /// The graph's batch (the argmax buffer holds every output of it).
    batch: usize,
    c: usize,
    h: usize,
    w: usize,
    k: usize,
    stride: usize,
    pad: usize,
}

impl Pool {
    fn geom(&self, batch: usize) -> PoolGeom {
        let planes = batch * self.c;
        if self.k == 0 {
            PoolGeom::global(planes, self.h, self.w)
        } else {
            PoolGeom::max(planes, self.h, self.w, self.k, self.stride, self.pad)
        }
    }
}

impl Layer for Pool {
    fn forward(&self, cx: &mut Forward<'_>) -> Vec<Op> {
        let (x, y) = (cx.input(0), cx.output());
        let pass = if self.k == 0 {
            PoolPass::AvgForward { x, y }
        } else {
            PoolPass::MaxForward { x, y, argmax: cx.extra(0) }
        };
        vec![PoolOp::op(self.geom(cx.batch()), pass)]
    }
    fn backward(&self, cx: &mut Backward<'_>, dy: View, dxs: &[Option<Dest>]) -> Vec<Op> {
        let geom = self.geom(cx.batch());
        dxs[0]
            .map(|Dest { view: dx, accumulate }| {
                let pass = if self.k == 0 {
                    PoolPass::AvgBackward { dy, dx, accumulate }
                } else {
                    PoolPass::MaxBackward { dy, argmax: cx.extra(0), dx, accumulate }
                };
                PoolOp::op(geom, pass)
            })
            .into_iter()
            .collect()
    }
    fn params(&self) -> Vec<ParamId> {
        Vec::new()
    }
    fn macs(&self, _: usize) -> Macs {
        Macs::default()
    }
    fn extras(&self) -> Vec<Extra> {
        if self.k == 0 {
            return Vec::new();
        }
        let (oh, ow) = self.geom(1).out();
        vec![Extra { label: "max-pool argmax", len: self.batch * self.c * oh * ow, dtype: DType::U32 }]
    }
    /// ONNX `MaxPool`, or `GlobalAveragePool` then `Flatten` (to `[c]` a sample).
    fn export(&self, cx: &mut crate::graph::ExportNode<'_, '_>) -> Result<()> {
        use crate::onnx::AttributeProto;
        let (x, y) = (cx.input(0).to_string(), cx.output().to_string());
        if self.k == 0 {
            let pooled = cx.temporary("pooled");
            cx.push("GlobalAveragePool", &[&x], &[&pooled], Vec::new());
            cx.push("Flatten", &[&pooled], &[&y], vec![AttributeProto::int("axis", 1)]);
        } else {
            let attributes = vec![
                AttributeProto::ints("kernel_shape", &[self.k as i64; 2]),
                AttributeProto::ints("strides", &[self.stride as i64; 2]),
                AttributeProto::ints("pads", &[self.pad as i64; 4]),
            ];
            cx.push("MaxPool", &[&x], &[&y], attributes);
        }
        Ok(())
    }
}

impl Graph {
    /// MaxPool2d of `x` (`[c, h, w]`) with a `k` x `k` window.
    pub fn max_pool2d(&mut self, name: &str, x: TensorId, k: usize, stride: usize, pad: usize) -> Result<TensorId> {
        let [c, h, w] = self.image_shape(name, x)?;
        if k == 0 || stride == 0 || 2 * pad > k || h + 2 * pad < k || w + 2 * pad < k {
            return Err(Error::invalid(format!(
                "{name}: a {k}x{k} max-pool, stride {stride}, padding {pad} of {h}x{w}"
            )));
        }
        let layer = Pool { batch: self.batch, c, h, w, k, stride, pad };
        let (oh, ow) = layer.geom(1).out();
        Ok(self.push(name, layer, vec![x], vec![c, oh, ow]))
    }

    /// Global average pooling of `x` (`[c, h, w]`) to `[c]`.
    pub fn global_avg_pool(&mut self, name: &str, x: TensorId) -> Result<TensorId> {
        let [c, h, w] = self.image_shape(name, x)?;
        Ok(self.push(name, Pool { batch: self.batch, c, h, w, k: 0, stride: 1, pad: 0 }, vec![x], vec![c]))
    }
}
