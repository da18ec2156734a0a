//! Data the caller (or the input stage) writes before a step: images, labels, targets.

use crate::graph::{Backward, Forward, Graph, Layer, Macs, ParamId, TensorId};
use crate::ops::{Dest, Op, View};

#[derive(Debug)]
struct Input;

impl Layer for Input {
    fn forward(&self, _: &mut Forward<'_>) -> Vec<Op> {
        Vec::new()
    }
    fn backward(&self, _: &mut Backward<'_>, _: View, _: &[Option<Dest>]) -> Vec<Op> {
        Vec::new() // an input has no inputs; its gradient, if asked for, is the result
    }
    fn params(&self) -> Vec<ParamId> {
        Vec::new()
    }
    fn macs(&self, _: usize) -> Macs {
        Macs::default()
    }
}

impl Graph {
    pub fn input(&mut self, name: &str, shape: &[usize]) -> TensorId {
        self.push(name, Input, Vec::new(), shape.to_vec())
    }
}
