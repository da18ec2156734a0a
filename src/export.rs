//! A run's model leaving autojoin, for deployment: ONNX (`autojoin export`). The network is
//! evaluation builds (encoder and head, BatchNorm with its running statistics), from the run's
//! best weights, checked whole; its input `image` is N x 3 x 66 x 200 RGB in [0, 1] with a
//! dynamic batch axis, its output `steering_wheel_degrees` N x 1, the unit `predict` reports,
//! and for a model with a throttle output `throttle` N x 1 beside it (and, where its throttle
//! head takes the speed, a second input `speed` N x 1).

use std::path::Path;

use crate::error::{Error, Result};
use crate::named::Named;
use crate::onnx::{AttributeProto, ModelProto, OperatorSetIdProto, StringStringEntryProto, TensorProto};
use crate::run::RunDir;

/// The exported model's input and output names.
pub const INPUT: &str = "image";
pub const OUTPUT: &str = "steering_wheel_degrees";
pub const THROTTLE_OUTPUT: &str = "throttle";
pub const SPEED_INPUT: &str = "speed";

/// What an export wrote.
#[derive(Clone, Debug)]
pub struct Exported {
    pub nodes: usize,
    /// What the model reads and writes, as its metadata says (`name: shape and unit`).
    pub input: String,
    pub output: String,
    /// Whether the model has the throttle output beside steering.
    pub throttle: bool,
    /// Whether it takes the speed as a second input.
    pub speed: bool,
    pub parameters: usize,
    pub bytes: usize,
}

/// Write `run`'s best model to `out` as ONNX. An existing `out` is refused unless `replace`, and
/// an output path that is one of the run's own files is refused always.
pub fn onnx(run: &Path, out: &Path, replace: bool) -> Result<Exported> {
    let dir = RunDir::new(run);
    let inputs: Vec<std::path::PathBuf> = crate::run::RUN_FILES.iter().map(|f| dir.file(f)).collect();
    crate::fsutil::check_not_an_input(out, &inputs.iter().map(|p| p.as_path()).collect::<Vec<_>>())?;
    crate::fsutil::check_replaceable(out, replace)?;
    if out.extension().is_none_or(|e| e != "onnx") {
        return Err(Error::setting("--out", format!("{}: an ONNX model's file name ends in .onnx", out.display())));
    }
    let settings = dir.settings()?;
    let net = settings.inference_net(1)?;
    let weights = dir.load_model(&net.graph.params)?;
    if let Some(imported) = settings.backbone().imported()? {
        return imported_model(&settings, &imported, &net, &weights, out);
    }
    let mut outputs = vec![(net.tensors.angle, "angle")];
    outputs.extend(net.tensors.throttle.map(|t| (t, THROTTLE_OUTPUT)));
    let mut inputs = vec![(net.tensors.image, INPUT)];
    inputs.extend(net.tensors.speed.map(|t| (t, SPEED_INPUT)));
    let mut graph = net.graph.export(&weights, &inputs, &outputs)?;
    // The label unit to steering-wheel degrees, as `predict` reports them.
    let ratio = "steering_ratio";
    graph.initializer.push(TensorProto::floats(ratio, &[], &[crate::data::STEERING_RATIO]));
    graph.node.push(crate::onnx::NodeProto {
        input: vec!["angle".into(), ratio.into()],
        output: vec![OUTPUT.into()],
        name: "to_wheel_degrees".into(),
        op_type: "Mul".into(),
        attribute: Vec::<AttributeProto>::new(),
        domain: String::new(),
    });
    graph.output[0] = crate::onnx::ValueInfoProto::batched_floats(OUTPUT, "batch", &[1]);
    let config: serde_json::Value = dir.read_config()?;
    let mut metadata: Vec<(String, String)> =
        ["method", "model", "backbone", "data", "epochs", "batch_size", "lr", "seed", "version"]
            .iter()
            .filter_map(|k| config.get(*k).map(|v| (k.to_string(), v.as_str().map_or(v.to_string(), String::from))))
            .collect();
    let cut = match settings.load.crop {
        Some(crop) => {
            metadata.push(("crop".into(), crop.to_string()));
            format!("cut by {crop} pixels (top, bottom[, left, right]) of the recorded frame, then resized to 200 x 66")
        }
        None => "resized to 200 x 66 whole".to_string(),
    };
    metadata.push(("input".into(), format!("{INPUT}: N x 3 x 66 x 200 RGB in [0, 1] (frames {cut})")));
    metadata.push(("output".into(), format!("{OUTPUT}: N x 1, steering-wheel degrees (the label x 15.06)")));
    if net.tensors.throttle.is_some() {
        metadata.push(("throttle".into(), format!("{THROTTLE_OUTPUT}: N x 1, the throttle in the recording's unit")));
    }
    if net.tensors.speed.is_some() {
        let scale = crate::models::SPEED_SCALE;
        metadata.push(("speed".into(), format!("{SPEED_INPUT}: N x 1, the recorded speed (mph) divided by {scale}")));
    }
    let doc = format!("{} {} trained by autojoin", settings.method, settings.model.name());
    write_model(graph, metadata, doc, &net, out)
}

