//! Training and evaluation end to end on a tiny synthetic set (needs a GPU adapter; lavapipe is
//! enough).

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use autojoin::data::{self, Source};
use autojoin::device::DeviceChoice;
use autojoin::eval::{self, AttackMethod, AttackSettings, Crafter, EvalRequest, Suite};
use autojoin::input::InputStage;
use autojoin::models::Session;
use autojoin::perturb::Schedule;
use autojoin::train::{self, AdvBnSettings, METHODS, Method, Quiet, ShenSettings, Start, TrainConfig};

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

fn method(name: &str) -> Method {
    Method::parse(name).unwrap()
}

fn tiny_data() -> data::Dataset {
    data::load(&Source::Synthetic { count: 60, seed: 0 }, &autojoin::data::LoadOptions::default()).unwrap().0
}

/// A run of `config(2)` against `config(1)` resumed as `config(2)`: the same best weights,
/// parameters, Adam moments, loop state (the checkpoint's metadata: curriculum, best loss, method
/// state, loss scale), log (timings aside) and every file in `also`. `after_first` sees the
/// resumed run's folder after its first epoch; the final loop state is returned. The data is
/// the config's own.
fn resumes_exactly(
    name: &str,
    config: impl Fn(&Path, usize) -> TrainConfig,
    also: &[&str],
    after_first: impl FnOnce(&Path),
) -> HashMap<String, String> {
    resumes_exactly_on(DeviceChoice::Gpu, name, config, also, after_first)
}

/// [`resumes_exactly`] on `device`.
fn resumes_exactly_on(
    device: DeviceChoice,
    name: &str,
    config: impl Fn(&Path, usize) -> TrainConfig,
    also: &[&str],
    after_first: impl FnOnce(&Path),
) -> HashMap<String, String> {
    let (a, b) = (run_dir(&format!("{name}-straight")), run_dir(&format!("{name}-resumed")));
    let straight = train::train(&config(&a, 2), None, device, Start::New, &mut Quiet).unwrap();
    train::train(&config(&b, 1), None, device, Start::New, &mut Quiet).unwrap();
    after_first(&b);
    let resumed = train::train(&config(&b, 2), None, device, Start::Resume, &mut Quiet).unwrap();
    assert_eq!(resumed.epochs.len(), 1, "{name}: only the missing epoch runs");
    let model = |d: &Path| std::fs::read(d.join("model.safetensors")).unwrap();
    assert!(model(&a) == model(&b), "{name}: the best weights differ between the straight and the resumed run");
    let (ca, cb) = (
        std::fs::read(a.join("checkpoint.safetensors")).unwrap(),
        std::fs::read(b.join("checkpoint.safetensors")).unwrap(),
    );
    let (ta, tb) =
        (safetensors::SafeTensors::deserialize(&ca).unwrap(), safetensors::SafeTensors::deserialize(&cb).unwrap());
    for tensor in ["parameters", "adam.m", "adam.v"] {
        assert!(ta.tensor(tensor).unwrap().data() == tb.tensor(tensor).unwrap().data(), "{name}: {tensor} differs");
    }
    // The loop state, but for the log, whose timings differ (its losses are compared below).
    let loop_state = |bytes: &[u8]| {
        let (_, meta) = safetensors::SafeTensors::read_metadata(bytes).unwrap();
        let mut meta = meta.metadata().clone().expect("the checkpoint holds the loop state");
        assert!(meta.remove("log").is_some(), "{name}: the checkpoint holds the log");
        meta
    };
    let state = loop_state(&cb);
    assert_eq!(loop_state(&ca), state, "{name}: the loop state differs");
    // Same losses and curriculum in the log (the seconds and images/s columns aside).
    let strip = |p: &Path| -> Vec<String> {
        let text = std::fs::read_to_string(p.join("log.csv")).unwrap();
        let header: Vec<&str> = text.lines().next().unwrap().split(',').collect();
        let keep: Vec<usize> =
            (0..header.len()).filter(|&i| !["seconds", "images_per_s"].contains(&header[i])).collect();
        text.lines().map(|l| keep.iter().map(|&i| l.split(',').nth(i).unwrap()).collect::<Vec<_>>().join(",")).collect()
    };
    assert_eq!(strip(&a), strip(&b), "{name}");
    assert_eq!(strip(&a).len(), 1 + straight.epochs.len(), "{name}: header and every epoch");
    // The board: the resumed run adds a file, and every epoch appears once, as in the straight run.
    let validation = |d: &Path| crate::board::scalars(d, "validation/loss");
    assert_eq!(validation(&a), validation(&b), "{name}: the board");
    assert_eq!(validation(&b).len(), straight.epochs.len(), "{name}: the board");
    assert_eq!(std::fs::read_dir(b.join("tb")).unwrap().count(), 2, "{name}: one event file per process");
    for file in also {
        assert_eq!(std::fs::read(a.join(file)).unwrap(), std::fs::read(b.join(file)).unwrap(), "{name}: {file}");
    }
    for d in [a, b] {
        std::fs::remove_dir_all(d).unwrap();
    }
    state
}

