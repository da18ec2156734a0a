//! Evaluation (docs/method.md): MA and MAE on the test split, clean and under the Single (15 ops x 5
//! levels), Combined (6), Unseen (7 corruptions x 5 severities; rain as an extra 5), Lighting (4
//! lighting changes x 5 severities) and attack suites, with every perturbed test image made on
//! the fly on the GPU from the clean one, batch by batch, never written to disk.

mod attack;
mod explain;
mod predict;
mod report;

use std::path::{Path, PathBuf};

use crate::data::{self, Dataset, Source, padded_batches};
use crate::device::DeviceChoice;
use crate::error::{Error, Result};
use crate::graph::Mode;
use crate::input::{InputStage, UnseenStage};
use crate::metrics::{BestPossible, Within, scores_of, synthetic_best_possible};
use crate::models::{self, EVALUATE, Session, TRAIN};
use crate::named::Named;
use crate::perturb::unseen::{self, Corruption, frost::Textures};
use crate::perturb::{self, Perturbation, Spec};
use crate::run::RunDir;

pub use attack::{AttackMethod, AttackSettings, AttackedImage, Crafter, EPSILONS, PGD_STEPS, attack_image, attack_ops};
pub use explain::{ExplainRequest, FigureRow, Saliency, figure, overlay, saliency};
pub use predict::{
    PredictionFormat, PredictionInput, PredictionRow, PredictionTable, Predictions, predict, predict_frames,
};
pub use report::{best_possible_line, render_chart, render_markdown, render_table, within_table};

/// The program that evaluates network inputs written by the host (attacked images).
const GIVEN_INPUT: &str = "given input";
/// The program that evaluates the Unseen corruptions of the batch.
const CORRUPTED: &str = "corrupted";

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Suite {
    Clean,
    Single,
    Combined,
    Unseen,
    Rain,
    Lighting,
    Fgsm,
    Pgd,
}

impl Suite {
    /// Every suite, in report order.
    pub const ALL: [Suite; 8] = [
        Suite::Clean,
        Suite::Single,
        Suite::Combined,
        Suite::Unseen,
        Suite::Rain,
        Suite::Lighting,
        Suite::Fgsm,
        Suite::Pgd,
    ];
    /// What `eval` runs unless told otherwise.
    pub const DEFAULT: &str = "clean,single,combined,unseen,lighting";

    pub fn parse_list(s: &str) -> Result<Vec<Suite>> {
        s.split(',')
            .map(|p| {
                Suite::ALL.into_iter().find(|suite| suite.name() == p.trim()).ok_or_else(|| {
                    let names: Vec<&str> = Suite::ALL.iter().map(|s| s.name()).collect();
                    Error::setting("--suite", format!("unknown suite {:?}: use {}", p.trim(), names.join(", ")))
                })
            })
            .collect()
    }
    pub fn name(self) -> &'static str {
        match self {
            Suite::Clean => "clean",
            Suite::Single => "single",
            Suite::Combined => "combined",
            Suite::Unseen => "unseen",
            Suite::Rain => "rain",
            Suite::Lighting => "lighting",
            Suite::Fgsm => "fgsm",
            Suite::Pgd => "pgd",
        }
    }
}

/// What every test image of a case gets.
#[derive(Clone, Debug)]
pub enum CaseInput {
    Perturb(Spec),
    Corrupt { corruption: Corruption, severity: u32 },
    Attack { method: AttackMethod, epsilon: f32 },
}

/// One test case: a suite, its name (`blur@3`, `combined_2`, `fgsm@0.05`), and its input.
#[derive(Clone, Debug)]
pub struct Case {
    pub suite: Suite,
    pub name: String,
    pub input: CaseInput,
}

