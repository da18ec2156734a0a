//! What `--op`, `--intensity` and `--severity` ask for: a training op (or Combined case) at an
//! intensity, or an Unseen corruption at a severity, each flag checked against the other; a
//! lighting change takes either (severity s is the `lighting` suite's intensity s / 5).

use super::light::LEVELS;
use super::unseen::{self, Corruption};
use super::{Named, Perturbation};
use crate::error::{Error, Result};

/// One perturbation a user names.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Choice {
    Training(Named, f32),
    /// A corruption at a severity; `None`: every corruption (the Unseen gallery).
    Unseen(Option<Corruption>, u32),
}

impl Choice {
    /// The perturbation `op` names (a training op, `combined_N` or an Unseen corruption; none:
    /// noise, or with `unseen_gallery` every corruption) with its intensity (default 0.5) or
    /// severity (default 3); the wrong knob for the op is refused by name.
    pub fn from_flags(
        op: Option<&str>,
        intensity: Option<f32>,
        severity: Option<u32>,
        unseen_gallery: bool,
    ) -> Result<Choice> {
        let corruption = op.and_then(Corruption::by_name);
        if corruption.is_some() || unseen_gallery {
            if intensity.is_some() {
                let what = corruption.map_or("the Unseen gallery".to_string(), |c| c.name().to_string());
                return Err(Error::invalid(format!("{what} takes --severity 1..5, not --intensity")));
            }
            let severity = severity.unwrap_or(3);
            unseen::check_severity(severity)?;
            return Ok(Choice::Unseen(corruption, severity));
        }
        if let Some(severity) = severity
            && let Some(light @ Perturbation::Light(_)) = op.and_then(Perturbation::by_name)
        {
            if intensity.is_some() {
                return Err(Error::invalid(format!("{} takes --severity or --intensity, not both", light.name())));
            }
            unseen::check_severity(severity)?;
            return Ok(Choice::Training(Named::Perturbation(light), LEVELS[severity as usize - 1]));
        }
        if severity.is_some() {
            let what = op.map_or("the gallery of training ops".to_string(), str::to_string);
            return Err(Error::invalid(format!("{what} takes --intensity (0 ..= 1.5), not --severity")));
        }
        let intensity = intensity.unwrap_or(0.5);
        super::check_intensity(intensity)?;
        let named = match op {
            Some(op) => Named::parse(op).map_err(|e| {
                let unseen: Vec<&str> = Corruption::ALL.iter().map(|c| c.name()).collect();
                Error::invalid(format!("{e}; Unseen corruptions: {}", unseen.join(", ")))
            })?,
            None => Named::Perturbation(Perturbation::Noise),
        };
        Ok(Choice::Training(named, intensity))
    }

    /// A short label: `fog severity 3`, `noise at 0.5`.
    pub fn label(&self) -> String {
        match self {
            Choice::Training(Named::Perturbation(op), intensity) => format!("{} at {intensity}", op.name()),
            Choice::Training(Named::Combined(case), _) => format!("combined_{case}"),
            Choice::Unseen(Some(c), severity) => format!("{} severity {severity}", c.name()),
            Choice::Unseen(None, severity) => format!("Unseen severity {severity}"),
        }
    }
}
