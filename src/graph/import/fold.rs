//! The units of an imported model's input and output, folded into its weights.

use super::{Form, OnnxNet};
use crate::error::{Error, Result};
use crate::graph::ParamSet;

/// An affine map of a network's input per channel, `x' = (scale x - mean) / std`, and of its
/// output, `y' = gain y`: folded into the weights of the first convolution and the last linear
/// layer so that the network reads and writes autojoin's units (images in [0, 1], angles in the
/// label unit) with the same function.
#[derive(Clone, Debug, PartialEq)]
pub struct Units {
    pub scale: f32,
    pub mean: [f32; 3],
    pub std: [f32; 3],
    pub gain: f32,
}

impl OnnxNet {
    /// Fold `units` into the weights (`inverse`: take them out again, for export). The first
    /// layer must be a convolution without padding over 3 channels (a padded border would be
    /// zero in the model's units, not in ours) unless the input map is the identity; the output
    /// must come from a linear layer or convolution unless the gain is 1.
    pub fn fold(&mut self, units: &Units, inverse: bool) -> Result<()> {
        let identity_input = units.scale == 1.0 && units.mean == [0.0; 3] && units.std == [1.0; 3];
        let (first, last) = self.ends()?;
        let (first, last) = (first.clone(), last.clone());
        if !identity_input {
            let readers = self.steps.iter().filter(|s| s.inputs.contains(&self.first)).count();
            if readers > 1 {
                return Err(Error::invalid(format!(
                    "the input's scale and normalisation fold into the one convolution that reads it; {readers} nodes \
                     read it"
                )));
            }
            let Form::Conv { co, kernel: [kh, kw], pad, bias, .. } = first.kind else {
                return Err(Error::invalid(format!(
                    "the input's scale and normalisation fold into a first convolution; {} is not one",
                    first.onnx
                )));
            };
            if pad != [0; 4] {
                return Err(Error::invalid(format!(
                    "the input's scale and normalisation fold into a first convolution without padding; {} pads {pad:?}",
                    first.onnx
                )));
            }
            let w = self.weights.get_mut(&format!("{}.weight", first.name)).expect("a convolution has a weight");
            let k = kh * kw;
            if w.len() != co * 3 * k {
                return Err(Error::invalid(format!(
                    "{} reads {} channels; images have 3",
                    first.onnx,
                    w.len() / (co * k).max(1)
                )));
            }
            // x' = a_c x + b_c with a_c = scale / std_c, b_c = -mean_c / std_c.
            let a = units.std.map(|s| units.scale / s);
            let b: Vec<f32> = (0..3).map(|c| -units.mean[c] / units.std[c]).collect();
            let mut shift = vec![0.0f32; co];
            for (i, v) in w.iter_mut().enumerate() {
                let (o, c) = (i / (3 * k), (i / k) % 3);
                if inverse {
                    *v /= a[c];
                    shift[o] -= *v * b[c];
                } else {
                    shift[o] += *v * b[c];
                    *v *= a[c];
                }
            }
            if !bias {
                self.set_bias(&first.name);
            }
            let bias = self.weights.get_mut(&format!("{}.bias", first.name)).expect("a bias was just made");
            bias.iter_mut().zip(&shift).for_each(|(b, s)| *b += s);
        }
        if units.gain != 1.0 {
            let (Form::Linear { bias, .. } | Form::Conv { bias, .. }) = last.kind else {
                return Err(Error::invalid(format!(
                    "the output's unit folds into a last linear layer; {} is not one",
                    last.onnx
                )));
            };
            let gain = if inverse { 1.0 / units.gain } else { units.gain };
            let keys = [Some(format!("{}.weight", last.name)), bias.then(|| format!("{}.bias", last.name))];
            for key in keys.into_iter().flatten() {
                self.weights.get_mut(&key).expect("a layer's parameters").iter_mut().for_each(|v| *v *= gain);
            }
        }
        Ok(())
    }

    /// Give the convolution `name` a zero bias.
    fn set_bias(&mut self, name: &str) {
        let step = self.steps.iter_mut().find(|s| s.name == name).expect("a step of this net");
        if let Form::Conv { co, ref mut bias, .. } = step.kind {
            *bias = true;
            self.weights.insert(format!("{name}.bias"), vec![0.0; co]);
        }
    }

    /// The parameter values of `params` (a built graph's, laid out as its [`ParamSet`]) as this
    /// net's weights: those of a trained copy, for export.
    pub fn set_values(&mut self, params: &ParamSet, values: &[f32]) {
        for (_, p) in params.iter() {
            if let Some(w) = self.weights.get_mut(&p.name) {
                w.copy_from_slice(&values[p.offset..p.offset + p.len]);
            }
        }
    }
}