pub fn cases(suites: &[Suite], attacks: &AttackSettings) -> Vec<Case> {
    let mut out = Vec::new();
    let perturbed = |suite, name: String, spec| Case { suite, name, input: CaseInput::Perturb(spec) };
    for &suite in suites {
        match suite {
            Suite::Clean => out.push(perturbed(suite, "clean".into(), Spec::IDENTITY)),
            Suite::Single | Suite::Lighting => {
                let ops: &[Perturbation] =
                    if suite == Suite::Single { &Perturbation::PAPER } else { &Perturbation::LIGHTING };
                for &op in ops {
                    for (level, c) in op.levels().into_iter().enumerate() {
                        out.push(perturbed(suite, format!("{}@{}", op.name(), level + 1), op.spec(c)));
                    }
                }
            }
            Suite::Combined => {
                for case in 1..=6 {
                    out.push(perturbed(suite, format!("combined_{case}"), perturb::combined(case).expect("1..=6")));
                }
            }
            Suite::Unseen | Suite::Rain => {
                let corruptions: &[Corruption] =
                    if suite == Suite::Unseen { &Corruption::UNSEEN } else { &[Corruption::Rain] };
                for &corruption in corruptions {
                    for severity in unseen::SEVERITIES {
                        let input = CaseInput::Corrupt { corruption, severity };
                        out.push(Case { suite, name: unseen::case_name(corruption, severity), input });
                    }
                }
            }
            Suite::Fgsm | Suite::Pgd => {
                let method = if suite == Suite::Fgsm { AttackMethod::Fgsm } else { AttackMethod::Pgd };
                for &epsilon in &attacks.epsilons {
                    let input = CaseInput::Attack { method, epsilon };
                    out.push(Case { suite, name: format!("{}@{epsilon}", method.name()), input });
                }
            }
        }
    }
    out
}

#[derive(Clone, Debug)]
pub struct CaseResult {
    pub suite: Suite,
    pub name: String,
    pub ma: f64,
    pub mae: f64,
    /// None in reports written before it was recorded.
    pub within: Option<Within>,
    /// The throttle's mean absolute error, where the model predicts one and the frames record
    /// it (the recording's unit).
    pub throttle_mae: Option<f64>,
    /// Each test frame's error e, in the test split's order (what a paired comparison of two
    /// models on the same frames needs); None where not kept.
    pub errors: Option<Vec<f32>>,
}

/// All case results plus category means (Single = mean of its 75 cases, Combined of 6).
#[derive(Clone, Debug)]
pub struct Report {
    pub run: PathBuf,
    pub method: String,
    pub frames: usize,
    pub cases: Vec<CaseResult>,
    /// Who crafted the attack suites: `white-box`, or the source run (transfer).
    pub attacked_by: Option<String>,
    /// The best clean scores possible on these frames, where the source says.
    pub best_possible: Option<BestPossible>,
}

impl Report {
    /// Accuracy within each threshold, the mean over `suite`'s cases (None if any lacks it).
    pub fn within(&self, suite: Suite) -> Option<Within> {
        let c: Vec<Within> = self.cases.iter().filter(|c| c.suite == suite).map(|c| c.within).collect::<Option<_>>()?;
        (!c.is_empty()).then(|| std::array::from_fn(|t| c.iter().map(|w| w[t]).sum::<f64>() / c.len() as f64))
    }

    pub fn category(&self, suite: Suite) -> Option<(f64, f64)> {
        let c: Vec<&CaseResult> = self.cases.iter().filter(|c| c.suite == suite).collect();
        (!c.is_empty()).then(|| {
            let n = c.len() as f64;
            (c.iter().map(|r| r.ma).sum::<f64>() / n, c.iter().map(|r| r.mae).sum::<f64>() / n)
        })
    }

    /// The throttle's MAE, the mean over `suite`'s cases (None where a case has none).
    pub fn throttle_mae(&self, suite: Suite) -> Option<f64> {
        let c: Vec<f64> =
            self.cases.iter().filter(|c| c.suite == suite).map(|c| c.throttle_mae).collect::<Option<_>>()?;
        (!c.is_empty()).then(|| c.iter().sum::<f64>() / c.len() as f64)
    }

    /// MA per Single op, Unseen corruption and lighting change (the mean over its levels) and per Combined or
    /// attack case (each ε its own), in suite order: (suite, name, MA).
    pub fn by_perturbation(&self) -> Vec<(Suite, String, f64)> {
        let mut groups: Vec<(Suite, &str, Vec<f64>)> = Vec::new();
        for c in self.cases.iter().filter(|c| c.suite != Suite::Clean) {
            let levels = matches!(c.suite, Suite::Single | Suite::Unseen | Suite::Rain | Suite::Lighting);
            let name = if levels { c.name.split('@').next().unwrap_or(&c.name) } else { &c.name };
            match groups.iter_mut().find(|(s, n, _)| *s == c.suite && *n == name) {
                Some((_, _, v)) => v.push(c.ma),
                None => groups.push((c.suite, name, vec![c.ma])),
            }
        }
        groups.sort_by_key(|(s, _, _)| Suite::ALL.iter().position(|a| a == s));
        groups.into_iter().map(|(s, n, v)| (s, n.to_string(), v.iter().sum::<f64>() / v.len() as f64)).collect()
    }

