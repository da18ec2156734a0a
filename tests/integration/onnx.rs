//! Models in: ONNX files written elsewhere (by the `onnx` Python package in
//! `tests/fixtures/onnx/make.py`, PyTorch's and tf2onnx's layouts, and graphs built here node by
//! node) read as networks on every backend, predicting what tract, a pure-Rust ONNX runtime,
//! predicts from the same file; refusals that name the node; a fine-tuned import exported back
//! under its own names and units.

use std::path::{Path, PathBuf};

use autojoin::device::DeviceChoice;
use autojoin::models::Session;
use autojoin::onnx::{
    AttributeProto, GraphProto, ModelProto, NodeProto, OperatorSetIdProto, TensorProto, ValueInfoProto,
};
use autojoin::run::{AngleUnit, Contract};
use rand::{Rng, SeedableRng};
use tract_onnx::prelude::*;

use crate::fixtures::{autojoin, text};

const MEAN: [f32; 3] = [123.675, 116.28, 103.53];
const STD: [f32; 3] = [58.395, 57.12, 57.375];

fn fixture(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/onnx").join(name)
}

/// The Keras-style fixture's contract: 0-255 pixels normalised by ImageNet's statistics, radians.
fn keras_contract(path: &Path) -> Contract {
    Contract {
        path: Some(path.to_path_buf()),
        input_scale: 255.0,
        input_mean: MEAN.to_vec(),
        input_std: STD.to_vec(),
        angle_unit: AngleUnit::Radians,
        ..Contract::default()
    }
}

/// `n` frames (N x 3 x 66 x 200 in [0, 1]) from `seed`.
fn frames(seed: u64, n: usize) -> Vec<f32> {
    let mut rng = rand::rngs::StdRng::seed_from_u64(seed);
    (0..n * autojoin::frame::LEN).map(|_| rng.random::<f32>()).collect()
}

/// The model's input for `frames` under `contract`: scaled and normalised per channel, NHWC
/// where `nhwc`.
fn model_input(frames: &[f32], n: usize, contract: &Contract, nhwc: bool) -> Tensor {
    let [c, h, w] = autojoin::frame::SHAPE;
    let units = contract.units();
    let at = |i: usize, ch: usize, y: usize, x: usize| {
        (units.scale * frames[((i * c + ch) * h + y) * w + x] - units.mean[ch]) / units.std[ch]
    };
    if nhwc {
        tract_ndarray::Array4::from_shape_fn((n, h, w, c), |(i, y, x, ch)| at(i, ch, y, x)).into_tensor()
    } else {
        tract_ndarray::Array4::from_shape_fn((n, c, h, w), |(i, ch, y, x)| at(i, ch, y, x)).into_tensor()
    }
}

/// tract's output of the model in `bytes` on `input`, times the contract's gain (to the label unit).
fn tract_angles(bytes: &[u8], input: Tensor, gain: f32) -> Vec<f32> {
    let model = tract_onnx::onnx()
        .model_for_read(&mut std::io::Cursor::new(bytes))
        .unwrap()
        .with_input_fact(0, f32::fact(input.shape()).into())
        .unwrap()
        .into_optimized()
        .unwrap()
        .into_runnable()
        .unwrap();
    let out = model.run(tvec!(input.into())).unwrap();
    out[0].to_plain_array_view::<f32>().unwrap().iter().map(|v| v * gain).collect()
}

/// Our prediction of the model in `bytes` under `contract` on `frames`, on `device`.
fn our_angles(bytes: &[u8], contract: &Contract, frames: &[f32], n: usize, device: DeviceChoice) -> Vec<f32> {
    let backbone = contract.read(bytes, Path::new("model.onnx")).unwrap().load();
    let net = backbone.inference_net(n, false, false).unwrap();
    let angle = net.tensors.angle;
    let values = backbone.imported().unwrap().unwrap().net.values(&net.graph.params).unwrap();
    let mut s = Session::new(device.open().unwrap(), net, 0, Default::default()).unwrap();
    s.set_parameters(&values).unwrap();
    s.set_images(frames, None).unwrap();
    s.evaluate().unwrap();
    s.read(angle).unwrap()
}

