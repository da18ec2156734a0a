//! Models trained elsewhere, read from ONNX files: the backbone [`Backbone::Onnx`] is the
//! network of one file (its part below the encoder's output, then its regression head), with
//! the way its input and output are scaled ([`Units`], from the run's contract) folded into its
//! weights so that the rest of autojoin feeds it frames in [0, 1] and reads angles in the label
//! unit.
//!
//! A loaded model is kept for the life of the process and named by a [`ModelKey`], so that a
//! backbone stays a small copyable value however many networks are built from it.

use std::sync::{Arc, Mutex};

use super::Backbone;
use crate::error::{Error, Result};
use crate::graph::{OnnxNet, Side, Units};

/// A model read from an ONNX file, its weights in autojoin's units.
#[derive(Debug)]
pub struct Imported {
    pub net: OnnxNet,
    /// The maps folded into its weights.
    pub units: Units,
    /// What it was read from (the file's bytes, the cut, the units): a second read of the same
    /// model takes the one already loaded.
    source: u64,
}

/// A loaded model's number in this process.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct ModelKey(usize);

static LOADED: Mutex<Vec<Arc<Imported>>> = Mutex::new(Vec::new());

impl Imported {
    /// Read `bytes` (from `path`, named in errors) as a model split at `encoder_output` (see
    /// [`OnnxNet::parse`]) with `units` folded in, checked by building it once: every refusal
    /// comes before any work.
    pub fn read(bytes: &[u8], path: &std::path::Path, encoder_output: Option<&str>, units: Units) -> Result<Imported> {
        let at = |e: Error| match e {
            Error::Setting { .. } => e,
            e => Error::bad_file(path, format!("{e}")),
        };
        let mut net = OnnxNet::parse(bytes, encoder_output).map_err(at)?;
        check_input(&net, bytes, path)?;
        net.fold(&units, false).map_err(at)?;
        let source = {
            use std::hash::{Hash, Hasher};
            let mut h = std::collections::hash_map::DefaultHasher::new();
            (bytes, encoder_output, format!("{units:?}")).hash(&mut h);
            h.finish()
        };
        let imported = Imported { net, units, source };
        let mut g = crate::graph::Graph::new(1);
        let image = g.input("image", &crate::frame::SHAPE);
        let z = imported.net.build(&mut g, Side::Below, image).map_err(at)?;
        let angle = imported.net.build(&mut g, Side::Above, z).map_err(at)?;
        if g.shape(angle) != [1] {
            return Err(Error::bad_file(
                path,
                format!("the output {} is {:?} per image; one angle is read", imported.net.output, g.shape(angle)),
            ));
        }
        Ok(imported)
    }

    /// Keep the model for the life of the process: the backbone of its networks.
    pub fn load(self) -> Backbone {
        let mut loaded = LOADED.lock().unwrap_or_else(|e| e.into_inner());
        let at = match loaded.iter().position(|m| m.source == self.source) {
            Some(at) => at,
            None => {
                loaded.push(Arc::new(self));
                loaded.len() - 1
            }
        };
        Backbone::Onnx(Some(ModelKey(at)))
    }
}

/// The input's per-image dimensions must be a frame's (3 x 66 x 200, or 66 x 200 x 3 read through
/// a transpose), where the file states them.
fn check_input(net: &OnnxNet, bytes: &[u8], path: &std::path::Path) -> Result<()> {
    let model = crate::onnx::ModelProto::from_bytes(bytes).map_err(|e| Error::bad_file(path, e.to_string()))?;
    let graph = model.graph.unwrap_or_default();
    let Some(input) = graph.input.iter().find(|i| i.name == net.input) else { return Ok(()) };
    let dims = input.dims();
    let [h, w] = [crate::frame::HEIGHT as i64, crate::frame::WIDTH as i64];
    let expected = if net.nhwc { [Some(h), Some(w), Some(3)] } else { [Some(3), Some(h), Some(w)] };
    let fits = dims.len() == 4 && dims[1..].iter().zip(&expected).all(|(d, e)| d.is_none() || d == e);
    if !fits {
        let shown: Vec<String> = dims.iter().map(|d| d.map_or("?".into(), |d| d.to_string())).collect();
        return Err(Error::bad_file(
            path,
            format!(
                "input {} is [{}]; autojoin feeds frames of 3 x {h} x {w} (N x 3 x {h} x {w}, or N x {h} x {w} x 3 with a Transpose to NCHW)",
                net.input,
                shown.join(", ")
            ),
        ));
    }
    Ok(())
}

/// The model `key` names.
pub fn loaded(key: ModelKey) -> Arc<Imported> {
    LOADED.lock().unwrap_or_else(|e| e.into_inner())[key.0].clone()
}