    /// As `report.json` holds it: categories and cases, without each frame's error.
    pub fn to_json(&self) -> serde_json::Value {
        self.json(false)
    }

    /// [`Report::to_json`] with each case's per-frame errors (what `compare` keeps).
    pub fn to_json_with_errors(&self) -> serde_json::Value {
        self.json(true)
    }

    fn json(&self, errors: bool) -> serde_json::Value {
        let cats: serde_json::Map<String, serde_json::Value> = Suite::ALL
            .into_iter()
            .filter_map(|s| {
                self.category(s).map(|(ma, mae)| {
                    let mut category = serde_json::json!({"ma": ma, "mae": mae});
                    if let Some(t) = self.throttle_mae(s) {
                        category["throttle_mae"] = t.into();
                    }
                    (s.name().to_string(), category)
                })
            })
            .collect();
        serde_json::json!({
            "run": self.run.display().to_string(),
            "method": self.method,
            "test_frames": self.frames,
            "categories": cats,
            "attacked_by": self.attacked_by,
            "best_possible": self.best_possible,
            "cases": self.cases.iter().map(|c| {
                let mut case = serde_json::json!({
                    "suite": c.suite.name(), "name": c.name, "ma": c.ma, "mae": c.mae, "within": c.within
                });
                if let Some(t) = c.throttle_mae {
                    case["throttle_mae"] = t.into();
                }
                if let Some(e) = c.errors.as_ref().filter(|_| errors) {
                    case["errors"] = e.clone().into();
                }
                case
            }).collect::<Vec<_>>(),
        })
    }
}

impl Report {
    /// A report back from [`Report::to_json`] (the cases; categories are recomputed from them).
    pub fn from_json(v: &serde_json::Value) -> Result<Report> {
        let bad = |what: &str| Error::invalid(format!("a report without a valid {what}"));
        let text = |v: &serde_json::Value, k: &str| v.get(k).and_then(|x| x.as_str()).map(str::to_string);
        let cases = v
            .get("cases")
            .and_then(|c| c.as_array())
            .ok_or_else(|| bad("case list"))?
            .iter()
            .map(|c| {
                let suite = Suite::parse_list(&text(c, "suite").ok_or_else(|| bad("suite"))?)?[0];
                let number = |k: &str| c.get(k).and_then(|x| x.as_f64()).ok_or_else(|| bad(k));
                Ok(CaseResult {
                    suite,
                    name: text(c, "name").ok_or_else(|| bad("case name"))?,
                    ma: number("ma")?,
                    mae: number("mae")?,
                    within: serde_json::from_value(c.get("within").cloned().unwrap_or_default()).ok().flatten(),
                    throttle_mae: c.get("throttle_mae").and_then(|x| x.as_f64()),
                    errors: serde_json::from_value(c.get("errors").cloned().unwrap_or_default()).ok().flatten(),
                })
            })
            .collect::<Result<Vec<_>>>()?;
        Ok(Report {
            run: PathBuf::from(text(v, "run").ok_or_else(|| bad("run"))?),
            method: text(v, "method").ok_or_else(|| bad("method"))?,
            frames: v.get("test_frames").and_then(|x| x.as_u64()).ok_or_else(|| bad("frame count"))? as usize,
            cases,
            attacked_by: text(v, "attacked_by"),
            best_possible: serde_json::from_value(v.get("best_possible").cloned().unwrap_or_default()).ok().flatten(),
        })
    }
}

/// The network of a run, for inference: encoder and head at `batch`, best weights loaded.
pub fn load_model(run: &Path, batch: usize, device: DeviceChoice) -> Result<Session> {
    load_net(run, regression_net(run, batch)?, device)
}

/// `net` (the run's [`regression_net`]) with the run's best weights, ready to evaluate.
fn load_net(run: &Path, net: models::Net, device: DeviceChoice) -> Result<Session> {
    let mut session = Session::new(device.open()?, net, 0, Default::default())?;
    let weights = RunDir::new(run).load_model(&session.built.graph.params)?;
    session.set_parameters(&weights)?;
    session.drop_program(TRAIN);
    Ok(session)
}

