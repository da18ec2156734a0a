//! Where VisualBackProp reads each backbone: its feature maps from the frame up, each with the
//! window through which the layers before it shrank the map below (the first: the frame). For
//! PilotNet the five convolutions' activations (Bojarski et al.'s own use); for ResNet-50 the
//! stem's activation and the four stages' outputs.

use super::resnet::ResNetShape;
use super::{Backbone, PILOTNET_CONVS};
use crate::error::{Error, Result};
use crate::graph::{Graph, TensorId};
use crate::ops::saliency::vbp::Window;

/// One feature map VisualBackProp averages, `[channels, height, width]` per sample.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Tap {
    pub tensor: TensorId,
    pub window: Window,
}

fn square(kernel: usize, stride: usize, padding: usize) -> Window {
    Window { kernel: [kernel; 2], stride: [stride; 2], padding: [padding; 2] }
}

impl Backbone {
    /// The maps VisualBackProp reads in `g` (this backbone's network), shallowest first.
    pub fn saliency_taps(self, g: &Graph) -> Result<Vec<Tap>> {
        match self {
            Backbone::PilotNet | Backbone::PilotNetBn => PILOTNET_CONVS
                .iter()
                .map(|&(name, _, kernel, stride)| {
                    Ok(Tap { tensor: activation_after(g, name)?, window: square(kernel, stride, 0) })
                })
                .collect(),
            Backbone::ResNet(shape) => resnet_taps(g, shape),
            Backbone::Onnx(_) => imported_taps(g, self),
        }
    }
}

/// The stem (7x7 stride 2, padding 3) and each stage's last block; stage 1 follows the 3x3
/// stride-2 max-pool, stages 2-4 their first block's 3x3 stride-2 convolution (the 1x1
/// downsample beside it shrinks the same way).
fn resnet_taps(g: &Graph, shape: ResNetShape) -> Result<Vec<Tap>> {
    let mut taps = vec![Tap { tensor: activation_after(g, "conv1")?, window: square(7, 2, 3) }];
    for (stage, blocks) in shape.blocks.iter().enumerate() {
        let tensor = activation_after(g, &format!("layer{}.{}.add", stage + 1, blocks - 1))?;
        taps.push(Tap { tensor, window: square(3, 2, 1) });
    }
    Ok(taps)
}

/// The first activation after each convolution below an imported model's encoder output, with
/// the convolution's window.
fn imported_taps(g: &Graph, backbone: Backbone) -> Result<Vec<Tap>> {
    let imported = backbone.imported()?.ok_or_else(|| Error::invalid("not an imported model"))?;
    let mut taps = Vec::new();
    for conv in imported.net.convolutions()? {
        let [top, bottom, left, right] = conv.pad;
        if top != bottom || left != right {
            return Err(Error::invalid(format!("VisualBackProp: {} pads unevenly", conv.layer)));
        }
        let window = Window { kernel: conv.kernel, stride: [conv.stride; 2], padding: [top, left] };
        taps.push(Tap { tensor: activation_after(g, &conv.layer)?, window });
    }
    Ok(taps)
}

/// The output of the first activation after the node called `name`.
fn activation_after(g: &Graph, name: &str) -> Result<TensorId> {
    let at = g.nodes.iter().position(|n| n.name == name);
    at.and_then(|at| g.nodes[at..].iter().find(|n| n.layer.activation().is_some()))
        .map(|n| n.output)
        .ok_or_else(|| Error::invalid(format!("VisualBackProp: no activation after a layer {name:?} in this network")))
}
