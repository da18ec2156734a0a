//! Pure logic that needs no GPU: the curriculum, the metrics, atomic writes, the run config.

use std::path::PathBuf;

use autojoin::run::{RunDir, RunSettings};
use autojoin::train::{CurriculumRule, METHODS, Method, TrainConfig};
use autojoin::{eval, metrics};

fn temp_dir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("autojoin-pure-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    d
}

#[test]
fn the_curriculum_rises_only_on_a_new_best_and_caps_at_one() {
    let curriculum = |c, best, validation| CurriculumRule::default().step(c, best, validation);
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

/// The authors' rule, worked by hand: 0.12344 rounds to 0.123 and is kept so; 0.12310 rounds
/// to 0.123 too, not below it, so no new best; 0.12249 rounds to 0.122, a new best. A minimum
/// delta of 0.01 turns down 0.995 after 1.0 and takes 0.985.
#[test]
fn the_authors_rounding_and_a_minimum_delta_hold_back_small_improvements() {
    let rounded = CurriculumRule { round: Some(3), ..CurriculumRule::default() };
    assert_eq!(rounded.step(0.0, f32::INFINITY, 0.12344), (0.1, 0.123, true));
    assert_eq!(rounded.step(0.1, 0.123, 0.12310), (0.1, 0.123, false));
    assert_eq!(rounded.step(0.1, 0.123, 0.12249), (0.2, 0.122, true));
    assert_eq!(CurriculumRule::default().step(0.1, 0.123, 0.12299), (0.2, 0.12299, true), "unrounded it counts");
    let delta = CurriculumRule { min_delta: 0.01, round: None };
    assert_eq!(delta.step(0.1, 1.0, 0.995), (0.1, 1.0, false));
    assert_eq!(delta.step(0.1, 1.0, 0.985), (0.2, 0.985, true));
}

#[test]
fn ma_and_mae_of_a_hand_computed_case() {
    // e = 15 |p - y| = 0, 1.40625, 3.75, 15, 150 (exact in binary).
    let predictions = [0.0, 0.09375, -0.25, 1.0, 10.0];
    let labels = [0.0; 5];
    let (ma, mae) = metrics::metrics(&predictions, &labels);
    // P(e <= tau) for tau = 1.5, 3, 7.5, 15, 30, 75: 2/5, 2/5, 3/5, 4/5, 4/5, 4/5.
    assert!((ma - (40.0 + 40.0 + 60.0 + 80.0 + 80.0 + 80.0) / 6.0).abs() < 1e-9, "{ma}");
    assert!((mae - 170.15625 / 5.0).abs() < 1e-9, "{mae}");
    assert_eq!(metrics::metrics(&[1.0, 2.0], &[1.0, 2.0]), (100.0, 0.0));
    let (_, _, within) = metrics::scores(&predictions, &labels);
    assert_eq!(within, [40.0, 40.0, 60.0, 80.0, 80.0, 80.0], "accuracy within each threshold");
}

#[test]
fn the_best_possible_scores_of_a_hand_computed_case() {
    // Frame one could be any of 0, 0, 0, 1, 2, 3, 4 (e = 15 per unit). Kept within the six
    // thresholds: predicting 0 keeps 3 + 3 + 3 + 4 + 5 + 7 = 25, 1 keeps 1 + 1 + 1 + 5 + 6 + 7 = 21,
    // so MA's choice is 0; MAE's is the median, 1. The truth is 1: MA's choice is 15 off (within 15,
    // 30 and 75 only: MA 50), the median exact. Frame two is certain: MA 100, MAE 0.
    let possible = vec![vec![0.0, 0.0, 0.0, 1.0, 2.0, 3.0, 4.0], vec![0.5]];
    let best = |labels: &[f32]| metrics::best_possible(&possible, labels);
    assert_eq!(best(&[1.0, 0.5]), metrics::BestPossible { ma: 75.0, mae: 0.0 });
    // The truth at 0 instead: MA's choice exact, the median 15 off.
    assert_eq!(best(&[0.0, 0.5]), metrics::BestPossible { ma: 100.0, mae: 7.5 });
}

/// A report's accuracies within each threshold and its best possible scores survive its JSON, a
/// category's accuracies are the mean over its cases, and a report written before either was
/// recorded reads back without them.
#[test]
fn accuracies_within_thresholds_round_trip_and_average_by_category() {
    use eval::{CaseResult, Report, Suite};
    let case = |name: &str, ma, within| CaseResult {
        suite: Suite::Single,
        name: name.into(),
        ma,
        mae: 1.0,
        within,
        throttle_mae: None,
        errors: None,
    };
    let report = Report {
        run: "run".into(),
        method: "autojoin".into(),
        frames: 4,
        cases: vec![
            case("blur@1", 50.0, Some([0.0, 25.0, 50.0, 75.0, 75.0, 75.0])),
            case("blur@2", 75.0, Some([50.0, 75.0, 75.0, 100.0, 100.0, 50.0])),
        ],
        attacked_by: None,
        best_possible: Some(metrics::BestPossible { ma: 84.25, mae: 2.75 }),
    };
    assert_eq!(report.within(Suite::Single), Some([25.0, 50.0, 62.5, 87.5, 87.5, 62.5]));
    assert_eq!(report.within(Suite::Clean), None, "no clean cases");
    let back = Report::from_json(&report.to_json()).unwrap();
    assert_eq!((back.cases[1].within, back.best_possible), (report.cases[1].within, report.best_possible));
    let mut old = report.to_json();
    for c in old["cases"].as_array_mut().unwrap() {
        c.as_object_mut().unwrap().remove("within");
    }
    old.as_object_mut().unwrap().remove("best_possible");
    let old = Report::from_json(&old).unwrap();
    assert_eq!((old.cases[0].within, old.within(Suite::Single), old.best_possible), (None, None, None));
    let markdown = eval::render_markdown(&report);
    assert!(markdown.contains("| single | 25.0 | 50.0 | 62.5 | 87.5 | 87.5 | 62.5 |"), "{markdown}");
    assert!(markdown.contains("best possible on these frames: MA 84.25 %, MAE 2.75"), "{markdown}");
    assert!(!eval::render_markdown(&old).contains("best possible"));
}

#[test]
fn atomic_writes_replace_whole_files_or_nothing() {
    let dir = temp_dir("atomic");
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

/// `config.json` round-trips every setting, and readers of a run find what they need in it.
#[test]
fn the_run_config_round_trips_and_names_bad_files() {
    let dir = temp_dir("config");
    let run = RunDir::new(&dir);
    run.create().unwrap();
    let config = TrainConfig {
        method: Method::parse("fsri").unwrap(),
        ops: vec!["blur".into(), "noise".into()],
        intensity_max: Some(0.7),
        joint: autojoin::train::JointSettings { lambda1: 2.5, ..Default::default() },
        no_ri: true,
        ..TrainConfig::default()
    };
    run.write_config(&config).unwrap();
    assert_eq!(run.read_config::<TrainConfig>().unwrap(), config);
    let settings = run.settings().unwrap();
    assert_eq!(
        settings,
        RunSettings {
            data: config.data.clone(),
            method: "fsri".into(),
            model: autojoin::models::Model::Pilotnet,
            batch_size: 32,
            seed: 0,
            load: autojoin::data::LoadOptions::default(),
            split: autojoin::data::SplitMode::Auto,
            outputs: autojoin::models::steering_only(),
            speed_input: false,
            recorded_backbone: None,
            onnx: autojoin::run::Contract::default(),
        }
    );
    std::fs::write(run.file(autojoin::run::CONFIG), "{\"method\": \"nope\"").unwrap();
    let err = run.read_config::<TrainConfig>().unwrap_err().to_string();
    assert!(err.contains("config.json"), "{err}");
    std::fs::remove_dir_all(dir).unwrap();
}

/// Evaluation builds the backbone `config.json` records; a run from before it was recorded gets
/// what those versions trained: the model's own layers, but AdvBN's PilotNet with BatchNorm and
/// AugMax's ResNet-50 with DuBIN. Every recordable backbone round-trips by name.
#[test]
fn a_runs_backbone_is_recorded_or_follows_from_its_method() {
    use autojoin::models::{Backbone, Model, resnet};
    let legacy = |method: &str, model: Model| {
        let json = serde_json::json!({"data": "synthetic", "method": method, "model": model,
            "batch_size": 8, "seed": 0, "skip_bad": false});
        serde_json::from_value::<RunSettings>(json).unwrap().backbone()
    };
    assert_eq!(legacy("advbn", Model::Pilotnet), Backbone::PilotNetBn);
    assert_eq!(legacy("augmax", Model::Resnet50), Backbone::ResNet(resnet::RESNET50_DUBIN));
    assert_eq!(legacy("augmax", Model::Pilotnet), Backbone::PilotNet);
    assert_eq!(legacy("advbn", Model::Resnet50), Backbone::ResNet(resnet::RESNET50));
    assert_eq!(legacy("autojoin", Model::Pilotnet), Backbone::PilotNet);
    for backbone in [
        Backbone::PilotNet,
        Backbone::PilotNetBn,
        Backbone::ResNet(resnet::RESNET50),
        Backbone::ResNet(resnet::RESNET50_DUBIN),
    ] {
        let json = serde_json::json!({"data": "synthetic", "method": "advbn", "model": "pilotnet",
            "batch_size": 8, "seed": 0, "skip_bad": false, "backbone": backbone});
        assert_eq!(serde_json::from_value::<RunSettings>(json).unwrap().backbone(), backbone, "{backbone:?}");
    }
    let bad = serde_json::json!({"data": "s", "method": "standard", "batch_size": 8, "seed": 0,
        "skip_bad": false, "backbone": "lenet"});
    let err = serde_json::from_value::<RunSettings>(bad).unwrap_err().to_string();
    assert!(err.contains("unknown backbone \"lenet\"") && err.contains("pilotnet-bn"), "{err}");
}

#[test]
fn methods_are_registered_once_by_name() {
    let names: Vec<&str> = METHODS.iter().map(|m| m.name()).collect();
    assert_eq!(names, ["standard", "fsri", "autojoin", "autojoin-fuse", "maxup", "augmix", "augmax", "shen", "advbn"]);
    let err = Method::parse("augmix-typo").unwrap_err().to_string();
    assert!(err.contains("standard, fsri, autojoin, autojoin-fuse, maxup, augmix, augmax, shen, advbn"), "{err}");
    assert_eq!(TrainConfig::default().method, Method::parse("autojoin").unwrap());
}

/// The regression loss follows `--loss`, else the method's own (MSE for the baselines from Shen
/// et al.'s code base); a `config.json` from before `--loss` and `--augmix-jsd` still reads, with
/// the method's loss and the consistency term on; `--augmix-jsd off` is AugMix's alone.
#[test]
fn loss_defaults_per_method_and_older_configs_still_read() {
    use autojoin::ops::nn::loss::LossKind;
    use autojoin::train::RegressionLoss;
    let with = |name: &str, loss| TrainConfig { method: Method::parse(name).unwrap(), loss, ..TrainConfig::default() };
    assert_eq!(with("autojoin", None).loss_kind(), LossKind::L1);
    assert_eq!(with("standard", None).loss_kind(), LossKind::L1);
    for name in ["augmix", "maxup", "augmax", "shen"] {
        assert_eq!(with(name, None).loss_kind(), LossKind::Mse, "{name}");
        assert_eq!(with(name, Some(RegressionLoss::L1)).loss_kind(), LossKind::L1, "{name}");
    }
    let mut old = serde_json::to_value(TrainConfig::default()).unwrap();
    let fields = old.as_object_mut().unwrap();
    fields.remove("loss");
    fields.remove("split");
    fields.remove("model");
    // The oldest runs' sections: AugMix's switch and Shen's rounds absent, no lambda3.
    fields.remove("augmix");
    fields.remove("shen");
    fields.insert("joint".into(), serde_json::json!({"lambda1": 1.0, "lambda2": 10.0}));
    let read: TrainConfig = serde_json::from_value(old).unwrap();
    let random = autojoin::data::SplitMode::Random;
    assert_eq!(read, TrainConfig { split: random, ..TrainConfig::default() }, "older runs were split at random");
    let off = TrainConfig { augmix: autojoin::train::AugMixSettings { jsd: false }, ..with("standard", None) };
    let err = off.validate().unwrap_err().to_string();
    assert!(err.contains("--augmix-jsd") && err.contains("standard"), "{err}");
    // Shen et al.'s rounds: its own flags, positive; a run trains rounds x round epochs.
    let shen = |rounds, round_epochs| autojoin::train::ShenSettings { rounds, round_epochs };
    let rounds = TrainConfig { shen: shen(3, 20), ..with("autojoin", None) };
    assert!(rounds.validate().unwrap_err().to_string().contains("--rounds applies to --method shen"));
    let none = TrainConfig { shen: shen(0, 20), ..with("shen", None) };
    assert!(none.validate().unwrap_err().to_string().contains("--rounds and --round-epochs must be positive"));
    assert_eq!(TrainConfig { shen: shen(3, 2), ..with("shen", None) }.total_epochs(), 6);
    assert_eq!(with("autojoin", None).total_epochs(), TrainConfig::default().epochs);
}

/// `--preset paper` sets the paper's long-run settings except those given explicitly.
#[test]
fn the_paper_preset_leaves_given_settings_alone() {
    use autojoin::train::Preset;
    let base = TrainConfig { lr: 3e-4, ..TrainConfig::default() };
    let paper = Preset::Paper.apply(&base, &["--lr"]);
    let joint = paper.joint;
    assert_eq!((paper.batch_size, paper.lr, joint.lambda1, joint.lambda2, paper.epochs), (128, 3e-4, 1.0, 10.0, 500));
    assert_eq!(Preset::Paper.apply(&base, &[]).lr, 1e-4);
    assert_eq!(
        TrainConfig { batch_size: 128, lr: 1e-4, epochs: 500, ..TrainConfig::default() },
        Preset::Paper.apply(&TrainConfig::default(), &[])
    );
}