/// The model file of `graph` with `metadata`, written to `out`.
fn write_model(
    graph: crate::onnx::GraphProto,
    metadata: Vec<(String, String)>,
    doc_string: String,
    net: &crate::models::Net,
    out: &Path,
) -> Result<Exported> {
    let (nodes, parameters) = (graph.node.len(), net.graph.params.total());
    let model = ModelProto {
        ir_version: crate::onnx::IR_VERSION,
        producer_name: "autojoin".into(),
        producer_version: env!("CARGO_PKG_VERSION").into(),
        doc_string,
        graph: Some(graph),
        opset_import: vec![OperatorSetIdProto { domain: String::new(), version: crate::onnx::OPSET }],
        metadata_props: metadata.into_iter().map(|(key, value)| StringStringEntryProto { key, value }).collect(),
    };
    let bytes = model.to_bytes();
    crate::fsutil::remove_killed_temporaries(out)?;
    crate::fsutil::write_atomic(out, &bytes)?;
    let (throttle, speed) = (net.tensors.throttle.is_some(), net.tensors.speed.is_some());
    let said =
        |key: &str| model.metadata_props.iter().find(|p| p.key == key).map_or(String::new(), |p| p.value.clone());
    let (input, output) = (said("input"), said("output"));
    Ok(Exported { nodes, input, output, throttle, speed, parameters, bytes: bytes.len() })
}

/// A model that came from an ONNX file, back out in its own units: its input and output under
/// their original names, read and written as the contract says (the scale, normalisation and
/// angle unit taken back out of the weights; an NHWC input through a Transpose again).
fn imported_model(
    settings: &crate::run::RunSettings,
    imported: &crate::models::Imported,
    net: &crate::models::Net,
    weights: &[f32],
    out: &Path,
) -> Result<Exported> {
    let mut own = imported.net.clone();
    own.set_values(&net.graph.params, weights);
    own.fold(&imported.units, true)?;
    let values = own.values(&net.graph.params)?;
    let input = if own.nhwc { format!("{}.nchw", own.input) } else { own.input.clone() };
    let mut graph = net.graph.export(&values, &[(net.tensors.image, &input)], &[(net.tensors.angle, &own.output)])?;
    if own.nhwc {
        let [c, h, w] = crate::frame::SHAPE;
        graph.node.insert(
            0,
            crate::onnx::NodeProto {
                input: vec![own.input.clone()],
                output: vec![input.clone()],
                name: "to_nchw".into(),
                op_type: "Transpose".into(),
                attribute: vec![AttributeProto::ints("perm", &[0, 3, 1, 2])],
                domain: String::new(),
            },
        );
        graph.input[0] = crate::onnx::ValueInfoProto::batched_floats(&own.input, "batch", &[h, w, c]);
    }
    let contract = &settings.onnx;
    let unit = crate::named::Named::name(contract.angle_unit);
    let metadata = vec![
        ("method".to_string(), settings.method.clone()),
        ("source".to_string(), contract.path.as_ref().map_or("?".into(), |p| p.display().to_string())),
        (
            "input".to_string(),
            format!(
                "{}: ({} x - {:?}) / {:?} of RGB x in [0, 1]{}",
                own.input,
                contract.input_scale,
                contract.input_mean,
                contract.input_std,
                if own.nhwc { ", N x 66 x 200 x 3" } else { ", N x 3 x 66 x 200" }
            ),
        ),
        ("output".to_string(), format!("{}: the steering angle in {unit}", own.output)),
    ];
    let doc = format!("{} model from {} trained by autojoin", settings.method, metadata[1].1);
    write_model(graph, metadata, doc, net, out)
}
