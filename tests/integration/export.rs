//! Models out: `autojoin export` writes ONNX that a pure-Rust runtime (tract) loads and runs
//! with a batch of any size, predicting what `predict` does, for PilotNet and ResNet-50.

use std::path::Path;

use autojoin::device::DeviceChoice;
use tract_onnx::prelude::*;

use crate::fixtures::{autojoin, autojoin_pilotnet, resnet50, text};

/// Synthetic frames at the network's 200 x 66, as lossless PNG files, and as the network's
/// N x 3 x 66 x 200 input in [0, 1].
fn frames(dir: &Path, n: usize) -> (Vec<std::path::PathBuf>, Vec<f32>) {
    std::fs::create_dir_all(dir).unwrap();
    let (w, h) = (autojoin::frame::WIDTH, autojoin::frame::HEIGHT);
    let (pixels, _) = autojoin::data::synthetic::render_many(21, n, w, h);
    let paths: Vec<_> = (0..n)
        .map(|i| {
            let path = dir.join(format!("{i}.png"));
            autojoin::plot::save_rgb(&path, w, h, &pixels[i * w * h * 3..(i + 1) * w * h * 3]).unwrap();
            path
        })
        .collect();
    (paths, autojoin::frame::to_network(&pixels))
}

/// `export` of `run`, loaded by tract with the batch left open, run on `n` frames: within
/// `tolerance` wheel degrees of `predict` on the same frames (and, for a model with a throttle
/// output, its second output within `tolerance` of predict's throttle).
fn exports_as_predict(run: &Path, name: &str, n: usize, tolerance: f32) {
    let dir = std::env::temp_dir().join(format!("autojoin-export-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let out = dir.join("model.onnx");
    let (paths, input) = frames(&dir.join("frames"), n);
    let exported = autojoin(&["export", "--run", run.to_str().unwrap(), "--out", out.to_str().unwrap()], &[]);
    assert!(exported.status.success(), "{}", text(&exported));
    // A second export over the file is refused without --force.
    let again = autojoin(&["export", "--run", run.to_str().unwrap(), "--out", out.to_str().unwrap()], &[]);
    assert!(!again.status.success() && text(&again).contains("--force"), "{}", text(&again));

    let proto = tract_onnx::onnx().proto_model_for_path(&out).unwrap();
    let graph = proto.graph.as_ref().unwrap();
    let dims = |v: &tract_onnx::pb::ValueInfoProto| -> Vec<String> {
        let Some(tract_onnx::pb::type_proto::Value::TensorType(t)) = v.r#type.as_ref().and_then(|t| t.value.clone())
        else {
            panic!("{} is not a tensor", v.name)
        };
        t.shape.unwrap().dim.iter().map(|d| format!("{:?}", d.value)).collect()
    };
    assert_eq!((graph.input[0].name.as_str(), graph.output[0].name.as_str()), ("image", "steering_wheel_degrees"));
    let input_dims = dims(&graph.input[0]);
    assert!(
        input_dims[0].contains("batch")
            && input_dims[1..] == ["Some(DimValue(3))", "Some(DimValue(66))", "Some(DimValue(200))"],
        "{input_dims:?}"
    );
    let metadata: std::collections::HashMap<_, _> =
        proto.metadata_props.iter().map(|p| (p.key.as_str(), p.value.as_str())).collect();
    let settings = autojoin::run::RunDir::new(run).settings().unwrap();
    assert_eq!(metadata.get("method"), Some(&settings.method.as_str()), "{metadata:?}");
    assert_eq!(metadata.get("model"), Some(&autojoin::named::Named::name(settings.model)));

    let expected = autojoin::eval::predict(run, &paths, DeviceChoice::Gpu).unwrap();
    let loaded = autojoin::eval::PredictionInput::Files(paths.clone());
    let (set, _) = loaded.load(run, &autojoin::data::LoadOptions::default()).unwrap();
    let expected_throttle = autojoin::eval::predict_frames(run, &set, n, DeviceChoice::Gpu).unwrap().throttle;
    let outputs: Vec<&str> = graph.output.iter().map(|o| o.name.as_str()).collect();
    assert_eq!(outputs.len(), if expected_throttle.is_some() { 2 } else { 1 }, "{outputs:?}");
    let model = tract_onnx::onnx()
        .model_for_path(&out)
        .unwrap()
        .with_input_fact(0, f32::fact([n, 3, 66, 200]).into())
        .unwrap()
        .into_optimized()
        .unwrap()
        .into_runnable()
        .unwrap();
    let x = tract_ndarray::Array4::from_shape_vec((n, 3, 66, 200), input).unwrap();
    let result = model.run(tvec!(Tensor::from(x).into())).unwrap();
    let got: Vec<f32> = result[0].to_plain_array_view::<f32>().unwrap().iter().copied().collect();
    assert_eq!(got.len(), n);
    for (i, (g, e)) in got.iter().zip(&expected).enumerate() {
        assert!((g - e).abs() <= tolerance, "{name} frame {i}: tract {g}, predict {e} (wheel degrees)");
    }
    if let Some(throttle) = expected_throttle {
        assert_eq!(outputs[1], "throttle");
        let got: Vec<f32> = result[1].to_plain_array_view::<f32>().unwrap().iter().copied().collect();
        assert_eq!(got.len(), n);
        for (i, (g, e)) in got.iter().zip(&throttle).enumerate() {
            assert!((g - e).abs() <= tolerance, "{name} frame {i}: tract's throttle {g}, predict's {e}");
        }
    }
    std::fs::remove_dir_all(&dir).unwrap();
}

/// PilotNet: within 1e-4 wheel degrees of predictions of a few degrees (f32 on both sides,
/// sums in another order; measured on lavapipe: 1.9e-6 at most).
#[test]
fn a_pilotnet_export_runs_in_tract_as_predict() {
    exports_as_predict(autojoin_pilotnet(), "pilotnet", 5, 1e-4);
}

/// ResNet-50, its BatchNorms in evaluation form: within 1e-4 wheel degrees (measured: 1.9e-6).
#[test]
fn a_resnet50_export_runs_in_tract_as_predict() {
    exports_as_predict(resnet50(), "resnet50", 3, 1e-4);
}

/// A model with a throttle output exports both, named, and tract's throttle is predict's.
#[test]
fn a_throttle_export_has_two_named_outputs() {
    let run = std::env::temp_dir().join(format!("autojoin-export-throttle-run-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&run);
    let args = ["train", "--data", "synthetic:40", "--batch-size", "4", "--epochs", "1", "--no-eval"];
    let trained =
        autojoin(&[&args[..], &["--outputs", "steering,throttle", "--out", run.to_str().unwrap()]].concat(), &[]);
    assert!(trained.status.success(), "{}", text(&trained));
    exports_as_predict(&run, "throttle", 4, 1e-4);
    std::fs::remove_dir_all(&run).unwrap();
}

/// A throttle head that takes the speed exports it as a second input, `speed` (the recorded
/// speed over 30 mph): tract, fed the frames and their speeds, gives predict's throttle.
#[test]
fn a_speed_input_exports_as_a_second_input() {
    let dir = std::env::temp_dir().join(format!("autojoin-export-speed-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let (log, run, out) = (dir.join("log"), dir.join("run"), dir.join("model.onnx"));
    let spec = autojoin::data::SynthSpec { dir: log.clone(), count: 24, seed: 3, size: Some((200, 66)) };
    autojoin::data::write_synthetic(autojoin::data::format_named("udacity").unwrap(), &spec).unwrap();
    let args = ["train", "--data", log.to_str().unwrap(), "--batch-size", "4", "--epochs", "1", "--no-eval"];
    let extra = ["--outputs", "steering,throttle", "--speed-input", "--out", run.to_str().unwrap()];
    let trained = autojoin(&[&args[..], &extra].concat(), &[]);
    assert!(trained.status.success(), "{}", text(&trained));
    let exported = autojoin(&["export", "--run", run.to_str().unwrap(), "--out", out.to_str().unwrap()], &[]);
    assert!(exported.status.success() && text(&exported).contains("input `speed`"), "{}", text(&exported));

    let source = autojoin::data::Source::parse(log.to_str().unwrap()).unwrap();
    let (set, _) = autojoin::data::load(&source, &autojoin::data::LoadOptions::default()).unwrap();
    let n = 5;
    let frames = set.subset(&(0..n).collect::<Vec<_>>());
    let expected = autojoin::eval::predict_frames(&run, &frames, n, DeviceChoice::Gpu).unwrap();
    let model = tract_onnx::onnx()
        .model_for_path(&out)
        .unwrap()
        .with_input_fact(0, f32::fact([n, 3, 66, 200]).into())
        .unwrap()
        .with_input_fact(1, f32::fact([n, 1]).into())
        .unwrap()
        .into_optimized()
        .unwrap()
        .into_runnable()
        .unwrap();
    let image =
        tract_ndarray::Array4::from_shape_vec((n, 3, 66, 200), autojoin::frame::to_network(&frames.images)).unwrap();
    let speeds: Vec<f32> = frames.speed.as_ref().unwrap().iter().map(|s| s / autojoin::models::SPEED_SCALE).collect();
    let speed = tract_ndarray::Array2::from_shape_vec((n, 1), speeds).unwrap();
    let result = model.run(tvec!(Tensor::from(image).into(), Tensor::from(speed).into())).unwrap();
    let throttle: Vec<f32> = result[1].to_plain_array_view::<f32>().unwrap().iter().copied().collect();
    let angles: Vec<f32> = result[0].to_plain_array_view::<f32>().unwrap().iter().copied().collect();
    for i in 0..n {
        assert!((angles[i] - expected.angles[i]).abs() <= 1e-4, "frame {i}: {} vs {}", angles[i], expected.angles[i]);
        let want = expected.throttle.as_ref().unwrap()[i];
        assert!((throttle[i] - want).abs() <= 1e-4, "frame {i}: tract's throttle {}, predict's {want}", throttle[i]);
    }
    // The speed moves the throttle: the same frames at another speed predict another.
    let mut faster = frames.clone();
    faster.speed = Some(vec![29.0; n]);
    let moved = autojoin::eval::predict_frames(&run, &faster, n, DeviceChoice::Gpu).unwrap();
    assert_ne!(moved.throttle, expected.throttle);
    // Image files record no speed: refused, naming why.
    let png = dir.join("frame.png");
    autojoin::plot::save_rgb(&png, 200, 66, frames.image(0)).unwrap();
    let err = autojoin::eval::predict(&run, &[png], DeviceChoice::Gpu).unwrap_err().to_string();
    assert!(err.contains("speed"), "{err}");
    std::fs::remove_dir_all(&dir).unwrap();
}