#[test]
fn resuming_continues_exactly() {
    resumes_exactly("autojoin", |out, epochs| tiny(method("autojoin"), epochs, out), &[], |_| {});
}

/// `--balance` and `--flip` keep no state: a resumed run draws and mirrors what a straight
/// one does (and they change what is trained: the model differs from one without them).
#[test]
fn a_balanced_flipped_run_resumes_exactly() {
    let config =
        |out: &Path, epochs| TrainConfig { flip: 0.5, balance: Some(4), ..tiny(method("standard"), epochs, out) };
    let model = |d: &Path| std::fs::read(d.join("model.safetensors")).unwrap();
    let mut first = None;
    resumes_exactly("balanced-flipped", config, &[], |b| first = Some(model(b)));
    let plain = run_dir("balanced-flipped-plain");
    train::train(&tiny(method("standard"), 1, &plain), None, DeviceChoice::Gpu, Start::New, &mut Quiet).unwrap();
    assert!(first != Some(model(&plain)), "--balance and --flip did nothing");
    std::fs::remove_dir_all(plain).unwrap();
}

/// Training on the lighting changes beside the paper's ops (`--ops paper,lighting`: 19 ops, past
/// the schedule's 16 counter indices per block of 15) resumes exactly and trains another model.
#[test]
fn a_run_on_the_lighting_ops_resumes_exactly() {
    let lit = |out: &Path, epochs| TrainConfig {
        ops: vec!["paper".into(), "lighting".into()],
        ..tiny(method("autojoin"), epochs, out)
    };
    let model = |d: &Path| std::fs::read(d.join("model.safetensors")).unwrap();
    let mut first = None;
    resumes_exactly_on(DeviceChoice::Cpu, "lighting-ops", lit, &[], |b| first = Some(model(b)));
    let plain = run_dir("lighting-ops-plain");
    train::train(&tiny(method("autojoin"), 1, &plain), None, DeviceChoice::Cpu, Start::New, &mut Quiet).unwrap();
    assert!(first != Some(model(&plain)), "--ops paper,lighting trained what the paper's 15 train");
    std::fs::remove_dir_all(plain).unwrap();
}

#[test]
fn resuming_on_the_native_cpu_backend_continues_exactly() {
    let config = |out: &Path, epochs| tiny(method("autojoin"), epochs, out);
    resumes_exactly_on(DeviceChoice::Cpu, "native-autojoin", config, &[], |_| {});
}

/// A program that resumes a run through the library with other settings than the run's is
/// refused, by kind and naming each one, before any work; a longer run of the same settings
/// goes on.
#[test]
fn a_resume_through_the_library_keeps_the_runs_settings() {
    let out = run_dir("library-resume");
    let config = tiny(method("standard"), 1, &out);
    train::train(&config, None, DeviceChoice::Cpu, Start::New, &mut Quiet).unwrap();
    let other = TrainConfig { epochs: 2, lr: 0.01, batch_size: 4, ..config.clone() };
    let err = train::train(&other, None, DeviceChoice::Cpu, Start::Resume, &mut Quiet).err().unwrap();
    let text = err.to_string();
    assert!(matches!(&err, autojoin::Error::Setting { name, .. } if name == "--resume"), "{err:?}");
    assert!(
        text.contains("--batch-size 4 (the run has 8)") && text.contains("--lr 0.01 (the run has 0.001)"),
        "{text}"
    );
    let again = train::train(&config, None, DeviceChoice::Cpu, Start::New, &mut Quiet).err().unwrap();
    assert!(matches!(again, autojoin::Error::RunFolder { .. }), "{again:?}");
    let longer = TrainConfig { epochs: 2, ..config };
    let outcome = train::train(&longer, None, DeviceChoice::Cpu, Start::Resume, &mut Quiet).unwrap();
    assert_eq!(outcome.epochs.iter().map(|e| e.epoch).collect::<Vec<_>>(), [1]);
    std::fs::remove_dir_all(out).unwrap();
}

