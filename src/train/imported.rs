//! Training from a model trained elsewhere (`--init-from onnx:PATH`): its settings as a
//! section of `config.json`, their checks, and the model read once for the run.

use super::config::{Section, Start, TrainConfig};
use crate::error::{Error, Result};
use crate::run::{Contract, RunDir};

/// The imported model's settings, which every method but AdvBN takes (`--init-from onnx:PATH`
/// is AdvBN's `--init-from RUN` for the others; the CLI tells them apart by the prefix).
impl Section for Contract {
    const NAME: &'static str = "onnx";
    const FLAGS: &'static [(&'static str, &'static str)] = &[
        // The flag with the prefix that tells it from AdvBN's `--init-from RUN`.
        ("--init-from onnx:", "path"),
        ("--input-scale", "input_scale"),
        ("--input-mean", "input_mean"),
        ("--input-std", "input_std"),
        ("--angle-unit", "angle_unit"),
        ("--angle-max", "angle_max"),
        ("--encoder-output", "encoder_output"),
    ];
}

impl TrainConfig {
    /// The imported model's settings: given only with a model (`--init-from onnx:PATH`), and
    /// for a method that trains one.
    pub(super) fn check_imported(&self) -> Result<()> {
        let Some(path) = &self.onnx.path else {
            let defaults = TrainConfig { onnx: Contract::default(), ..self.clone() };
            return match self.differences(&defaults)?.first() {
                Some((flag, _, _)) => Err(Error::setting(
                    flag,
                    format!("{flag} describes an imported model; give one with --init-from onnx:PATH"),
                )),
                None => Ok(()),
            };
        };
        if self.method.name() == "advbn" {
            return Err(Error::setting(
                "--init-from",
                "--method advbn trains PilotNet or ResNet-50 with BatchNorm after every convolution; it does not start from an imported model",
            ));
        }
        if self.throttle() {
            return Err(Error::setting(
                "--outputs",
                "--outputs steering,throttle: an imported model predicts steering alone here",
            ));
        }
        if self.model != crate::models::Model::default() {
            return Err(Error::setting(
                "--model",
                "--model names autojoin's own layers; an imported model brings its own (drop --model)",
            ));
        }
        if !path.is_file() {
            return Err(Error::setting("--init-from", format!("--init-from onnx:{}: no such file", path.display())));
        }
        self.onnx.check()
    }

    /// This config with its imported model read (for a resume, the run folder's copy, which
    /// must be the file given), and the file's bytes for the run folder; itself where it has none.
    pub fn reading_model(&self, run: &RunDir, start: Start) -> Result<(TrainConfig, Option<Vec<u8>>)> {
        let Some(path) = &self.onnx.path else { return Ok((self.clone(), None)) };
        let bytes = std::fs::read(path).map_err(|e| Error::io(path, e))?;
        if start == Start::Resume {
            let copy = run.file(crate::run::SOURCE_ONNX);
            if std::fs::read(&copy).map_err(|e| Error::io(&copy, e))? != bytes {
                return Err(Error::setting(
                    "--init-from",
                    format!(
                        "--init-from onnx:{}: the file differs from the one the run started from ({}); a resume keeps the run's model",
                        path.display(),
                        copy.display()
                    ),
                ));
            }
        }
        let imported = self.onnx.read(&bytes, path)?.load();
        Ok((TrainConfig { imported: Some(imported), ..self.clone() }, Some(bytes)))
    }

    /// The layers this run's model has: the imported model's, or `--model`'s.
    pub fn backbone(&self) -> Result<crate::models::Backbone> {
        match (&self.onnx.path, self.imported) {
            (None, _) => Ok(self.model.backbone()),
            (Some(_), Some(imported)) => Ok(imported),
            (Some(path), None) => {
                Err(Error::invalid(format!("the model of --init-from onnx:{} was not read", path.display())))
            }
        }
    }
}