/// Ours on the reference, the native backend and the GPU agree with tract within 1e-4 (relative
/// to the angle's size, at least 1).
fn predicts_as_tract(what: &str, bytes: &[u8], contract: &Contract, nhwc: bool) {
    let (seed, n) = (11, 3);
    let x = frames(seed, n);
    let theirs = tract_angles(bytes, model_input(&x, n, contract, nhwc), contract.units().gain);
    for device in [DeviceChoice::Reference, DeviceChoice::Cpu, DeviceChoice::Gpu] {
        let ours = our_angles(bytes, contract, &x, n, device);
        assert_eq!(ours.len(), n);
        for (a, b) in ours.iter().zip(&theirs) {
            assert!(
                (a - b).abs() <= 1e-4 * b.abs().max(1.0),
                "{what} on {device:?} (seed {seed}): ours {ours:?}, tract {theirs:?}"
            );
        }
    }
}

#[test]
fn models_written_by_the_onnx_package_predict_as_tract_does() {
    let torch = fixture("torch-style.onnx");
    let bytes = std::fs::read(&torch).unwrap();
    predicts_as_tract("torch-style", &bytes, &Contract { path: Some(torch), ..Contract::default() }, false);
    let keras = fixture("keras-style.onnx");
    let bytes = std::fs::read(&keras).unwrap();
    predicts_as_tract("keras-style", &bytes, &keras_contract(&keras), true);
}

/// An ONNX graph built node by node: the image `x` (N x 3 x 66 x 200, or NHWC), random weights.
struct Builder {
    nodes: Vec<NodeProto>,
    initializers: Vec<TensorProto>,
    rng: rand::rngs::StdRng,
}

impl Builder {
    fn new(seed: u64) -> Builder {
        Builder { nodes: Vec::new(), initializers: Vec::new(), rng: rand::rngs::StdRng::seed_from_u64(seed) }
    }

    /// A weight of `dims`, uniform in ±1/sqrt(fan-in) (the first dimension is the fan-out).
    fn weight(&mut self, name: &str, dims: &[usize]) -> String {
        let len: usize = dims.iter().product();
        let bound = 1.0 / ((len / dims[0]).max(1) as f32).sqrt();
        let values: Vec<f32> = (0..len).map(|_| self.rng.random_range(-bound..bound)).collect();
        self.initializers.push(TensorProto::floats(name, dims, &values));
        name.to_string()
    }

    fn positive(&mut self, name: &str, len: usize) -> String {
        let values: Vec<f32> = (0..len).map(|_| self.rng.random_range(0.5..1.5)).collect();
        self.initializers.push(TensorProto::floats(name, &[len], &values));
        name.to_string()
    }

    fn node(&mut self, op: &str, inputs: &[&str], output: &str, attribute: Vec<AttributeProto>) -> String {
        let name = format!("n{}_{op}", self.nodes.len());
        let node = NodeProto {
            input: inputs.iter().map(|s| s.to_string()).collect(),
            output: vec![output.into()],
            name,
            op_type: op.into(),
            attribute,
            domain: String::new(),
        };
        self.nodes.push(node);
        output.to_string()
    }

    fn model(self, input_dims: &[usize], output: &str, opset: i64) -> Vec<u8> {
        let graph = GraphProto {
            node: self.nodes,
            name: "built".into(),
            initializer: self.initializers,
            input: vec![ValueInfoProto::batched_floats("x", "n", input_dims)],
            output: vec![ValueInfoProto::batched_floats(output, "n", &[1])],
        };
        let opset_import = vec![OperatorSetIdProto { domain: String::new(), version: opset }];
        ModelProto { ir_version: 8, graph: Some(graph), opset_import, ..Default::default() }.to_bytes()
    }
}

fn ints(name: &str, v: &[i64]) -> AttributeProto {
    AttributeProto::ints(name, v)
}

/// Conv with uneven pads and a stride, BatchNormalization of another epsilon, Elu, MaxPool with
/// padding, a bias-free Conv, Sigmoid, Identity, GlobalAveragePool, Flatten, Gemm with transB 0,
/// alpha and beta.
fn convolutions_and_pools() -> Vec<u8> {
    let mut b = Builder::new(1);
    let (w, bias) = (b.weight("w1", &[5, 3, 3, 3]), b.weight("b1", &[5]));
    let h = b.node(
        "Conv",
        &["x", &w, &bias],
        "c1",
        vec![ints("kernel_shape", &[3, 3]), ints("strides", &[2, 2]), ints("pads", &[1, 2, 0, 1])],
    );
    let (scale, shift, mean, var) =
        (b.positive("g", 5), b.weight("beta", &[5]), b.weight("mean", &[5]), b.positive("var", 5));
    let h = b.node(
        "BatchNormalization",
        &[&h, &scale, &shift, &mean, &var],
        "bn",
        vec![AttributeProto::float("epsilon", 1e-3)],
    );
    let h = b.node("Elu", &[&h], "elu", vec![AttributeProto::float("alpha", 1.0)]);
    let h = b.node(
        "MaxPool",
        &[&h],
        "pool",
        vec![ints("kernel_shape", &[3, 3]), ints("strides", &[2, 2]), ints("pads", &[1, 1, 1, 1])],
    );
    let w2 = b.weight("w2", &[6, 5, 3, 3]);
    let h = b.node("Conv", &[&h, &w2], "c2", vec![ints("kernel_shape", &[3, 3])]);
    let h = b.node("Sigmoid", &[&h], "sig", vec![]);
    let h = b.node("Identity", &[&h], "id", vec![]);
    let h = b.node("GlobalAveragePool", &[&h], "gap", vec![]);
    let h = b.node("Flatten", &[&h], "flat", vec![AttributeProto::int("axis", 1)]);
    let (w3, b3) = (b.weight("w3", &[6, 1]), b.weight("b3", &[1]));
    b.node("Gemm", &[&h, &w3, &b3], "y", vec![AttributeProto::float("alpha", 0.5), AttributeProto::float("beta", 2.0)]);
    b.model(&autojoin::frame::SHAPE, "y", 13)
}

