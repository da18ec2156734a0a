//! Parameters as safetensors files with PyTorch's names and layouts, loadable by a PyTorch
//! module of the same layers with `load_state_dict(..., strict=True)`.

use std::path::Path;

use safetensors::tensor::{Dtype, TensorView};

use crate::error::{Error, Result};
use crate::graph::ParamSet;

/// Write `values` (flat, as [`ParamSet`] lays them out) to `path` atomically: a temporary file
/// in the same folder, then a rename, so a crash never leaves a half-written checkpoint.
pub fn save_safetensors(path: &Path, params: &ParamSet, values: &[f32]) -> Result<()> {
    if values.len() < params.total() {
        return Err(Error::invalid(format!("{} values for {} parameters", values.len(), params.total())));
    }
    let bytes: Vec<Vec<u8>> =
        params.iter().map(|(_, p)| bytemuck::cast_slice(&values[p.offset..p.offset + p.len]).to_vec()).collect();
    let views = params
        .iter()
        .zip(&bytes)
        .map(|((_, p), b)| {
            TensorView::new(Dtype::F32, p.shape.clone(), b)
                .map(|v| (p.name.clone(), v))
                .map_err(|e| Error::invalid(format!("{}: {e}", p.name)))
        })
        .collect::<Result<Vec<_>>>()?;
    let data = safetensors::serialize(views, None).map_err(|e| Error::invalid(format!("{}: {e}", path.display())))?;
    crate::fsutil::write_atomic(path, &data)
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
        for (dst, chunk) in values[p.offset..p.offset + p.len].iter_mut().zip(t.data().chunks_exact(4)) {
            *dst = f32::from_le_bytes(chunk.try_into().expect("chunks of 4"));
        }
    }
    if let Some(extra) = file.names().into_iter().find(|n| strict && params.by_name(n).is_none()) {
        return Err(Error::invalid(format!("{}: unexpected tensor {extra}", path.display())));
    }
    Ok(values)
}
