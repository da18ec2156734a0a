//! The data steps car owners take before training: `--crop` (cut before the resize, and kept in
//! the run so that every command feeds its model the same frames), `--balance` and `--flip`
//! (which frames each step sees: seeded, resumable, on every backend).

use std::path::{Path, PathBuf};

use autojoin::data::{self, Dataset, LoadOptions, Source};
use autojoin::device::DeviceChoice;
use autojoin::frame::{self, Crop};
use autojoin::train::{self, Quiet, Start, TrainConfig};

use crate::fixtures::{autojoin, text};

fn dir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("autojoin-carsteps-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    d
}

/// A Udacity log's frames cut by `--crop 60,25` are its recorded frames cut by hand and
/// resized; the crop trains, is recorded in the run, and is how `predict`, `eval` and `export`
/// feed the run's model (a different one refused); `data preview` draws it, `data stats
/// --balance` shows what an epoch draws.
#[test]
fn a_crop_is_cut_before_the_resize_and_kept_by_every_command_that_feeds_the_run() {
    let d = dir("crop");
    let log = d.join("log");
    crate::fixtures::synth("udacity", 24, &log);
    let crop = Crop::parse("60,25").unwrap();
    let source = Source::parse(log.to_str().unwrap()).unwrap();
    let (cut, _) = data::load(&source, &LoadOptions { crop: Some(crop), ..LoadOptions::default() }).unwrap();
    let (whole, _) = data::load(&source, &LoadOptions::default()).unwrap();
    let image = PathBuf::from(&cut.names[3]);
    let (w, h, rgb) = autojoin::plot::load_rgb(&image).unwrap();
    assert_eq!((w, h), (320, 160));
    assert_eq!(cut.image(3), &frame::fit(w, h, rgb, Some(crop)).unwrap()[..], "the frame is its recording cut by hand");
    assert_ne!(cut.image(3), whole.image(3));

    let run = d.join("run");
    let r = run.to_str().unwrap();
    let mut args = vec!["train", "--method", "standard", "--data", log.to_str().unwrap(), "--epochs", "1"];
    args.extend(["--batch-size", "4", "--crop", "60,25", "--flip", "0.5", "--balance", "5", "--no-eval", "--out", r]);
    let trained = autojoin(&args, &[]);
    assert!(trained.status.success(), "{}", text(&trained));
    let config: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(run.join("config.json")).unwrap()).unwrap();
    assert_eq!((&config["crop"], &config["flip"], &config["balance"]), (&"60,25".into(), &0.5.into(), &5.into()));
    assert_eq!(config["balance_repeat"], 4.0);

    // predict cuts an image file as the run's frames were cut.
    let by_file = autojoin::eval::predict(&run, std::slice::from_ref(&image), DeviceChoice::Cpu).unwrap();
    let one = |set: &Dataset| autojoin::eval::predict_frames(&run, &set.subset(&[3]), 1, DeviceChoice::Cpu).unwrap();
    assert_eq!(by_file, one(&cut).angles, "predict feeds the run's model its crop");
    assert_ne!(by_file, one(&whole).angles, "the whole frame predicts otherwise");
    let refused = autojoin(&["predict", "--run", r, "--crop", "10,10", image.to_str().unwrap()], &[]);
    let said = text(&refused);
    assert!(!refused.status.success() && said.contains("--crop 10,10") && said.contains("--crop 60,25"), "{said}");
    let same = autojoin(&["predict", "--run", r, "--crop", "60,25", image.to_str().unwrap()], &[]);
    assert!(same.status.success(), "the run's own crop is taken: {}", text(&same));

    let evaluated = autojoin(&["eval", "--run", r, "--suite", "clean", "--limit", "4"], &[]);
    assert!(evaluated.status.success(), "{}", text(&evaluated));
    let onnx = d.join("model.onnx");
    let exported = autojoin(&["export", "--run", r, "--out", onnx.to_str().unwrap()], &[]);
    assert!(exported.status.success(), "{}", text(&exported));
    let bytes = std::fs::read(&onnx).unwrap();
    let has = |needle: &[u8]| bytes.windows(needle.len()).any(|w| w == needle);
    assert!(has(b"crop") && has(b"cut by 60,25 pixels"), "the exported model says how to cut its input");

    let grid = d.join("preview.png");
    let args = ["data", "preview", "--data", log.to_str().unwrap(), "--crop", "60,25", "--count", "2"];
    let previewed = autojoin(&[&args[..], &["--out", grid.to_str().unwrap()]].concat(), &[]);
    assert!(previewed.status.success(), "{}", text(&previewed));
    let (pw, _, pixels) = autojoin::plot::load_rgb(&grid).unwrap();
    assert!(pw > 2 * frame::WIDTH, "the whole frame and the cut one side by side");
    assert!(pixels.chunks(3).any(|p| p == [230, 30, 30]), "the kept rectangle is drawn");

    let stats = autojoin(&["data", "stats", "--data", log.to_str().unwrap(), "--balance", "5"], &[]);
    let said = text(&stats);
    assert!(stats.status.success() && said.contains("before") && said.contains("after"), "{said}");
    assert!(said.contains("an epoch of") && said.contains("drawn from 24"), "{said}");
    std::fs::remove_dir_all(d).unwrap();
}

/// Frames mirrored by hand (each row reversed) with their angles negated train the model that
/// `--flip 1` trains on the frames as they are: the input stage's mirror and its label are
/// exactly the hand's, on the native CPU backend and on the GPU.
#[test]
fn flip_one_trains_what_frames_mirrored_by_hand_train() {
    let (set, _) = data::load(&Source::Synthetic { count: 40, seed: 6 }, &LoadOptions::default()).unwrap();
    let mut mirrored = set.clone();
    for (frame, out) in set.images.chunks(frame::LEN).zip(mirrored.images.chunks_mut(frame::LEN)) {
        for (row, dst) in frame.chunks(frame::WIDTH * 3).zip(out.chunks_mut(frame::WIDTH * 3)) {
            for (x, px) in dst.chunks_mut(3).enumerate() {
                px.copy_from_slice(&row[(frame::WIDTH - 1 - x) * 3..][..3]);
            }
        }
    }
    mirrored.labels.iter_mut().for_each(|l| *l = -*l);
    for device in [DeviceChoice::Cpu, DeviceChoice::Gpu] {
        let d = dir(&format!("flip-{device:?}"));
        let config = |out: &Path, flip: f32| TrainConfig {
            method: autojoin::train::Method::parse("autojoin").unwrap(),
            epochs: 1,
            batch_size: 8,
            flip,
            out: out.to_path_buf(),
            ..TrainConfig::default()
        };
        let (a, b) = (d.join("flipped"), d.join("by-hand"));
        train::train(&config(&a, 1.0), Some(set.clone()), device, Start::New, &mut Quiet).unwrap();
        train::train(&config(&b, 0.0), Some(mirrored.clone()), device, Start::New, &mut Quiet).unwrap();
        let (ma, mb) =
            (std::fs::read(a.join("model.safetensors")).unwrap(), std::fs::read(b.join("model.safetensors")).unwrap());
        let (ta, tb) =
            (safetensors::SafeTensors::deserialize(&ma).unwrap(), safetensors::SafeTensors::deserialize(&mb).unwrap());
        assert_eq!(ta.names().len(), tb.names().len());
        for name in ta.names() {
            let same = ta.tensor(name).unwrap().data() == tb.tensor(name).unwrap().data();
            assert!(same, "{device:?}: {name} differs: --flip 1 is not the hand's mirror");
        }
        std::fs::remove_dir_all(d).unwrap();
    }
}