/// The network of a run's model (encoder and head) at `batch`, untrained.
pub fn regression_net(run: &Path, batch: usize) -> Result<models::Net> {
    RunDir::new(run).settings()?.inference_net(batch)
}

/// What to evaluate a run on.
#[derive(Clone, Debug)]
pub struct EvalRequest {
    /// An embedding program's own frames (its test split is used), instead of the run's data.
    pub data: Option<Dataset>,
    /// Another source, all of it test data, instead of the run's data.
    pub source: Option<String>,
    pub suites: Vec<Suite>,
    /// At most this many test frames.
    pub limit: Option<usize>,
    /// How `source` is read (the run's own data is read as it was for training, skipping bad
    /// entries too when `load.skip_bad`).
    pub load: data::LoadOptions,
    pub attacks: AttackSettings,
    /// ImageNet-C's frost textures (`frost1.png` .. `frost5.jpg`) instead of the project's own.
    pub frost_textures: Option<PathBuf>,
}

impl Default for EvalRequest {
    fn default() -> Self {
        EvalRequest {
            data: None,
            source: None,
            suites: Suite::parse_list(Suite::DEFAULT).expect("the default suites parse"),
            limit: None,
            load: data::LoadOptions::default(),
            attacks: AttackSettings::default(),
            frost_textures: None,
        }
    }
}