/// The native backend's results depend on the data, batch and seed, not on its thread count:
/// the same AutoJoin run with one and with two threads writes the same model file, byte for
/// byte, and the same checkpoint tensors.
#[test]
fn models_trained_with_one_and_two_threads_are_byte_identical() {
    let runs: Vec<PathBuf> = ["1", "2"].iter().map(|t| run_dir(&format!("threads-{t}"))).collect();
    for (threads, out) in ["1", "2"].iter().zip(&runs) {
        let status = std::process::Command::new(env!("CARGO_BIN_EXE_autojoin"))
            .args(["--device", "cpu", "train", "--data", "synthetic:60", "--epochs", "2", "--batch-size", "8"])
            .args(["--no-eval", "--out"])
            .arg(out)
            .env("AUTOJOIN_THREADS", threads)
            .output()
            .unwrap();
        let stderr = String::from_utf8_lossy(&status.stderr);
        assert!(status.status.success(), "{threads} threads: {stderr}");
        let plural = if *threads == "1" { "1 thread)" } else { "2 threads)" };
        assert!(stderr.contains(plural), "the run names its threads: {stderr}");
    }
    let model = |d: &Path| std::fs::read(d.join("model.safetensors")).unwrap();
    assert!(model(&runs[0]) == model(&runs[1]), "the models trained with 1 and 2 threads differ");
    let checkpoints: Vec<Vec<u8>> =
        runs.iter().map(|d| std::fs::read(d.join("checkpoint.safetensors")).unwrap()).collect();
    let tensors: Vec<_> = checkpoints.iter().map(|c| safetensors::SafeTensors::deserialize(c).unwrap()).collect();
    for tensor in ["parameters", "adam.m", "adam.v"] {
        assert!(
            tensors[0].tensor(tensor).unwrap().data() == tensors[1].tensor(tensor).unwrap().data(),
            "{tensor} differs"
        );
    }
    for d in runs {
        std::fs::remove_dir_all(d).unwrap();
    }
}

/// At `--precision f16`, with the loss scale's state (steps since its last change) carried in the
/// checkpoint: it moves on with every step, and the resumed run continues the straight run's
/// (the helper compares the checkpoints' loop states).
#[test]
fn half_precision_resumes_exactly_with_its_loss_scale() {
    let config = |out: &Path, epochs| TrainConfig {
        precision: autojoin::graph::Precision::F16,
        ..tiny(method("autojoin"), epochs, out)
    };
    let scale_of = |d: &Path| {
        let bytes = std::fs::read(d.join("checkpoint.safetensors")).unwrap();
        let (_, meta) = safetensors::SafeTensors::read_metadata(&bytes).unwrap();
        meta.metadata().as_ref().and_then(|m| m.get("loss_scale").cloned())
    };
    let mut after_one = None;
    let state = resumes_exactly("autojoin-f16", config, &[], |b| after_one = scale_of(b));
    let after_one = after_one.expect("the checkpoint holds the loss scale");
    assert_ne!(Some(&after_one), state.get("loss_scale"), "the state moves on with every step");
}

/// AdvBN within phase 2 (its step program compiled afresh, Adam's moments from the checkpoint).
#[test]
fn advbn_resumes_exactly() {
    let config = |out: &Path, epochs| TrainConfig {
        advbn: AdvBnSettings { pretrain: 1, epochs, init_from: None },
        ..tiny(method("advbn"), 1, out)
    };
    resumes_exactly("advbn", config, &[], |_| {});
}

/// Shen et al. across a round: the levels chosen after round 1 drive round 2 alike.
#[test]
fn shen_resumes_exactly_across_rounds() {
    // Fewer frames than the others, as an epoch is a pass over 10 copies of each, and smaller
    // batches, as each round's end measures 75 perturbations over one batch of frames.
    let config = |out: &Path, rounds| TrainConfig {
        shen: ShenSettings { rounds, round_epochs: 1 },
        data: "synthetic:12".into(),
        batch_size: 2,
        ..tiny(method("shen"), 1, out)
    };
    resumes_exactly("shen", config, &["levels.csv"], |_| {});
}

