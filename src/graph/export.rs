//! A network as an ONNX graph, for inference: each layer kind says what it is in ONNX, in its
//! own file ([`Layer::export`]); this walks the nodes an output needs and names their tensors.
//! Tensors keep a symbolic batch axis first; parameters become initializers under PyTorch's
//! names.

use std::collections::HashMap;

use super::{Graph, ParamId, TensorId};
use crate::error::{Error, Result};
use crate::onnx::{AttributeProto, GraphProto, NodeProto, TensorProto, ValueInfoProto};

/// The ONNX graph being made.
struct Exporter<'a> {
    graph: &'a Graph,
    values: &'a [f32],
    nodes: Vec<NodeProto>,
    initializers: Vec<TensorProto>,
}

/// What a layer's [`Layer::export`](crate::graph::Layer::export) works with: its node's tensors by their ONNX names, its
/// parameters, and the graph to add ONNX nodes to.
pub struct ExportNode<'a, 'g> {
    name: String,
    inputs: Vec<String>,
    input_shapes: Vec<Vec<usize>>,
    output: String,
    output_shape: Vec<usize>,
    ex: &'a mut Exporter<'g>,
}

impl ExportNode<'_, '_> {
    /// The node's name (as its parameters are named).
    pub fn name(&self) -> &str {
        &self.name
    }
    pub fn input(&self, i: usize) -> &str {
        &self.inputs[i]
    }
    /// Input `i`'s per-sample shape.
    pub fn input_shape(&self, i: usize) -> &[usize] {
        &self.input_shapes[i]
    }
    pub fn output(&self) -> &str {
        &self.output
    }
    pub fn output_shape(&self) -> &[usize] {
        &self.output_shape
    }

    /// A name for a tensor of this node's own.
    pub fn temporary(&self, what: &str) -> String {
        format!("{}.{what}", self.output)
    }

    /// Parameter `id` as an initializer under its own name (PyTorch's), returning the name.
    pub fn param(&mut self, id: ParamId) -> String {
        let p = self.ex.graph.params.get(id);
        let values = &self.ex.values[p.offset..p.offset + p.len];
        if !self.ex.initializers.iter().any(|t| t.name == p.name) {
            self.ex.initializers.push(TensorProto::floats(&p.name, &p.shape, values));
        }
        p.name.clone()
    }

    /// A constant of this node's own, as an initializer, returning its name.
    pub fn constant(&mut self, tensor: TensorProto) -> String {
        let name = tensor.name.clone();
        self.ex.initializers.push(tensor);
        name
    }

    /// Add the ONNX node `op_type` from `inputs` to `outputs`.
    pub fn push(&mut self, op_type: &str, inputs: &[&str], outputs: &[&str], attribute: Vec<AttributeProto>) {
        self.ex.nodes.push(NodeProto {
            input: inputs.iter().map(|s| s.to_string()).collect(),
            output: outputs.iter().map(|s| s.to_string()).collect(),
            name: format!("{}#{}", outputs[0], self.ex.nodes.len()),
            op_type: op_type.into(),
            attribute,
            domain: String::new(),
        });
    }
}

impl Graph {
    /// The nodes that compute `outputs` from `inputs`, with the parameters `values` (laid out
    /// as [`super::ParamSet`] does), as an ONNX graph whose inputs and outputs are named as
    /// given. A layer kind that has no ONNX form (a loss, a layer that only trains) is refused
    /// by name.
    pub fn export(
        &self,
        values: &[f32],
        inputs: &[(TensorId, &str)],
        outputs: &[(TensorId, &str)],
    ) -> Result<GraphProto> {
        let needed = self.nodes_for(outputs, inputs);
        let mut names: HashMap<usize, String> = inputs.iter().map(|(t, name)| (t.0, name.to_string())).collect();
        let mut ex = Exporter { graph: self, values, nodes: Vec::new(), initializers: Vec::new() };
        for &index in &needed {
            let node = &self.nodes[index];
            let name = match outputs.iter().find(|(t, _)| *t == node.output) {
                Some((_, output_name)) => output_name.to_string(),
                None => format!("{}:{}", node.name, node.output.0),
            };
            let inputs = node
                .inputs
                .iter()
                .map(|t| {
                    names
                        .get(&t.0)
                        .cloned()
                        .ok_or_else(|| Error::invalid(format!("{}: an input was not computed", node.name)))
                })
                .collect::<Result<Vec<_>>>()?;
            let input_shapes = node.inputs.iter().map(|&t| self.shape(t).to_vec()).collect();
            let output_shape = self.shape(node.output).to_vec();
            let mut cx = ExportNode {
                name: node.name.clone(),
                inputs,
                input_shapes,
                output: name.clone(),
                output_shape,
                ex: &mut ex,
            };
            node.layer.export(&mut cx)?;
            names.insert(node.output.0, name);
        }
        let sample = |t: TensorId| self.shape(t).to_vec();
        Ok(GraphProto {
            node: ex.nodes,
            name: "autojoin".into(),
            initializer: ex.initializers,
            input: inputs.iter().map(|&(t, name)| ValueInfoProto::batched_floats(name, "batch", &sample(t))).collect(),
            output: outputs
                .iter()
                .map(|&(t, name)| ValueInfoProto::batched_floats(name, "batch", &sample(t)))
                .collect(),
        })
    }

    /// The nodes (in graph order) `outputs` need, looking no further up than `inputs`.
    fn nodes_for(&self, outputs: &[(TensorId, &str)], inputs: &[(TensorId, &str)]) -> Vec<usize> {
        let mut needed = vec![false; self.tensors.len()];
        for (output, _) in outputs {
            needed[output.0] = true;
        }
        let mut nodes = Vec::new();
        for (index, node) in self.nodes.iter().enumerate().rev() {
            if needed[node.output.0] && inputs.iter().all(|(t, _)| node.output != *t) {
                nodes.push(index);
                for t in &node.inputs {
                    needed[t.0] = true;
                }
            }
        }
        nodes.reverse();
        nodes
    }
}