/// Evaluate the best model of `run` as `request` says, calling `progress(k, n, case)` before
/// each case.
pub fn evaluate(
    run: &Path,
    request: EvalRequest,
    device: DeviceChoice,
    progress: &mut dyn FnMut(usize, usize, &str),
) -> Result<Report> {
    request.attacks.validate()?;
    let all_cases = cases(&request.suites, &request.attacks);
    let corrupted = all_cases.iter().any(|c| matches!(c.input, CaseInput::Corrupt { .. }));
    // Textures are read (and a bad folder refused) before any work.
    let textures = if corrupted { Some(Textures::load(request.frost_textures.as_deref())?) } else { None };
    // A run folder another process writes (a training) is refused before any work.
    drop(RunDir::new(run).lock()?);
    let config = RunDir::new(run).settings()?;
    if request.source.is_some() && request.load.cameras == data::Cameras::All {
        return Err(Error::setting(
            "--cameras",
            "--cameras all is for training (side cameras' labels are moved by an offset); evaluation uses the center camera",
        ));
    }
    // `source`: where the frames came from, when a source named them (an embedding program's own
    // frames have none).
    let (data, test, source) = match (request.data, request.source) {
        (Some(d), _) => {
            let test = config.splits(&d)?.test;
            (d, test, None)
        }
        (None, Some(s)) => {
            // Another source: all of it is test data.
            let source = Source::parse(&s)?;
            let (d, _) = data::load(&source, &config.feeding(&request.load)?)?;
            let all = (0..d.len()).collect();
            (d, all, Some(source))
        }
        (None, None) => {
            let source = Source::parse(&config.data)?;
            let skip_bad = request.load.skip_bad || config.load.skip_bad;
            config.feeding(&request.load)?;
            let (d, _) = data::load(&source, &data::LoadOptions { skip_bad, ..config.load.clone() })?;
            let test = config.splits(&d)?.test;
            (d, test, Some(source))
        }
    };
    let test: Vec<usize> = test.into_iter().take(request.limit.unwrap_or(usize::MAX)).collect();
    if test.is_empty() {
        return Err(Error::invalid("no test frames to evaluate"));
    }
    // The synthetic set knows how well any model can do on its frames.
    let best_possible = match source {
        Some(Source::Synthetic { seed, .. }) => Some(synthetic_best_possible(seed, test.iter().copied())),
        _ => None,
    };
    let test_set = data.subset(&test);
    let local: Vec<usize> = (0..test_set.len()).collect();
    let batch = config.batch_size.min(test_set.len()).max(1);
    let mut session = load_model(run, batch, device)?;
    let input = InputStage::new(&mut session, &test_set, batch)?;
    let net = session.net;
    let ops = [input.ops(&session, false), session.forward_ops(Mode::Eval)].concat();
    session.compile(EVALUATE, &ops)?;
    // Attacked images come from the source model as network inputs: forward only.
    session.compile(GIVEN_INPUT, &session.forward_ops(Mode::Eval))?;
    let unseen_stage = match textures {
        Some(textures) => {
            let stage = UnseenStage::new(&mut session, batch, textures)?;
            let ops = [vec![input.gather_op(), stage.op(&input, &session)], session.forward_ops(Mode::Eval)].concat();
            session.compile(CORRUPTED, &ops)?;
            Some(stage)
        }
        None => None,
    };
    let batches = padded_batches(&local, batch);
    let attacked = all_cases.iter().any(|c| matches!(c.input, CaseInput::Attack { .. }));
    let source_run = request.attacks.from.clone().unwrap_or_else(|| run.to_path_buf());
    let mut crafter = if attacked { Some(Crafter::new(&source_run, &test_set, batch, device)?) } else { None };
    let mut results = Vec::new();
    for (k, case) in all_cases.iter().enumerate() {
        progress(k, all_cases.len(), &case.name);
        let mut predictions = Vec::with_capacity(test_set.len());
        let mut throttles = Vec::new();
        for (bi, (indices, real)) in batches.iter().enumerate() {
            // Each test image its own random stream, the same for every model evaluated.
            let key = |i: usize| perturb::rng::rng_key(k as u32, bi as u32, i as u32);
            input.set_batch(&mut session, indices)?;
            match (&case.input, crafter.as_mut()) {
                (&CaseInput::Corrupt { corruption, severity }, _) => {
                    let stage = unseen_stage.as_ref().expect("a stage is made when a case corrupts");
                    let keys: Vec<u32> = (0..batch).map(key).collect();
                    stage.set(&mut session, corruption, severity, &keys)?;
                    session.run(CORRUPTED)?;
                }
                (CaseInput::Perturb(spec), _) => {
                    let specs: Vec<Spec> = (0..batch).map(|i| spec.with_noise_key(key(i))).collect();
                    input.set_fixed_specs(&mut session, &specs)?;
                    session.evaluate()?;
                }
                (CaseInput::Attack { method, epsilon }, Some(crafter)) => {
                    let images = crafter.craft(indices, *method, *epsilon, request.attacks.pgd_steps, key(0))?;
                    session.set_images(&images, None)?;
                    session.run(GIVEN_INPUT)?;
                }
                (CaseInput::Attack { .. }, None) => unreachable!("a crafter is made when a case attacks"),
            }
            predictions.extend_from_slice(&session.read(net.angle)?[..*real]);
            if let Some(t) = net.throttle {
                throttles.extend_from_slice(&session.read(t)?[..*real]);
            }
        }
        let errors = crate::metrics::errors(&predictions, &test_set.labels);
        let (ma, mae, within) = scores_of(&errors);
        let errors = errors.into_iter().map(|e| e as f32).collect();
        let throttle_mae = match &test_set.throttle {
            Some(recorded) if !throttles.is_empty() => Some(crate::metrics::mean_absolute_error(&throttles, recorded)),
            _ => None,
        };
        let (suite, name) = (case.suite, case.name.clone());
        results.push(CaseResult { suite, name, ma, mae, within: Some(within), throttle_mae, errors: Some(errors) });
    }
    let attacked_by = attacked.then(|| match &request.attacks.from {
        Some(from) => format!("transfer from {}", from.display()),
        None => "white-box".to_string(),
    });
    Ok(Report {
        run: run.to_path_buf(),
        method: config.method,
        frames: test_set.len(),
        cases: results,
        attacked_by,
        best_possible,
    })
}

/// Write `report.md`, `report.json` and `report.png` into the run folder together: a write
/// that fails (or a kill) replaces none of them.
pub fn write_reports(report: &Report) -> Result<()> {
    write_reports_with(report, &[])
}

/// [`write_reports`] and `extra` files beside them, all together, holding the run folder's lock
/// (temporary files an interrupted write left there are removed first).
pub fn write_reports_with(report: &Report, extra: &[(&Path, &[u8])]) -> Result<()> {
    let dir = RunDir::new(&report.run);
    let _lock = dir.lock()?;
    dir.remove_stale_temporaries()?;
    let [md, json, png] = crate::run::REPORT_FILES.map(|f| report.run.join(f));
    let text = serde_json::to_string_pretty(&report.to_json()).expect("reports serialise");
    let chart = render_chart(report).encode(&png)?;
    let markdown = render_markdown(report);
    let mut files: Vec<(&Path, &[u8])> = vec![(&md, markdown.as_bytes()), (&json, text.as_bytes()), (&png, &chart)];
    files.extend_from_slice(extra);
    crate::fsutil::write_all_atomic(&files)
}
