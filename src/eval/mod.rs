//! Evaluation (DESIGN §4): MA and MAE on the test split, clean and under the Single (15 ops x 5
//! levels) and Combined (6) suites, with every perturbed test image made on the fly on the GPU
//! from the clean one, batch by batch, never written to disk.

mod report;

use std::path::{Path, PathBuf};

use crate::data::{self, Dataset, Source, Splits, padded_batches};
use crate::device::DeviceChoice;
use crate::error::{Error, Result};
use crate::graph::Mode;
use crate::input::InputStage;
use crate::nn::{self, EVALUATE, Objective, Session, TRAIN};
use crate::perturb::{self, Perturbation, Spec};
use crate::run::RunDir;

pub use report::{render_chart, render_markdown, render_table};

/// Error thresholds of MA, in the unit of e = ERROR_SCALE |prediction - label|.
pub const THRESHOLDS: [f32; 6] = [1.5, 3.0, 7.5, 15.0, 30.0, 75.0];
/// The paper's error unit: e = 15 |y' - y| in label units (the authors' round 15 for the 15.06
/// steering ratio of [`data::STEERING_RATIO`]; we follow the paper so MA/MAE compare with it).
pub const ERROR_SCALE: f64 = 15.0;

/// (MA, MAE): MA = mean over the thresholds of 100 P(e <= tau), MAE = mean e, e = 15 |y' - y|.
pub fn metrics(predictions: &[f32], labels: &[f32]) -> (f64, f64) {
    let errors: Vec<f64> =
        predictions.iter().zip(labels).map(|(&p, &l)| ERROR_SCALE * (p as f64 - l as f64).abs()).collect();
    let n = errors.len().max(1) as f64;
    let ma =
        THRESHOLDS.iter().map(|&t| 100.0 * errors.iter().filter(|&&e| e <= t as f64).count() as f64 / n).sum::<f64>()
            / THRESHOLDS.len() as f64;
    (ma, errors.iter().sum::<f64>() / n)
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Suite {
    Clean,
    Single,
    Combined,
}

impl Suite {
    pub fn parse_list(s: &str) -> Result<Vec<Suite>> {
        s.split(',')
            .map(|p| match p.trim() {
                "clean" => Ok(Suite::Clean),
                "single" => Ok(Suite::Single),
                "combined" => Ok(Suite::Combined),
                other => Err(Error::invalid(format!("unknown suite {other:?}: use clean, single, combined"))),
            })
            .collect()
    }
    pub fn name(self) -> &'static str {
        match self {
            Suite::Clean => "clean",
            Suite::Single => "single",
            Suite::Combined => "combined",
        }
    }
}

/// One test case: a suite, its name (`blur@3`, `combined_2`), and the spec every test image gets.
#[derive(Clone, Debug)]
pub struct Case {
    pub suite: Suite,
    pub name: String,
    pub spec: Spec,
}

