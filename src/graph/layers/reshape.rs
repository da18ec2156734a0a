//! Same memory, new shape (flatten, unflatten): no ops either way. Also what an activation node
//! becomes once its producer applies it (see `Graph::fuse_activations`).

use std::sync::Arc;

use crate::error::{Error, Result};
use crate::graph::{Backward, Forward, Graph, Layer, Macs, ParamId, TensorId};
use crate::ops::{Dest, Op, View};

#[derive(Debug)]
struct Reshape;

impl Layer for Reshape {
    fn forward(&self, _: &mut Forward<'_>) -> Vec<Op> {
        Vec::new()
    }
    fn backward(&self, _: &mut Backward<'_>, _: View, _: &[Option<Dest>]) -> Vec<Op> {
        Vec::new() // the input's gradient is the output's, in the same buffer
    }
    fn params(&self) -> Vec<ParamId> {
        Vec::new()
    }
    fn macs(&self, _: usize) -> Macs {
        Macs::default()
    }
    fn aliases_input(&self) -> bool {
        true
    }
    /// ONNX `Reshape` to the batch (kept) and this node's per-sample shape.
    fn export(&self, cx: &mut crate::graph::ExportNode<'_, '_>) -> Result<()> {
        let mut shape = vec![-1i64];
        shape.extend(cx.output_shape().iter().map(|&d| d as i64));
        let name = cx.temporary("shape");
        let shape = cx.constant(crate::onnx::TensorProto::int64s(&name, &shape));
        let (x, y) = (cx.input(0).to_string(), cx.output().to_string());
        cx.push("Reshape", &[&x, &shape], &[&y], Vec::new());
        Ok(())
    }
}

/// The node that replaces an activation fused into its producer: the same memory, no ops.
pub(crate) fn fused_away() -> Arc<dyn Layer> {
    Arc::new(Reshape)
}

impl Graph {
    pub fn reshape(&mut self, x: TensorId, shape: &[usize]) -> Result<TensorId> {
        if shape.iter().product::<usize>() != self.sample_len(x) {
            return Err(Error::invalid(format!("cannot reshape {:?} to {shape:?}", self.shape(x))));
        }
        Ok(self.push("reshape", Reshape, vec![x], shape.to_vec()))
    }
}
