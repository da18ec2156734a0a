//! Throttle beside steering (`--outputs steering,throttle`): read from the recordings that hold
//! it, trained by every method whose steps run the network's losses, scored by `eval`, written
//! by `predict` and `export`; refused, naming the flag, where it cannot be.

use std::path::PathBuf;

use autojoin::data::{self, LoadOptions, Source, synthetic};

use crate::fixtures::{autojoin, text};

fn dir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("autojoin-throttle-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    d
}

fn load(path: &std::path::Path) -> data::Dataset {
    data::load(&Source::parse(path.to_str().unwrap()).unwrap(), &LoadOptions::default()).unwrap().0
}

/// Each format that records a throttle gives it per frame: a Udacity log's fifth column, a
/// DonkeyCar record's `user/throttle`, a CSV index's `throttle` column (by hand); `data synth`
/// writes a plausible one (easing off in bends), the built-in scenes have the same.
#[test]
fn recordings_give_their_throttle() {
    let d = dir("formats");
    for format in ["udacity", "donkey"] {
        let out = d.join(format);
        let spec = data::SynthSpec { dir: out.clone(), count: 12, seed: 2, size: Some((200, 66)) };
        data::write_synthetic(data::format_named(format).unwrap(), &spec).unwrap();
        let set = load(&out);
        let throttle = set.throttle.as_ref().unwrap_or_else(|| panic!("{format}: no throttle"));
        for (i, &t) in throttle.iter().enumerate() {
            let expected = synthetic::throttle(synthetic::label(2, i as u64));
            assert!((t - expected).abs() < 1e-4, "{format} frame {i}: {t}, not {expected}");
        }
    }
    // A CSV index's throttle column, by hand; without the column, no throttle.
    std::fs::create_dir_all(d.join("csv")).unwrap();
    let frame = d.join("csv/a.png");
    autojoin::plot::save_rgb(&frame, 4, 4, &[90; 48]).unwrap();
    std::fs::write(d.join("csv/with.csv"), "angle,throttle,path\n1.5,0.25,a.png\n-3,0.75,a.png\n").unwrap();
    std::fs::write(d.join("csv/without.csv"), "path,angle\na.png,1.5\n").unwrap();
    assert_eq!(load(&d.join("csv/with.csv")).throttle, Some(vec![0.25, 0.75]));
    assert_eq!(load(&d.join("csv/without.csv")).throttle, None);
    let (scenes, _) = data::load(&Source::Synthetic { count: 5, seed: 1 }, &LoadOptions::default()).unwrap();
    let expected: Vec<f32> = scenes.labels.iter().map(|&l| synthetic::throttle(l)).collect();
    assert_eq!(scenes.throttle, Some(expected));
    // A Udacity log's throttle outside [-1, 1] is refused naming file, line and field.
    let log = d.join("udacity/driving_log.csv");
    let text = std::fs::read_to_string(&log).unwrap();
    let first = text.lines().next().unwrap().to_string();
    let mut fields: Vec<&str> = first.split(',').collect();
    fields[4] = "1.5";
    std::fs::write(&log, text.replacen(&first, &fields.join(","), 1)).unwrap();
    let err = data::load(&Source::parse(log.to_str().unwrap()).unwrap(), &LoadOptions::default()).unwrap_err();
    assert!(err.to_string().contains(":1: throttle 1.5 is outside [-1, 1]"), "{err}");
    std::fs::remove_dir_all(d).unwrap();
}