pub fn cases(suites: &[Suite]) -> Vec<Case> {
    let mut out = Vec::new();
    for &suite in suites {
        match suite {
            Suite::Clean => out.push(Case { suite, name: "clean".into(), spec: Spec::IDENTITY }),
            Suite::Single => {
                for op in Perturbation::ALL {
                    for (level, c) in op.levels().into_iter().enumerate() {
                        out.push(Case { suite, name: format!("{}@{}", op.name(), level + 1), spec: op.spec(c) });
                    }
                }
            }
            Suite::Combined => {
                for case in 1..=6 {
                    out.push(Case {
                        suite,
                        name: format!("combined_{case}"),
                        spec: perturb::combined(case).expect("1..=6"),
                    });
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
}

/// All case results plus category means (Single = mean of its 75 cases, Combined of 6).
#[derive(Clone, Debug)]
pub struct Report {
    pub run: PathBuf,
    pub method: String,
    pub frames: usize,
    pub cases: Vec<CaseResult>,
}

impl Report {
    pub fn category(&self, suite: Suite) -> Option<(f64, f64)> {
        let c: Vec<&CaseResult> = self.cases.iter().filter(|c| c.suite == suite).collect();
        (!c.is_empty()).then(|| {
            let n = c.len() as f64;
            (c.iter().map(|r| r.ma).sum::<f64>() / n, c.iter().map(|r| r.mae).sum::<f64>() / n)
        })
    }

    pub fn to_json(&self) -> serde_json::Value {
        let cats: serde_json::Map<String, serde_json::Value> = [Suite::Clean, Suite::Single, Suite::Combined]
            .into_iter()
            .filter_map(|s| {
                self.category(s).map(|(ma, mae)| (s.name().to_string(), serde_json::json!({"ma": ma, "mae": mae})))
            })
            .collect();
        serde_json::json!({
            "run": self.run.display().to_string(),
            "method": self.method,
            "test_frames": self.frames,
            "categories": cats,
            "cases": self.cases.iter().map(|c| serde_json::json!({
                "suite": c.suite.name(), "name": c.name, "ma": c.ma, "mae": c.mae
            })).collect::<Vec<_>>(),
        })
    }
}

/// The network of a run, for inference: encoder and head at `batch`, best weights loaded.
pub fn load_model(run: &Path, batch: usize, device: DeviceChoice) -> Result<Session> {
    let mut session = Session::new(device.open()?, nn::pilotnet(batch, Objective::Regression)?, 0, Default::default())?;
    let weights = RunDir::new(run).load_model(&session.built.graph.params)?;
    session.set_parameters(&weights)?;
    session.drop_program(TRAIN);
    Ok(session)
}

/// Evaluate the best model of `run` on its test split (from its own config) or on `data`.
pub fn evaluate(
    run: &Path,
    data: Option<Dataset>,
    source: Option<&str>,
    suites: &[Suite],
    limit: Option<usize>,
    device: DeviceChoice,
    skip_bad: bool,
    progress: &mut dyn FnMut(usize, usize, &str),
) -> Result<Report> {
    let config = RunDir::new(run).settings()?;
    let (data, test) = match (data, source) {
        (Some(d), _) => {
            let test = Splits::new(d.len(), config.seed).test;
            (d, test)
        }
        (None, Some(s)) => {
            // Another source: all of it is test data.
            let (d, _) = data::load(&Source::parse(s)?, skip_bad)?;
            let all = (0..d.len()).collect();
            (d, all)
        }
        (None, None) => {
            let (d, _) = data::load(&Source::parse(&config.data)?, skip_bad || config.skip_bad)?;
            let test = Splits::new(d.len(), config.seed).test;
            (d, test)
        }
    };
    let test: Vec<usize> = test.into_iter().take(limit.unwrap_or(usize::MAX)).collect();
    if test.is_empty() {
        return Err(Error::invalid("no test frames to evaluate"));
    }
    let test_set = data.subset(&test);
    let local: Vec<usize> = (0..test_set.len()).collect();
    let batch = config.batch_size.min(test_set.len()).max(1);
    let mut session = load_model(run, batch, device)?;
    let input = InputStage::new(&mut session, &test_set)?;
    let net = session.net;
    let ops = [input.ops(&session, false), session.forward_ops(Mode::Eval)].concat();
    session.compile(EVALUATE, &ops)?;
    let batches = padded_batches(&local, batch);
    let all_cases = cases(suites);
    let mut results = Vec::new();
    for (k, case) in all_cases.iter().enumerate() {
        progress(k, all_cases.len(), &case.name);
        let mut predictions = Vec::with_capacity(test_set.len());
        for (bi, (indices, real)) in batches.iter().enumerate() {
            // Each test image its own noise stream, the same for every model evaluated.
            let specs: Vec<Spec> = (0..batch)
                .map(|i| case.spec.with_noise_key(perturb::rng::rng_key(k as u32, bi as u32, i as u32)))
                .collect();
            input.set_fixed_specs(&mut session, &specs)?;
            input.set_batch(&mut session, indices)?;
            session.evaluate()?;
            predictions.extend_from_slice(&session.read(net.angle)?[..*real]);
        }
        let (ma, mae) = metrics(&predictions, &test_set.labels);
        results.push(CaseResult { suite: case.suite, name: case.name.clone(), ma, mae });
    }
    Ok(Report { run: run.to_path_buf(), method: config.method, frames: test_set.len(), cases: results })
}

/// Write `report.md`, `report.json` and `report.png` into the run folder.
pub fn write_reports(report: &Report) -> Result<()> {
    crate::fsutil::write_atomic(&report.run.join("report.md"), render_markdown(report).as_bytes())?;
    crate::fsutil::write_json(&report.run.join("report.json"), &report.to_json())?;
    render_chart(report).save(&report.run.join("report.png"))
}

/// Steering angles (wheel degrees) of image files, preprocessed as in training.
pub fn predict(run: &Path, images: &[PathBuf], device: DeviceChoice) -> Result<Vec<f32>> {
    if images.is_empty() {
        return Err(Error::invalid("no images given"));
    }
    let mut session = load_model(run, images.len(), device)?;
    let mut batch = Vec::with_capacity(images.len() * crate::frame::LEN);
    for path in images {
        let (w, h, rgb) = crate::plot::load_rgb(path)?;
        let img = image::RgbImage::from_raw(w as u32, h as u32, rgb).expect("decoded sizes match");
        let small =
            image::imageops::thumbnail(&img, crate::frame::WIDTH as u32, crate::frame::HEIGHT as u32).into_raw();
        // HWC u8 to CHW f32 in [0, 1], as the perturbation pipeline writes the network input.
        for c in 0..3 {
            batch.extend(small.chunks_exact(3).map(|p| p[c] as f32 / 255.0));
        }
    }
    session.set_images(&batch, None)?;
    session.set_labels(&vec![0.0; images.len()])?;
    session.evaluate()?;
    Ok(session.read(session.net.angle)?.iter().map(|a| a * data::STEERING_RATIO).collect())
}
