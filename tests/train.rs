//! Training and evaluation end to end on a tiny synthetic set (needs a GPU adapter; lavapipe is
//! enough).

use std::path::{Path, PathBuf};

use autojoin::data::{self, Source};
use autojoin::device::DeviceChoice;
use autojoin::eval::{self, Suite};
use autojoin::train::{self, Method, Quiet, TrainConfig, curriculum};

fn run_dir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("autojoin-train-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    d
}

fn tiny(method: Method, epochs: usize, out: &Path) -> TrainConfig {
    TrainConfig {
        data: "synthetic:60".into(),
        method,
        epochs,
        batch_size: 8,
        lr: 1e-3,
        out: out.to_path_buf(),
        ..TrainConfig::default()
    }
}

fn tiny_data() -> data::Dataset {
    data::load(&Source::Synthetic { count: 60, seed: 0 }, false).unwrap().0
}

#[test]
fn the_curriculum_rises_only_on_a_new_best_and_caps_at_one() {
    assert_eq!(curriculum(0.0, f32::INFINITY, 3.0), (0.1, 3.0, true));
    assert_eq!(curriculum(0.1, 3.0, 3.5), (0.1, 3.0, false));
    assert_eq!(curriculum(0.1, 3.0, 3.0), (0.1, 3.0, false), "equal is not better");
    assert_eq!(curriculum(0.9, 3.0, 2.0), (1.0, 2.0, true));
    assert_eq!(curriculum(1.0, 2.0, 1.0), (1.0, 1.0, true));
    let mut c = 0.0;
    for _ in 0..7 {
        c = curriculum(c, 10.0, 1.0).0;
    }
    assert_eq!(c, 0.7, "0.1 steps do not drift");
}

#[test]
fn ma_and_mae_of_a_hand_computed_case() {
    // e = 15 |p - y| = 0, 1.40625, 3.75, 15, 150 (exact in binary).
    let predictions = [0.0, 0.09375, -0.25, 1.0, 10.0];
    let labels = [0.0; 5];
    let (ma, mae) = eval::metrics(&predictions, &labels);
    // P(e <= tau) for tau = 1.5, 3, 7.5, 15, 30, 75: 2/5, 2/5, 3/5, 4/5, 4/5, 4/5.
    assert!((ma - (40.0 + 40.0 + 60.0 + 80.0 + 80.0 + 80.0) / 6.0).abs() < 1e-9, "{ma}");
    assert!((mae - 170.15625 / 5.0).abs() < 1e-9, "{mae}");
    assert_eq!(eval::metrics(&[1.0, 2.0], &[1.0, 2.0]), (100.0, 0.0));
}

/// 2 epochs equal 1 epoch, then --resume, then 1 more: parameter for parameter, moment for
/// moment, and the same log.
#[test]
fn resuming_continues_exactly() {
    let (a, b) = (run_dir("straight"), run_dir("resumed"));
    train::train(&tiny(Method::AutoJoin, 2, &a), Some(tiny_data()), DeviceChoice::Gpu, false, &mut Quiet).unwrap();
    train::train(&tiny(Method::AutoJoin, 1, &b), Some(tiny_data()), DeviceChoice::Gpu, false, &mut Quiet).unwrap();
    let resumed =
        train::train(&tiny(Method::AutoJoin, 2, &b), Some(tiny_data()), DeviceChoice::Gpu, true, &mut Quiet).unwrap();
    assert_eq!(resumed.epochs.len(), 1, "only the missing epoch runs");
    let model = |d: &Path| std::fs::read(d.join("model.safetensors")).unwrap();
    assert!(model(&a) == model(&b), "the best weights differ between the straight and the resumed run");
    // The checkpoint's tensors (its metadata holds the log, whose timings differ).
    let (ca, cb) = (
        std::fs::read(a.join("checkpoint.safetensors")).unwrap(),
        std::fs::read(b.join("checkpoint.safetensors")).unwrap(),
    );
    let (ta, tb) =
        (safetensors::SafeTensors::deserialize(&ca).unwrap(), safetensors::SafeTensors::deserialize(&cb).unwrap());
    for name in ["parameters", "adam.m", "adam.v"] {
        assert!(ta.tensor(name).unwrap().data() == tb.tensor(name).unwrap().data(), "{name} differs after resuming");
    }
    // Same losses and curriculum in the log (timings aside).
    let strip = |p: &Path| -> Vec<String> {
        std::fs::read_to_string(p.join("log.csv"))
            .unwrap()
            .lines()
            .map(|l| {
                let f: Vec<&str> = l.split(',').collect();
                [&f[..6], &f[8..]].concat().join(",")
            })
            .collect()
    };
    assert_eq!(strip(&a), strip(&b));
    assert_eq!(strip(&a).len(), 3, "header and two epochs");
    for d in [a, b] {
        std::fs::remove_dir_all(d).unwrap();
    }
}

