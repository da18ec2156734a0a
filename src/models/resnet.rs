//! ResNet-50 as torchvision builds it (the paper's second backbone), with the AutoJoin decoder:
//! a 7x7 stride-2 stem (no bias) + BN + ReLU + 3x3 stride-2 max-pool, bottleneck stages
//! [3, 4, 6, 3] of widths 64/128/256/512 (expansion 4, stride on the 3x3 conv, a 1x1 conv + BN
//! downsample on each stage's first block), global average pooling to z in R^2048. Names are
//! torchvision's `resnet50` state dict's. On 3x66x200 the maps are 33x100 after the stem,
//! 17x50 after the pool and stage 1, then 9x25, 5x13, 3x7, and 1x1 after pooling. AugMax trains
//! it with DuBIN (its `Bottleneck_DuBIN` layout): an InstanceNorm on half the channels of bn1 in
//! every block of stages 1-3, and every normalisation a DualBN.

use crate::error::Result;
use crate::graph::{Bias, Graph, Route, TensorId};
use crate::ops::nn::activation::Kind;

/// A ResNet's base width, blocks per stage and normalisation.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ResNetShape {
    pub base: usize,
    pub blocks: [usize; 4],
    pub norm: ResNetNorm,
}

/// How a ResNet normalises.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ResNetNorm {
    /// torchvision's BatchNorm2d.
    Batch,
    /// AugMax's DuBIN, its DualBNs routed so.
    DuBin(Route),
}

/// torchvision's resnet50.
pub const RESNET50: ResNetShape = ResNetShape { base: 64, blocks: [3, 4, 6, 3], norm: ResNetNorm::Batch };
/// ResNet-50 in AugMax's DuBIN layout, as evaluated (every sample through the main BatchNorms).
pub const RESNET50_DUBIN: ResNetShape = ResNetShape { norm: ResNetNorm::DuBin(crate::graph::Route::MAIN), ..RESNET50 };
/// Stages (0-based) whose blocks' bn1 is a DuBIN (IBN-a's layout).
const INSTANCE_STAGES: std::ops::Range<usize> = 0..3;
/// Bottleneck expansion: a block's output has 4x its width.
const EXPANSION: usize = 4;

impl ResNetShape {
    /// This ResNet with DuBIN, routed by `route`.
    pub fn dubin(self, route: Route) -> ResNetShape {
        ResNetShape { norm: ResNetNorm::DuBin(route), ..self }
    }

    /// A normalisation of this ResNet's kind; `instance`: where DuBIN has an InstanceNorm.
    fn norm(self, g: &mut Graph, name: &str, h: TensorId, instance: bool) -> Result<TensorId> {
        match self.norm {
            ResNetNorm::Batch => g.batch_norm2d(name, h),
            ResNetNorm::DuBin(route) => g.dual_norm2d(name, h, instance, route),
        }
    }

    /// Width of z (2048 for ResNet-50).
    pub fn latent(&self) -> usize {
        self.base * 8 * EXPANSION
    }
}

/// The stem and stage 1 (below AdvBN's cut).
pub fn features(g: &mut Graph, x: TensorId, shape: ResNetShape) -> Result<TensorId> {
    let h = g.conv2d("conv1", x, shape.base, [7, 7], 2, [3; 4], Bias::No)?;
    let h = shape.norm(g, "bn1", h, false)?;
    let h = g.activation(Kind::Relu, h);
    let h = g.max_pool2d("maxpool", h, 3, 2, 1)?;
    stages(g, h, shape, 0..1, "")
}

/// Stages 2-4 and the pooling to z, BatchNorms named with `bn_suffix`.
pub fn after_cut(g: &mut Graph, f: TensorId, shape: ResNetShape, bn_suffix: &str) -> Result<TensorId> {
    let h = stages(g, f, shape, 1..4, bn_suffix)?;
    g.global_avg_pool("avgpool", h)
}

fn stages(
    g: &mut Graph,
    mut h: TensorId,
    shape: ResNetShape,
    range: std::ops::Range<usize>,
    bn_suffix: &str,
) -> Result<TensorId> {
    for stage in range {
        let planes = shape.base << stage;
        let mut inplanes = if stage == 0 { shape.base } else { planes * EXPANSION / 2 };
        for block in 0..shape.blocks[stage] {
            let stride = if stage > 0 && block == 0 { 2 } else { 1 };
            let name = format!("layer{}.{block}", stage + 1);
            let instance = INSTANCE_STAGES.contains(&stage);
            h = bottleneck(g, &name, h, Block { inplanes, planes, stride, instance, shape }, bn_suffix)?;
            inplanes = planes * EXPANSION;
        }
    }
    Ok(h)
}