/// A DonkeyCar tub trains steering and throttle: the throttle loss falls, `eval` reports its MAE
/// beside steering's MA per case, `predict` writes a throttle column.
#[test]
fn a_tub_trains_steering_and_throttle_end_to_end() {
    let d = dir("tub");
    let tub = d.join("tub");
    crate::fixtures::synth("donkey", 120, &tub);
    let run = d.join("run");
    let r = run.to_str().unwrap();
    let args = ["train", "--method", "standard", "--data", tub.to_str().unwrap(), "--epochs", "4", "--batch-size", "8"];
    let trained =
        autojoin(&[&args[..], &["--outputs", "steering,throttle", "--eval-limit", "8", "--out", r]].concat(), &[]);
    let said = text(&trained);
    assert!(trained.status.success() && said.contains("throttle MAE"), "{said}");
    let log = std::fs::read_to_string(run.join("log.csv")).unwrap();
    let column = log.lines().next().unwrap().split(',').position(|c| c == "train_throttle").expect("a throttle loss");
    let losses: Vec<f32> = log.lines().skip(1).map(|l| l.split(',').nth(column).unwrap().parse().unwrap()).collect();
    assert!(losses[3] < 0.5 * losses[0], "the throttle loss falls: {losses:?}");
    let report: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(run.join("report.json")).unwrap()).unwrap();
    let clean = report["categories"]["clean"]["throttle_mae"].as_f64().expect("a throttle MAE");
    assert!(clean.is_finite() && clean < 0.3, "throttle MAE {clean}");
    assert!(report["cases"][0]["throttle_mae"].is_f64());
    let predicted = autojoin(&["predict", "--run", r, "--data", tub.to_str().unwrap()], &[]);
    let csv = String::from_utf8_lossy(&predicted.stdout).to_string();
    assert!(csv.starts_with("path,angle,throttle,label,error\n"), "{csv}");
    std::fs::remove_dir_all(d).unwrap();
}

/// Every method that runs the network's own losses trains the throttle (its loss in the log,
/// finite and positive); the others, and sources without a throttle, are refused naming
/// `--outputs` before any work.
#[test]
fn every_method_trains_throttle_or_refuses_it() {
    let d = dir("methods");
    for method in autojoin::train::METHODS {
        let facts = method.recipe().facts();
        let out = d.join(facts.name);
        let mut args = vec!["train", "--method", facts.name, "--data", "synthetic:32", "--batch-size", "4"];
        args.extend(match facts.name {
            "shen" => ["--rounds", "1", "--round-epochs", "1"],
            "advbn" => ["--advbn-pretrain", "1", "--advbn-epochs", "1"],
            _ => ["--epochs", "1", "--seed", "0"],
        });
        args.extend(["--outputs", "steering,throttle", "--no-eval", "--out", out.to_str().unwrap()]);
        let trained = autojoin(&args, &[]);
        let said = text(&trained);
        if facts.throttle {
            assert!(trained.status.success(), "{}: {said}", facts.name);
            let log = std::fs::read_to_string(out.join("log.csv")).unwrap();
            let header: Vec<&str> = log.lines().next().unwrap().split(',').collect();
            let column = header.iter().position(|c| *c == "train_throttle").expect("a throttle loss");
            let last: f32 = log.lines().last().unwrap().split(',').nth(column).unwrap().parse().unwrap();
            assert!(last.is_finite() && last > 0.0, "{}: throttle loss {last}", facts.name);
        } else {
            assert!(!trained.status.success() && said.contains("--outputs"), "{}: {said}", facts.name);
            assert!(!out.exists(), "{}: refused before any work", facts.name);
        }
    }
    let sully = d.join("sully");
    crate::fixtures::synth("sullychen", 8, &sully);
    for (args, said) in [
        (vec!["--data", sully.to_str().unwrap(), "--outputs", "steering,throttle"], "records no throttle"),
        (vec!["--outputs", "throttle"], "--outputs throttle: give steering, or steering,throttle"),
        (vec!["--outputs", "steering,throttle", "--lambda-throttle", "0"], "--lambda-throttle 0"),
        (vec!["--speed-input"], "give --outputs steering,throttle too"),
        (vec!["--outputs", "steering,throttle", "--speed-input"], "--speed-input: synthetic records no speed"),
    ] {
        let out = d.join("refused");
        let refused = autojoin(&[&["train", "--out", out.to_str().unwrap()][..], &args].concat(), &[]);
        assert!(!refused.status.success() && text(&refused).contains(said), "{args:?}: {}", text(&refused));
        assert!(!out.exists());
    }
    std::fs::remove_dir_all(d).unwrap();
}
