//! How a model trained elsewhere reads images and writes angles (its input's scale and
//! normalisation, its output's unit, where its encoder ends): given with the flags that import
//! it, kept in the run's `config.json` (the section `onnx`), so that every later reader feeds
//! the model as it was trained.

use crate::error::{Error, Result};
use crate::graph::Units;

/// `--angle-unit`: what an imported model's output means.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum AngleUnit {
    /// Road-wheel degrees, the label unit.
    #[default]
    Degrees,
    /// Road-wheel radians.
    Radians,
    /// Steering-wheel degrees (road-wheel degrees times the steering ratio).
    WheelDegrees,
    /// In [-1, 1], 1 being `--angle-max` road-wheel degrees (DonkeyCar's pilots).
    Normalised,
}

crate::named::impl_named!(AngleUnit {
    Degrees = "degrees": "road-wheel degrees (the label unit)",
    Radians = "radians": "road-wheel radians",
    WheelDegrees = "wheel-degrees": "steering-wheel degrees (road-wheel degrees x 15.06)",
    Normalised = "normalised": "in [-1, 1]; 1 is --angle-max road-wheel degrees",
});

/// How an imported model reads images and writes angles: its input is
/// `(input_scale x - input_mean) / input_std` per RGB channel of a frame x in [0, 1], its output
/// an angle in `angle_unit`. `config.json` keeps it as the section `onnx`, with the file the
/// model came from.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Contract {
    /// The ONNX file the run's model started from (`train --init-from onnx:PATH`, or the model
    /// an evaluation imported); none for autojoin's own models.
    pub path: Option<std::path::PathBuf>,
    pub input_scale: f32,
    /// One value per channel (R, G, B).
    pub input_mean: Vec<f32>,
    pub input_std: Vec<f32>,
    pub angle_unit: AngleUnit,
    /// With `angle_unit` normalised: the road-wheel degrees of an output of 1.
    pub angle_max: Option<f32>,
    /// The tensor where the encoder ends (none: the input of the model's first flatten).
    pub encoder_output: Option<String>,
}

impl Default for Contract {
    fn default() -> Self {
        Contract {
            path: None,
            input_scale: 1.0,
            input_mean: vec![0.0; 3],
            input_std: vec![1.0; 3],
            angle_unit: AngleUnit::Degrees,
            angle_max: None,
            encoder_output: None,
        }
    }
}

impl Contract {
    /// Refuse values that cannot describe a model, naming the flag.
    pub fn check(&self) -> Result<()> {
        let three = |flag: &str, values: &[f32]| -> Result<[f32; 3]> {
            match values {
                [v] => Ok([*v; 3]),
                [r, g, b] => Ok([*r, *g, *b]),
                _ => {
                    Err(Error::setting(flag, format!("{flag} takes one value or three (R,G,B), not {}", values.len())))
                }
            }
        };
        let std = three("--input-std", &self.input_std)?;
        three("--input-mean", &self.input_mean)?;
        if std.iter().any(|s| !(s.is_finite() && *s > 0.0)) || !(self.input_scale.is_finite() && self.input_scale > 0.0)
        {
            return Err(Error::setting("--input-std", "--input-scale and --input-std must be positive numbers"));
        }
        match (self.angle_unit, self.angle_max) {
            (AngleUnit::Normalised, None) => Err(Error::setting(
                "--angle-max",
                "--angle-unit normalised needs --angle-max DEGREES (the angle of an output of 1)",
            )),
            (AngleUnit::Normalised, Some(m)) if !(m.is_finite() && m > 0.0) => {
                Err(Error::setting("--angle-max", format!("--angle-max {m}: a positive number of degrees")))
            }
            (AngleUnit::Normalised, Some(_)) | (_, None) => Ok(()),
            (unit, Some(_)) => Err(Error::setting(
                "--angle-max",
                format!(
                    "--angle-max is for --angle-unit normalised; this model's unit is {}",
                    crate::named::Named::name(unit)
                ),
            )),
        }
    }

    /// The label unit per unit of the model's output.
    fn gain(&self) -> f32 {
        match self.angle_unit {
            AngleUnit::Degrees => 1.0,
            AngleUnit::Radians => 180.0 / std::f32::consts::PI,
            AngleUnit::WheelDegrees => 1.0 / crate::data::STEERING_RATIO,
            AngleUnit::Normalised => self.angle_max.unwrap_or(1.0),
        }
    }

    /// The model in `bytes` (read from `path`) under this contract.
    pub fn read(&self, bytes: &[u8], path: &std::path::Path) -> Result<crate::models::Imported> {
        self.check()?;
        crate::models::Imported::read(bytes, path, self.encoder_output.as_deref(), self.units())
    }

    /// The maps [`crate::graph::OnnxNet::fold`] folds into the weights.
    pub fn units(&self) -> Units {
        let three = |v: &[f32]| if v.len() == 3 { [v[0], v[1], v[2]] } else { [v.first().copied().unwrap_or(0.0); 3] };
        Units { scale: self.input_scale, mean: three(&self.input_mean), std: three(&self.input_std), gain: self.gain() }
    }
}