#[test]
fn a_nan_loss_stops_training_with_a_clear_message_and_keeps_no_torn_files() {
    let out = run_dir("nan");
    let mut data = tiny_data();
    data.labels.iter_mut().for_each(|l| *l = f32::NAN);
    let err = train::train(&tiny(Method::Standard, 2, &out), Some(data), DeviceChoice::Gpu, false, &mut Quiet)
        .err()
        .expect("must stop");
    let msg = err.to_string();
    assert!(msg.contains("became NaN") && msg.contains("--lr"), "{msg}");
    let leftovers: Vec<_> = std::fs::read_dir(&out)
        .unwrap()
        .filter_map(|e| e.ok())
        .filter(|e| e.file_name().to_string_lossy().ends_with(".tmp"))
        .collect();
    assert!(leftovers.is_empty(), "temporary files left: {leftovers:?}");
    std::fs::remove_dir_all(out).unwrap();
}

#[test]
fn atomic_writes_replace_whole_files_or_nothing() {
    let dir = run_dir("atomic");
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("f.json");
    autojoin::fsutil::write_atomic(&path, b"old").unwrap();
    autojoin::fsutil::write_atomic(&path, b"new contents").unwrap();
    assert_eq!(std::fs::read(&path).unwrap(), b"new contents");
    assert_eq!(std::fs::read_dir(&dir).unwrap().count(), 1, "no temporary file remains");
    let err = autojoin::fsutil::write_atomic(&dir.join("missing/f.json"), b"x").unwrap_err().to_string();
    assert!(err.contains("missing"), "{err}");
    assert_eq!(std::fs::read(&path).unwrap(), b"new contents");
    std::fs::remove_dir_all(dir).unwrap();
}

#[test]
fn train_then_evaluate_end_to_end() {
    let out = run_dir("e2e");
    let outcome =
        train::train(&tiny(Method::Fsri, 1, &out), Some(tiny_data()), DeviceChoice::Gpu, false, &mut Quiet).unwrap();
    assert_eq!(outcome.epochs.len(), 1);
    for f in ["config.json", "log.csv", "model.safetensors", "checkpoint.safetensors"] {
        assert!(out.join(f).exists(), "{f}");
    }
    let config = train::TrainConfig::from_json(&train::read_json(&out.join("config.json")).unwrap()).unwrap();
    assert_eq!(config.method, Method::Fsri);
    let suites = [Suite::Clean, Suite::Single, Suite::Combined];
    let report =
        eval::evaluate(&out, Some(tiny_data()), None, &suites, Some(9), DeviceChoice::Gpu, false, &mut |_, _, _| {})
            .unwrap();
    assert_eq!(report.cases.len(), 1 + 75 + 6);
    assert_eq!(report.frames, 9, "the limit applies, with a padded last batch");
    let (single_ma, _) = report.category(Suite::Single).unwrap();
    let mean = report.cases.iter().filter(|c| c.suite == Suite::Single).map(|c| c.ma).sum::<f64>() / 75.0;
    assert!((single_ma - mean).abs() < 1e-9);
    eval::write_reports(&report).unwrap();
    for f in ["report.md", "report.json", "report.png"] {
        assert!(out.join(f).exists(), "{f}");
    }
    let angles = eval::predict(&out, &[out.join("report.png")], DeviceChoice::Gpu).unwrap();
    assert!(angles[0].is_finite());
    std::fs::remove_dir_all(out).unwrap();
}
