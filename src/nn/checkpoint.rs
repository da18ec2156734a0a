//! Parameters as safetensors files with PyTorch's names and layouts, loadable by a PyTorch
//! module of the same layers with `load_state_dict(..., strict=True)`.

use std::collections::HashMap;
use std::path::Path;

use safetensors::tensor::{Dtype, TensorView};

use crate::error::{Error, Result};
use crate::graph::ParamSet;

/// Write `values` (flat, as [`ParamSet`] lays them out) to `path` with PyTorch's names and
/// shapes, atomically.
pub fn save_safetensors(path: &Path, params: &ParamSet, values: &[f32]) -> Result<()> {
    if values.len() < params.total() {
        return Err(Error::invalid(format!("{} values for {} parameters", values.len(), params.total())));
    }
    let tensors: Vec<(&str, Vec<usize>, &[f32])> =
        params.iter().map(|(_, p)| (p.name.as_str(), p.shape.clone(), &values[p.offset..p.offset + p.len])).collect();
    save_tensors(path, &tensors, None)
}

/// Write named f32 tensors (name, shape, values) and optional string metadata to `path`
/// atomically: a temporary file in the same folder, then a rename, so a crash never leaves a
/// half-written file.
pub fn save_tensors(
    path: &Path,
    tensors: &[(&str, Vec<usize>, &[f32])],
    metadata: Option<HashMap<String, String>>,
) -> Result<()> {
    let bytes: Vec<&[u8]> = tensors.iter().map(|(_, _, v)| bytemuck::cast_slice(v)).collect();
    let views = tensors
        .iter()
        .zip(&bytes)
        .map(|((name, shape, _), b)| {
            TensorView::new(Dtype::F32, shape.clone(), b)
                .map(|v| (name.to_string(), v))
                .map_err(|e| Error::invalid(format!("{name}: {e}")))
        })
        .collect::<Result<Vec<_>>>()?;
    let data =
        safetensors::serialize(views, metadata).map_err(|e| Error::invalid(format!("{}: {e}", path.display())))?;
    crate::fsutil::write_atomic(path, &data)
}

/// Named flat f32 tensors and a file's string metadata.
pub type Tensors = HashMap<String, Vec<f32>>;
pub type Metadata = HashMap<String, String>;

/// Every f32 tensor of a safetensors file, flat, by name, and its metadata. Errors name the file.
pub fn load_tensors(path: &Path) -> Result<(Tensors, Option<Metadata>)> {
    let data = std::fs::read(path).map_err(|e| Error::io(path, e))?;
    let bad = |e: String| Error::invalid(format!("{}: not a safetensors file: {e}", path.display()));
    let (_, meta) = safetensors::SafeTensors::read_metadata(&data).map_err(|e| bad(e.to_string()))?;
    let file = safetensors::SafeTensors::deserialize(&data).map_err(|e| bad(e.to_string()))?;
    let mut tensors = HashMap::new();
    for (name, t) in file.tensors() {
        if t.dtype() != Dtype::F32 {
            return Err(Error::invalid(format!("{}: tensor {name} is {:?}, expected F32", path.display(), t.dtype())));
        }
        tensors.insert(name, f32s(t.data()));
    }
    Ok((tensors, meta.metadata().clone()))
}

fn f32s(bytes: &[u8]) -> Vec<f32> {
    bytes.chunks_exact(4).map(|c| f32::from_le_bytes(c.try_into().expect("chunks of 4"))).collect()
}

/// Read a checkpoint for `params`. Every parameter must be present as f32 with its exact shape,
/// and nothing else may be there (as PyTorch's strict loading); errors name the tensor.
pub fn load_safetensors(path: &Path, params: &ParamSet) -> Result<Vec<f32>> {
    load(path, params, true)
}

/// As [`load_safetensors`], but tensors the network does not have are ignored (evaluating the
/// encoder and head of a model trained with a decoder).
pub fn load_safetensors_subset(path: &Path, params: &ParamSet) -> Result<Vec<f32>> {
    load(path, params, false)
}

fn load(path: &Path, params: &ParamSet, strict: bool) -> Result<Vec<f32>> {
    let data = std::fs::read(path).map_err(|e| Error::io(path, e))?;
    let file = safetensors::SafeTensors::deserialize(&data)
        .map_err(|e| Error::invalid(format!("{}: not a safetensors file: {e}", path.display())))?;
    let mut values = vec![0.0f32; params.total()];
    for (_, p) in params.iter() {
        let t = file
            .tensor(&p.name)
            .map_err(|_| Error::invalid(format!("{}: tensor {} is missing", path.display(), p.name)))?;
        if t.dtype() != Dtype::F32 {
            return Err(Error::invalid(format!(
                "{}: tensor {} is {:?}, expected F32",
                path.display(),
                p.name,
                t.dtype()
            )));
        }
        if t.shape() != p.shape.as_slice() {
            return Err(Error::invalid(format!(
                "{}: tensor {} has shape {:?}, expected {:?}",
                path.display(),
                p.name,
                t.shape(),
                p.shape
            )));
        }
        values[p.offset..p.offset + p.len].copy_from_slice(&f32s(t.data()));
    }
    if let Some(extra) = file.names().into_iter().find(|n| strict && params.by_name(n).is_none()) {
        return Err(Error::invalid(format!("{}: unexpected tensor {extra}", path.display())));
    }
    Ok(values)
}