/// Two convolutions added, Relu, LeakyRelu, Dropout, an AveragePool over the whole map, a Reshape to
/// `[0, -1]` from a Constant node, MatMul + Add, Tanh, Gemm with transB 1.
fn branches_and_reshapes() -> Vec<u8> {
    let mut b = Builder::new(2);
    let conv = vec![ints("kernel_shape", &[5, 5]), ints("strides", &[3, 3])];
    let (wa, ba, wb) = (b.weight("wa", &[4, 3, 5, 5]), b.weight("ba", &[4]), b.weight("wb", &[4, 3, 5, 5]));
    let a = b.node("Conv", &["x", &wa, &ba], "a", conv.clone());
    let a = b.node("Relu", &[&a], "relu", vec![]);
    let c = b.node("Conv", &["x", &wb], "c", conv);
    let h = b.node("Add", &[&a, &c], "sum", vec![]);
    let h = b.node("LeakyRelu", &[&h], "leaky", vec![AttributeProto::float("alpha", 0.2)]);
    let h = b.node("Dropout", &[&h], "drop", vec![]);
    // (66 - 5) / 3 + 1 = 21 rows, (200 - 5) / 3 + 1 = 66 columns.
    let h = b.node("AveragePool", &[&h], "avg", vec![ints("kernel_shape", &[21, 66])]);
    let shape = TensorProto::int64s("shape", &[0, -1]);
    b.nodes.push(NodeProto {
        output: vec!["shape".into()],
        name: "shape_const".into(),
        op_type: "Constant".into(),
        attribute: vec![AttributeProto { name: "value".into(), t: Some(shape), r#type: 4, ..Default::default() }],
        ..Default::default()
    });
    let h = b.node("Reshape", &[&h, "shape"], "flat", vec![]);
    let (wm, bm) = (b.weight("wm", &[4, 3]), b.weight("bm", &[3]));
    let h = b.node("MatMul", &[&h, &wm], "mm", vec![]);
    let h = b.node("Add", &[&h, &bm], "fc", vec![]);
    let h = b.node("Tanh", &[&h], "tanh", vec![]);
    let (wg, bg) = (b.weight("wg", &[1, 3]), b.weight("bg", &[1]));
    b.node("Gemm", &[&h, &wg, &bg], "y", vec![AttributeProto::int("transB", 1)]);
    b.model(&autojoin::frame::SHAPE, "y", 17)
}

/// An NHWC input through a Transpose, Conv, Elu, Flatten, Gemm.
fn nhwc() -> Vec<u8> {
    let mut b = Builder::new(3);
    let h = b.node("Transpose", &["x"], "nchw", vec![ints("perm", &[0, 3, 1, 2])]);
    let (w, bias) = (b.weight("w", &[2, 3, 5, 5]), b.weight("b", &[2]));
    let h = b.node("Conv", &[&h, &w, &bias], "c", vec![ints("kernel_shape", &[5, 5]), ints("strides", &[4, 4])]);
    let h = b.node("Elu", &[&h], "elu", vec![]);
    let h = b.node("Flatten", &[&h], "flat", vec![]);
    // (66 - 5) / 4 + 1 = 16 rows, (200 - 5) / 4 + 1 = 49 columns.
    let (wg, bg) = (b.weight("wg", &[1, 2 * 16 * 49]), b.weight("bg", &[1]));
    b.node("Gemm", &[&h, &wg, &bg], "y", vec![AttributeProto::int("transB", 1)]);
    let [c, h, w] = autojoin::frame::SHAPE;
    b.model(&[h, w, c], "y", 11)
}

#[test]
fn every_op_read_predicts_as_tract_does() {
    let plain = Contract::default();
    predicts_as_tract("convolutions and pools", &convolutions_and_pools(), &plain, false);
    predicts_as_tract("branches and reshapes", &branches_and_reshapes(), &plain, false);
    // The input's units and the output's fold into the weights of the first and last layers.
    let units = Contract { angle_unit: AngleUnit::WheelDegrees, ..keras_contract(Path::new("nhwc.onnx")) };
    predicts_as_tract("an NHWC input in 0-255, normalised", &nhwc(), &units, true);
    let normalised = Contract { angle_unit: AngleUnit::Normalised, angle_max: Some(25.0), ..plain };
    predicts_as_tract("an output in [-1, 1] of 25 degrees", &convolutions_and_pools(), &normalised, false);
}

/// What `eval --model onnx:PATH` says of `bytes`, which it must refuse.
fn refusal(bytes: &[u8], name: &str, extra: &[&str]) -> String {
    let dir = std::env::temp_dir().join(format!("autojoin-onnx-refused-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join(format!("{name}.onnx"));
    std::fs::write(&path, bytes).unwrap();
    let model = format!("onnx:{}", path.display());
    let import_to = dir.join("run");
    let mut args = vec!["eval", "--model", &model, "--import-to", import_to.to_str().unwrap(), "--suite", "clean"];
    args.extend(extra);
    let out = autojoin(&args, &[]);
    assert!(!out.status.success(), "{}", text(&out));
    assert!(!import_to.exists(), "a refused import leaves no run folder");
    text(&out)
}

#[test]
fn a_model_that_cannot_be_read_is_refused_naming_the_node_and_what_is_read() {
    let mut b = Builder::new(4);
    let (w, bias) = (b.weight("w", &[2, 3, 5, 5]), b.weight("b", &[2]));
    let h = b.node("Conv", &["x", &w, &bias], "c", vec![ints("kernel_shape", &[5, 5]), ints("strides", &[4, 4])]);
    let h = b.node("Concat", &[&h, &h], "both", vec![AttributeProto::int("axis", 1)]);
    let h = b.node("Flatten", &[&h], "flat", vec![]);
    let (wg, bg) = (b.weight("wg", &[1, 4 * 16 * 49]), b.weight("bg", &[1]));
    b.node("Gemm", &[&h, &wg, &bg], "y", vec![AttributeProto::int("transB", 1)]);
    let said = refusal(&b.model(&autojoin::frame::SHAPE, "y", 13), "concat", &[]);
    assert!(
        said.contains("n1_Concat") && said.contains("op type Concat") && said.contains("Conv, Gemm, MatMul"),
        "{said}"
    );
    // Another opset, another input size, a contract that cannot fold, a flag without a model.
    let said = refusal(
        &{
            let mut b = Builder::new(5);
            let (w, bias) = (b.weight("w", &[1, 3 * 66 * 200]), b.weight("b", &[1]));
            let h = b.node("Flatten", &["x"], "flat", vec![]);
            b.node("Gemm", &[&h, &w, &bias], "y", vec![AttributeProto::int("transB", 1)]);
            b.model(&autojoin::frame::SHAPE, "y", 5)
        },
        "opset",
        &[],
    );
    assert!(said.contains("operator set 5") && said.contains("7 to 21"), "{said}");
    let mut small = Builder::new(6);
    let (w, bias) = (small.weight("w", &[2, 3, 5, 5]), small.weight("b", &[2]));
    let h = small.node("Conv", &["x", &w, &bias], "c", vec![ints("kernel_shape", &[5, 5])]);
    let h = small.node("Flatten", &[&h], "flat", vec![]);
    let (wg, bg) = (small.weight("wg", &[1, 2 * 60 * 60]), small.weight("bg", &[1]));
    small.node("Gemm", &[&h, &wg, &bg], "y", vec![AttributeProto::int("transB", 1)]);
    let said = refusal(&small.model(&[3, 64, 64], "y", 13), "small", &[]);
    assert!(said.contains("input x is [?, 3, 64, 64]") && said.contains("3 x 66 x 200"), "{said}");
    let said = refusal(&convolutions_and_pools(), "padded", &["--input-scale", "255"]);
    assert!(said.contains("without padding") && said.contains("n0_Conv"), "{said}");
    let said = refusal(&branches_and_reshapes(), "two-readers", &["--input-std", "0.5"]);
    assert!(said.contains("2 nodes read it"), "{said}");
    let said = refusal(&nhwc(), "unit", &["--angle-unit", "normalised"]);
    assert!(said.contains("--angle-max"), "{said}");
    let out = autojoin(&["eval", "--run", "runs/none", "--input-scale", "255"], &[]);
    assert!(!out.status.success() && text(&out).contains("--model onnx:PATH"), "{}", text(&out));
}

/// The Keras-style model imported, fine-tuned with AutoJoin at a learning rate too small to move
/// it, exported: the export has the model's own input and output (names, NHWC, units) and is
/// the same function as the file it started from; a second import of the export predicts what
/// the run does. An import into a folder holding another run is refused.
#[test]
fn a_fine_tuned_import_exports_back_under_its_own_names_and_units() {
    let dir = std::env::temp_dir().join(format!("autojoin-onnx-fine-tune-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    let keras = fixture("keras-style.onnx");
    let model = format!("onnx:{}", keras.display());
    let run = dir.join("run");
    let contract = [
        "--input-scale",
        "255",
        "--input-mean",
        "123.675,116.28,103.53",
        "--input-std",
        "58.395,57.12,57.375",
        "--angle-unit",
        "radians",
    ];
    let mut args = vec![
        "train",
        "--method",
        "autojoin",
        "--init-from",
        &model,
        "--data",
        "synthetic:24",
        "--batch-size",
        "4",
        "--epochs",
        "1",
        "--lr",
        "1e-12",
        "--no-eval",
        "--out",
        run.to_str().unwrap(),
    ];
    args.extend(contract);
    let trained = autojoin(&args, &[]);
    assert!(trained.status.success(), "{}", text(&trained));
    assert!(run.join("source.onnx").exists() && run.join("model.safetensors").exists());
    let out = dir.join("exported.onnx");
    let exported = autojoin(&["export", "--run", run.to_str().unwrap(), "--out", out.to_str().unwrap()], &[]);
    assert!(exported.status.success(), "{}", text(&exported));
    let proto = tract_onnx::onnx().proto_model_for_path(&out).unwrap();
    let graph = proto.graph.as_ref().unwrap();
    assert_eq!((graph.input[0].name.as_str(), graph.output[0].name.as_str()), ("input_1", "dense_out"));
    let c = keras_contract(&keras);
    let (n, x) = (2, frames(5, 2));
    let input = || model_input(&x, n, &c, true);
    let original = tract_angles(&std::fs::read(&keras).unwrap(), input(), 1.0);
    let back = tract_angles(&std::fs::read(&out).unwrap(), input(), 1.0);
    for (a, b) in original.iter().zip(&back) {
        assert!((a - b).abs() <= 1e-4 * a.abs().max(1.0), "original {original:?}, exported {back:?}");
    }
    // The export read back predicts what the run's model does.
    let again = our_angles(&std::fs::read(&out).unwrap(), &c, &x, n, DeviceChoice::Cpu);
    let session = autojoin::eval::load_model(&run, n, DeviceChoice::Cpu).unwrap();
    let mut session = session;
    session.set_images(&x, None).unwrap();
    session.evaluate().unwrap();
    let predicted = session.read(session.net.angle).unwrap();
    for (a, b) in again.iter().zip(&predicted) {
        assert!((a - b).abs() <= 1e-4 * b.abs().max(1.0), "re-imported {again:?}, the run {predicted:?}");
    }
    // VisualBackProp follows the imported convolutions.
    let figure = dir.join("explained");
    let sample = Path::new(env!("CARGO_MANIFEST_DIR")).join("assets/sample-frame.jpg");
    let import_to = dir.join("imported");
    let mut args = vec!["explain", "--run", run.to_str().unwrap(), "--model", &model];
    args.extend(["--import-to", import_to.to_str().unwrap()]);
    args.extend(contract);
    args.extend([sample.to_str().unwrap(), "--out", figure.to_str().unwrap()]);
    let explained = autojoin(&args, &[]);
    assert!(explained.status.success(), "{}", text(&explained));
    let made = figure.join("sample-frame.png").exists() && import_to.join("source.onnx").exists();
    assert!(made, "{}", text(&explained));
    // An import over the fine-tuned run is refused, the run untouched.
    let config = std::fs::read(run.join("config.json")).unwrap();
    let mut args = vec!["eval", "--model", &model, "--import-to", run.to_str().unwrap()];
    args.extend(contract);
    let refused = autojoin(&args, &[]);
    assert!(!refused.status.success() && text(&refused).contains("holds another run"), "{}", text(&refused));
    assert_eq!(std::fs::read(run.join("config.json")).unwrap(), config);
}