#[test]
fn non_finite_labels_are_refused_before_training_starts() {
    let out = run_dir("nan-labels");
    let mut data = tiny_data();
    data.labels[3] = f32::NAN;
    let err = train::train(&tiny(method("standard"), 2, &out), Some(data), DeviceChoice::Gpu, Start::New, &mut Quiet)
        .err()
        .expect("must refuse");
    let msg = err.to_string();
    assert!(msg.contains("frame 3") && msg.contains("NaN"), "{msg}");
    assert!(!out.exists(), "nothing was started, so nothing is left");
}

#[test]
fn train_then_evaluate_end_to_end() {
    let out = run_dir("e2e");
    // Batches of 4: evaluation runs every case over two of them (the second padded).
    let config = TrainConfig { batch_size: 4, ..tiny(method("fsri"), 1, &out) };
    let outcome = train::train(&config, Some(tiny_data()), DeviceChoice::Gpu, Start::New, &mut Quiet).unwrap();
    assert_eq!(outcome.epochs.len(), 1);
    for f in ["config.json", "log.csv", "curves.png", "model.safetensors", "checkpoint.safetensors"] {
        assert!(out.join(f).exists(), "{f}");
    }
    let saved: TrainConfig = autojoin::run::RunDir::new(&out).read_config().unwrap();
    assert_eq!(saved, config, "config.json holds every setting");
    let settings = autojoin::run::RunDir::new(&out).settings().unwrap();
    assert_eq!(
        settings.recorded_backbone,
        Some(autojoin::models::Backbone::PilotNet),
        "config.json records the backbone"
    );
    let attacks = AttackSettings { epsilons: vec![0.0, 0.05], pgd_steps: 3, ..AttackSettings::default() };
    let request = EvalRequest {
        data: Some(tiny_data()),
        suites: Suite::ALL.to_vec(),
        limit: Some(5),
        attacks,
        ..EvalRequest::default()
    };
    let report = eval::evaluate(&out, request, DeviceChoice::Gpu, &mut |_, _, _| {}).unwrap();
    assert_eq!(report.cases.len(), 1 + 75 + 6 + 35 + 5 + 20 + 2 + 2);
    assert!(report.cases.iter().any(|c| c.name == "snow@5") && report.category(Suite::Rain).is_some());
    assert!(report.cases.iter().any(|c| c.name == "overexposure@5") && report.category(Suite::Lighting).is_some());
    assert_eq!(report.attacked_by.as_deref(), Some("white-box"));
    let ma = |name: &str| report.cases.iter().find(|c| c.name == name).unwrap().ma;
    assert_eq!(ma("fgsm@0"), ma("clean"), "an attack of radius 0 changes nothing");
    assert_eq!(ma("pgd@0"), ma("clean"));
    assert_eq!(report.frames, 5, "the limit applies, with a padded last batch");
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

/// A method's step program can fit one fixed batch: the mean of its total loss over
/// `WINDOW` consecutive steps falls below a quarter of the first step's within 100 steps (lr
/// 1e-3, batch 4, the same colour perturbations every step). It stops there: each method
/// needs 20-35 steps.
fn overfits_one_batch(name: &str) {
    const STEPS: usize = 100;
    const WINDOW: usize = 5;
    const FRACTION: f32 = 0.25;
    let m = method(name);
    let data = tiny_data();
    let frames: Vec<usize> = (0..4).collect();
    let mut config = TrainConfig { batch_size: frames.len(), ..tiny(m, 1, &run_dir(&format!("overfit-{name}"))) };
    let recipe = m.recipe();
    // The first step of the plan of the epoch the method's benchmark times over frames 0..4
    // (the frames themselves for most; Shen et al.'s mixes clean frames and factor copies;
    // AdvBN's is a phase-2 step).
    let epoch = recipe.benchmark(&mut config);
    let plans = m.plans();
    let step = plans.plan(&config, &frames, epoch, &plans.new_state()).unwrap().steps.remove(0);
    let batch = &step.frames;
    let adam = autojoin::ops::nn::adam::AdamConfig { lr: config.lr, ..Default::default() };
    let backend = DeviceChoice::Gpu.open().unwrap();
    let mut session = Session::new(backend, recipe.network(&config, batch.len()).unwrap(), 3, adam).unwrap();
    let input = InputStage::new(&mut session, &data, batch.len()).unwrap();
    recipe.compile(&config, &mut session, &input).unwrap();
    // The colour ops only: MaxUp trains on each image's worst copy, and a copy that destroys
    // the image (noise, blur or distortion at their top levels) leaves nothing to fit.
    let colour_ops = Schedule::autojoin(1).ops[..12].to_vec();
    let words = Schedule { hi: 0.5, ops: colour_ops, ..Schedule::autojoin(1) }.words(0, 0, batch.len() as u32);
    let mut losses = Vec::new();
    let fitted = |losses: &[f32]| {
        losses.len() >= WINDOW
            && losses[losses.len() - WINDOW..].iter().sum::<f32>() < FRACTION * WINDOW as f32 * losses[0]
    };
    while losses.len() < STEPS && !fitted(&losses) {
        session.reset_losses().unwrap();
        autojoin::train::run_step(&mut session, &input, &step, &words, &[]).unwrap();
        losses.push(session.losses().unwrap().iter().map(|(_, v)| v).sum::<f32>());
    }
    eprintln!("{name}: loss {} -> {} in {} steps", losses[0], losses.last().unwrap(), losses.len());
    assert!(
        fitted(&losses),
        "{name}: the loss did not fall below {FRACTION} of its start in {STEPS} steps: {losses:?}"
    );
}

/// One test per method, so that each reports on its own.
macro_rules! overfit_tests {
    ($($test:ident: $name:literal),* $(,)?) => {
        $(#[test] fn $test() { overfits_one_batch($name) })*
        /// The list above names every registered method.
        #[test]
        fn every_method_has_an_overfit_test() {
            let tested = [$($name),*];
            let methods: Vec<&str> = METHODS.iter().map(|m| m.name()).collect();
            assert_eq!(tested.to_vec(), methods, "add the new method to overfit_tests!");
        }
    };
}

overfit_tests! {
    standard_overfits_one_batch: "standard",
    fsri_overfits_one_batch: "fsri",
    autojoin_overfits_one_batch: "autojoin",
    autojoin_fuse_overfits_one_batch: "autojoin-fuse",
    maxup_overfits_one_batch: "maxup",
    augmix_overfits_one_batch: "augmix",
    augmax_overfits_one_batch: "augmax",
    shen_overfits_one_batch: "shen",
    advbn_overfits_one_batch: "advbn",
}

/// On a (briefly) trained model: attacked images stay in [0, 1] and within eps of the clean
/// ones; FGSM raises the model's loss over the clean loss, PGD raises it further; eps = 0 is the
/// identity. Both white-box, through the same crafter `eval` uses.
#[test]
fn attacks_stay_in_their_ball_and_raise_the_source_loss() {
    let out = run_dir("attack");
    train::train(&tiny(method("standard"), 3, &out), Some(tiny_data()), DeviceChoice::Gpu, Start::New, &mut Quiet)
        .unwrap();
    let data = tiny_data();
    let batch: Vec<usize> = (0..8).collect();
    let mut crafter = Crafter::new(&out, &data, batch.len(), DeviceChoice::Gpu).unwrap();
    let clean = crafter.craft(&batch, AttackMethod::Fgsm, 0.0, 1, 0).unwrap();
    let (_, clean_loss) = crafter.predict().unwrap();
    let eps = 0.03;
    let mut losses = Vec::new();
    for method in [AttackMethod::Fgsm, AttackMethod::Pgd] {
        let adversarial = crafter.craft(&batch, method, eps, 10, 7).unwrap();
        for (a, c) in adversarial.iter().zip(&clean) {
            assert!((0.0..=1.0).contains(a) && (a - c).abs() <= eps + 1e-6, "{method:?}: {a} from {c}");
        }
        crafter.set_images(&adversarial).unwrap();
        losses.push(crafter.predict().unwrap().1);
    }
    let expected = autojoin::frame::to_network(&data.images[..8 * autojoin::frame::LEN]);
    assert!(clean.iter().zip(&expected).all(|(a, b)| (a - b).abs() < 1e-6), "eps = 0 returns the clean batch");
    let (fgsm, pgd) = (losses[0], losses[1]);
    assert!(fgsm > clean_loss, "FGSM loss {fgsm} should exceed the clean loss {clean_loss}");
    assert!(pgd >= fgsm, "PGD loss {pgd} should reach at least FGSM's {fgsm}");
    std::fs::remove_dir_all(out).unwrap();
}
