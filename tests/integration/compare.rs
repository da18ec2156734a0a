//! `autojoin compare` on a tiny synthetic set (needs a GPU adapter; lavapipe is enough).

use std::path::{Path, PathBuf};
use std::process::Command;

use autojoin::compare::{self, COMPARISON_FILES, CompareConfig, Shared};
use autojoin::device::DeviceChoice;
use autojoin::train::{self, Method};

fn out_dir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("autojoin-compare-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    d
}

fn shared(epochs: usize, out: &Path) -> Shared {
    Shared {
        data: Some("synthetic:80".into()),
        load: Default::default(),
        epochs: Some(epochs),
        batch_size: Some(16),
        lr: None,
        seed: None,
        seeds: Vec::new(),
        model: autojoin::models::Model::Pilotnet,
        suites: "clean,combined".into(),
        limit: Some(16),
        preset: None,
        loss: None,
        precision: Default::default(),
        out: out.to_path_buf(),
    }
}

fn tiny(methods: &[&str], epochs: usize, out: &Path) -> CompareConfig {
    CompareConfig {
        methods: methods.iter().map(|m| Method::parse(m).unwrap()).collect(),
        runs: Vec::new(),
        shared: shared(epochs, out),
    }
}

/// Records the stages `compare` goes through.
#[derive(Default)]
struct Stages(Vec<String>);
impl train::Progress for Stages {}
impl compare::Progress for Stages {
    fn stage(&mut self, _: usize, _: usize, method: &str, what: &str) {
        self.0.push(format!("{method}: {what}"));
    }
}

fn modified(path: &Path) -> std::time::SystemTime {
    std::fs::metadata(path).unwrap().modified().unwrap()
}

/// Two methods, one epoch, 16 test frames: every comparison file, one row per method with every
/// suite; a second call trains and evaluates nothing and writes the same table.
#[test]
fn a_comparison_writes_every_file_and_a_rerun_reproduces_it_without_work() {
    let out = out_dir("twice");
    let config = tiny(&["standard", "fsri"], 1, &out);
    let mut stages = Stages::default();
    let first = compare::run(&config, DeviceChoice::Gpu, &mut stages).unwrap();
    for f in COMPARISON_FILES {
        assert!(out.join(f).is_file(), "{f}");
    }
    assert_eq!(first.rows.iter().map(|r| r.name.as_str()).collect::<Vec<_>>(), ["standard", "fsri"]);
    for row in &first.rows {
        assert_eq!(row.report.frames, 16);
        assert_eq!(row.epochs, 1);
        assert!(row.report.category(autojoin::eval::Suite::Combined).is_some(), "{}", row.name);
    }
    // Synthetic frames: both were evaluated on the same ones, so they share one best possible.
    let best = first.rows[0].report.best_possible.expect("synthetic frames know their best possible");
    assert!(best.ma > 50.0 && best.ma <= 100.0 && best.mae >= 0.0, "{best:?}");
    assert_eq!(first.rows[1].report.best_possible, Some(best));
    let table = std::fs::read_to_string(out.join("comparison.md")).unwrap();
    assert!(table.contains("| standard |") && table.contains("| fsri |") && table.contains("combined MA"), "{table}");
    assert!(table.contains(&format!("The best possible on these frames: MA {:.2} %", best.ma)), "{table}");
    assert!(stages.0.iter().any(|s| s == "fsri: training 1 epochs"), "{:?}", stages.0);
    let checkpoint = out.join("fsri").join(autojoin::run::CHECKPOINT);
    let before = modified(&checkpoint);

    let mut again = Stages::default();
    compare::run(&config, DeviceChoice::Gpu, &mut again).unwrap();
    assert!(again.0.iter().all(|s| !s.contains("training") && !s.contains("resuming")), "{:?}", again.0);
    assert_eq!(again.0.iter().filter(|s| s.contains("read back")).count(), 2, "{:?}", again.0);
    assert_eq!(modified(&checkpoint), before, "the finished run was not touched");
    assert_eq!(std::fs::read_to_string(out.join("comparison.md")).unwrap(), table);
    std::fs::remove_dir_all(out).unwrap();
}