/// A bottleneck block's widths and stride, and whether its bn1 is a DuBIN (with DuBIN).
struct Block {
    inplanes: usize,
    planes: usize,
    stride: usize,
    instance: bool,
    shape: ResNetShape,
}

/// 1x1 conv, BN, ReLU, 3x3 conv (the block's stride), BN, ReLU, 1x1 conv to 4 planes, BN, plus
/// the block's input (through a 1x1 conv + BN where the shape changes), ReLU.
fn bottleneck(g: &mut Graph, name: &str, x: TensorId, block: Block, bn_suffix: &str) -> Result<TensorId> {
    let Block { inplanes, planes, stride, instance, shape } = block;
    let bn =
        |g: &mut Graph, layer: &str, h, instance| shape.norm(g, &format!("{name}.{layer}{bn_suffix}"), h, instance);
    let h = g.conv2d(&format!("{name}.conv1"), x, planes, [1, 1], 1, [0; 4], Bias::No)?;
    let h = bn(g, "bn1", h, instance)?;
    let h = g.activation(Kind::Relu, h);
    let h = g.conv2d(&format!("{name}.conv2"), h, planes, [3, 3], stride, [1; 4], Bias::No)?;
    let h = bn(g, "bn2", h, false)?;
    let h = g.activation(Kind::Relu, h);
    let h = g.conv2d(&format!("{name}.conv3"), h, planes * EXPANSION, [1, 1], 1, [0; 4], Bias::No)?;
    let h = bn(g, "bn3", h, false)?;
    let identity = if stride != 1 || inplanes != planes * EXPANSION {
        let d = g.conv2d(&format!("{name}.downsample.0"), x, planes * EXPANSION, [1, 1], stride, [0; 4], Bias::No)?;
        bn(g, "downsample.1", d, false)?
    } else {
        x
    };
    let h = g.add(&format!("{name}.add"), h, identity)?;
    Ok(g.activation(Kind::Relu, h))
}

/// torchvision's `fc`: Linear 2048 -> 1.
pub fn head(g: &mut Graph, z: TensorId) -> TensorId {
    g.linear("fc", z, 1, Bias::Yes)
}

#[cfg(test)]
mod tests {
    use crate::models::{Model, Objective};

    /// The spatial sizes of the issue and torchvision's parameter count: 23,508,032 trained
    /// values in the encoder (conv and BN weights and biases, no fc), 2049 in fc; every BN has
    /// its running statistics and count as state.
    #[test]
    fn resnet50_has_torchvision_shapes_and_counts() {
        let net = Model::Resnet50.net(1, Objective::Regression, crate::ops::nn::loss::LossKind::L1, false).unwrap();
        let g = &net.graph;
        let shape_of = |name: &str| {
            let n = g.nodes.iter().find(|n| n.name == name).unwrap_or_else(|| panic!("no node {name}"));
            g.shape(n.output).to_vec()
        };
        assert_eq!(shape_of("bn1"), [64, 33, 100]);
        assert_eq!(shape_of("maxpool"), [64, 17, 50]);
        assert_eq!(shape_of("layer1.2.add"), [256, 17, 50]);
        assert_eq!(shape_of("layer2.3.add"), [512, 9, 25]);
        assert_eq!(shape_of("layer3.5.add"), [1024, 5, 13]);
        assert_eq!(shape_of("layer4.2.add"), [2048, 3, 7]);
        assert_eq!(shape_of("avgpool"), [2048]);
        let params = &g.params;
        let trained = |p: &&crate::graph::Param| p.trained && !p.name.starts_with("fc.");
        let encoder: usize = params.iter().map(|(_, p)| p).filter(trained).map(|p| p.len).sum();
        assert_eq!(encoder, 23_508_032);
        assert_eq!(params.trained_total(), 23_508_032 + 2049);
        for name in [
            "conv1.weight",
            "bn1.running_var",
            "bn1.num_batches_tracked",
            "layer1.0.downsample.0.weight",
            "layer4.2.bn3.bias",
        ] {
            assert!(params.by_name(name).is_some(), "{name}");
        }
        assert_eq!(params.by_name("bn1.num_batches_tracked").unwrap().shape, Vec::<usize>::new());
        assert!(params.by_name("layer1.1.downsample.0.weight").is_none());
    }
}