/// Over seeds: each method trains once per seed into `<method>-seed<S>/`; the table gives each
/// method's mean ± its standard error; the paired difference on the same frames equals the
/// difference of the means (a mean of per-frame differences); a rerun reads everything back; the
/// wrong mix of seed settings is refused before any work.
#[test]
fn a_comparison_over_seeds_tables_means_errors_and_paired_differences() {
    use autojoin::eval::Suite;
    let out = out_dir("seeds");
    let mut config = tiny(&["standard", "autojoin"], 1, &out);
    config.shared.seeds = vec![0, 1];
    let mut stages = Stages::default();
    let c = compare::run(&config, DeviceChoice::Cpu, &mut stages).unwrap();
    let names: Vec<(&str, Option<u64>)> = c.rows.iter().map(|r| (r.name.as_str(), r.seed)).collect();
    assert_eq!(names, [("standard", Some(0)), ("standard", Some(1)), ("autojoin", Some(0)), ("autojoin", Some(1))]);
    for (method, seed) in [("standard", 0), ("autojoin", 1)] {
        let saved: autojoin::train::TrainConfig =
            autojoin::run::RunDir::new(out.join(format!("{method}-seed{seed}"))).read_config().unwrap();
        assert_eq!(saved.seed, seed);
    }
    assert!(stages.0.iter().any(|s| s == "autojoin seed 1: training 1 epochs"), "{:?}", stages.0);
    let groups = c.groups();
    assert_eq!(groups.len(), 2);
    let (ma, _) = c.category(&groups[1], Suite::Combined).unwrap();
    let each: Vec<f64> = c.rows[2..].iter().map(|r| r.report.category(Suite::Combined).unwrap().0).collect();
    assert_eq!((ma.n, ma.mean), (2, (each[0] + each[1]) / 2.0));
    assert!((ma.se.unwrap() - (each[0] - each[1]).abs() / 2.0).abs() < 1e-9, "the se of two values");
    let paired = c.paired(&groups[1], &groups[0], Suite::Combined).unwrap();
    let (standard, _) = c.category(&groups[0], Suite::Combined).unwrap();
    assert!((paired.diff - (ma.mean - standard.mean)).abs() < 1e-9, "{paired:?} against {ma:?} {standard:?}");
    assert_eq!((paired.frames, paired.seeds), (16, 2));
    let table = std::fs::read_to_string(out.join("comparison.md")).unwrap();
    assert!(table.contains("once per seed (0, 1)") && table.contains(&ma.text(2)), "{table}");
    assert!(table.contains("## Paired on the same frames") && table.contains(&paired.text()), "{table}");
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("comparison.json")).unwrap()).unwrap();
    assert_eq!(json["methods"][1]["categories"]["combined"]["ma"]["n"], 2);
    let csv = std::fs::read_to_string(out.join("comparison.csv")).unwrap();
    assert!(csv.starts_with("method,seed,") && csv.contains("\nautojoin,1,"), "{csv}");

    let mut again = Stages::default();
    compare::run(&config, DeviceChoice::Cpu, &mut again).unwrap();
    assert_eq!(again.0.iter().filter(|s| s.contains("read back")).count(), 4, "{:?}", again.0);
    assert_eq!(std::fs::read_to_string(out.join("comparison.md")).unwrap(), table);

    let refused = |change: &dyn Fn(&mut CompareConfig), wanted: &str| {
        let mut bad = config.clone();
        change(&mut bad);
        let e = compare::run(&bad, DeviceChoice::Cpu, &mut Stages::default()).unwrap_err().to_string();
        assert!(e.contains(wanted), "{e}");
    };
    refused(&|c| c.shared.seed = Some(3), "--seeds and --seed");
    refused(&|c| c.shared.seeds = vec![2, 2], "--seeds names 2 twice");
    refused(&|c| c.runs = vec![out.join("standard-seed0")], "with --runs");
    std::fs::remove_dir_all(out).unwrap();
}

/// A folder holding a run of other settings is refused before any work, naming the setting.
#[test]
fn a_run_of_other_settings_is_refused_not_overwritten() {
    let out = out_dir("other");
    compare::run(&tiny(&["standard"], 1, &out), DeviceChoice::Gpu, &mut train::Quiet).unwrap();
    let checkpoint = out.join("standard").join(autojoin::run::CHECKPOINT);
    let before = modified(&checkpoint);
    let mut other = tiny(&["standard"], 1, &out);
    other.shared.lr = Some(5e-4);
    let err = compare::run(&other, DeviceChoice::Gpu, &mut train::Quiet).unwrap_err().to_string();
    assert!(err.contains("--lr") && err.contains("standard"), "{err}");
    assert_eq!(modified(&checkpoint), before);
    std::fs::remove_dir_all(out).unwrap();
}

/// Stopped mid-run (a fault injected in epoch 1 of the first method), a rerun resumes that run
/// from its checkpoint, trains the second, and writes the table.
#[test]
fn a_comparison_stopped_mid_run_completes_when_rerun() {
    let out = out_dir("stopped");
    let args = [
        "compare",
        "--methods",
        "standard,fsri",
        "--data",
        "synthetic:80",
        "--epochs",
        "2",
        "--batch-size",
        "16",
        "--suites",
        "clean",
        "--limit",
        "16",
        "--out",
    ];
    let run = |fault: Option<&str>| {
        let mut c = Command::new(env!("CARGO_BIN_EXE_autojoin"));
        c.args(args).arg(&out);
        if let Some(f) = fault {
            c.env("AUTOJOIN_FAIL_AT", f);
        }
        c.output().unwrap()
    };
    let stopped = run(Some("1:0"));
    let said = String::from_utf8_lossy(&stopped.stderr).to_string();
    assert!(!stopped.status.success() && said.contains("checkpoint after epoch 0"), "{said}");
    assert!(!out.join("comparison.md").exists());
    let rerun = run(None);
    let said = String::from_utf8_lossy(&rerun.stderr).to_string();
    assert!(rerun.status.success(), "{said}");
    assert!(said.contains("standard: resuming to 2 epochs") && said.contains("fsri: training 2 epochs"), "{said}");
    // Not on a terminal, an evaluation still says where it is.
    assert!(said.contains("evaluating: case 1/1 (clean), 0 s in"), "{said}");
    let table = std::fs::read_to_string(out.join("comparison.md")).unwrap();
    assert!(table.contains("| standard |") && table.contains("| fsri |"), "{table}");
    std::fs::remove_dir_all(out).unwrap();
}

/// Every study's variants: AutoJoin first, distinct names and folders, the settings each
/// ablates; the ops study's sets are valid op lists.
#[test]
fn ablation_studies_list_their_variants() {
    use autojoin::compare::ablate::{self, Study};
    let out = out_dir("ablate");
    let s = shared(1, &out);
    let count = |study| ablate::variants(study, &s).unwrap().len();
    assert_eq!([Study::Ops, Study::Intensity, Study::Fsri, Study::Dae, Study::Feedback].map(count), [10, 9, 4, 2, 4]);
    for study in [Study::Ops, Study::Intensity, Study::Fsri, Study::Dae, Study::Feedback] {
        let variants = ablate::variants(study, &s).unwrap();
        assert_eq!(variants[0].name, "autojoin");
        let folders: std::collections::HashSet<_> = variants.iter().map(|v| v.config.out.clone()).collect();
        assert_eq!(folders.len(), variants.len(), "{study:?}");
        for v in &variants {
            v.config.validate().unwrap_or_else(|e| panic!("{study:?} {}: {e}", v.name));
        }
    }
    let ops = ablate::variants(Study::Ops, &s).unwrap();
    let rgb_only = ops.iter().find(|v| v.name == "RGB only").unwrap();
    assert_eq!(rgb_only.config.ops.len(), 6);
    let lit = ops.iter().find(|v| v.name == "with lighting").unwrap();
    assert_eq!(lit.config.ops, ["paper", "lighting"], "the paper's 15 and the four lighting changes");
    let feedback = ablate::variants(Study::Feedback, &s).unwrap();
    assert_eq!((feedback[3].config.joint.lambda1, feedback[3].config.joint.lambda3), (1.0, 10.0));
    assert_eq!(ablate::variants(Study::Dae, &s).unwrap()[1].config.method.name(), "fsri");
}

/// Every method trains the epochs compare asks for, spread over its own schedule: Shen et al.'s
/// rounds, AdvBN's two phases.
#[test]
fn every_method_trains_the_same_number_of_epochs() {
    let s = shared(6, &out_dir("epochs"));
    for m in train::METHODS {
        let config = s.train_config(*m, m.name());
        assert_eq!(config.total_epochs(), 6, "{}", m.name());
    }
    let advbn = s.train_config(Method::parse("advbn").unwrap(), "advbn");
    assert_eq!((advbn.advbn.pretrain, advbn.advbn.epochs), (3, 3));
    let shen = shared(40, &out_dir("epochs")).train_config(Method::parse("shen").unwrap(), "shen");
    assert_eq!((shen.shen.rounds, shen.shen.round_epochs), (2, 20));
}
