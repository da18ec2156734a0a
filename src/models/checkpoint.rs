//! Parameters as safetensors files with PyTorch's names and layouts, loadable by a PyTorch
//! module of the same layers with `load_state_dict(..., strict=True)`.

use std::collections::HashMap;
use std::path::Path;

use safetensors::tensor::{Dtype, TensorView};

use crate::error::{Error, Result};
use crate::graph::ParamSet;

/// Write `values` (flat, as [`ParamSet`] lays them out) to `path` with PyTorch's names and
/// shapes, atomically.
pub fn save_safetensors(path: &Path, params: &ParamSet, values: &[f32], metadata: Option<Metadata>) -> Result<()> {
    if values.len() < params.total() {
        return Err(Error::invalid(format!("{} values for {} parameters", values.len(), params.total())));
    }
    let tensors: Vec<(&str, Vec<usize>, &[f32])> =
        params.iter().map(|(_, p)| (p.name.as_str(), p.shape.clone(), &values[p.offset..p.offset + p.len])).collect();
    save_tensors(path, &tensors, metadata)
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
    let bad = |e: String| Error::bad_file(path, format!("not a safetensors file: {e}"));
    let (_, meta) = safetensors::SafeTensors::read_metadata(&data).map_err(|e| bad(e.to_string()))?;
    let file = safetensors::SafeTensors::deserialize(&data).map_err(|e| bad(e.to_string()))?;
    let mut tensors = HashMap::new();
    for (name, t) in file.tensors() {
        if t.dtype() != Dtype::F32 {
            return Err(Error::bad_file(path, format!("tensor {name} is {:?}, expected F32", t.dtype())));
        }
        tensors.insert(name, f32s(t.data()));
    }
    Ok((tensors, meta.metadata().clone()))
}

/// A safetensors file's tensor names and string metadata, from its header. Errors name the
/// file.
pub fn load_tensors_metadata(path: &Path) -> Result<(Vec<String>, Option<Metadata>)> {
    let data = std::fs::read(path).map_err(|e| Error::io(path, e))?;
    let (_, meta) = safetensors::SafeTensors::read_metadata(&data)
        .map_err(|e| Error::bad_file(path, format!("not a safetensors file: {e}")))?;
    Ok((meta.tensors().into_keys().collect(), meta.metadata().clone()))
}

fn f32s(bytes: &[u8]) -> Vec<f32> {
    bytes.chunks_exact(4).map(|c| f32::from_le_bytes(c.try_into().expect("chunks of 4"))).collect()
}

/// Read the tensors of `params` from `path`, every one present as f32 with its shape, and no
/// other tensor there but those `extra` allows. A file that differs is refused with every
/// difference listed (missing tensors, unexpected ones, wrong shapes or dtypes), as PyTorch's
/// `load_state_dict(strict=True)` does.
pub fn load_params(path: &Path, params: &ParamSet, extra: &dyn Fn(&str) -> bool) -> Result<Vec<f32>> {
    let data = std::fs::read(path).map_err(|e| Error::io(path, e))?;
    let file = safetensors::SafeTensors::deserialize(&data)
        .map_err(|e| Error::bad_file(path, format!("not a safetensors file: {e}")))?;
    let mut values = vec![0.0f32; params.total()];
    let (mut missing, mut wrong, mut unfinite) = (Vec::new(), Vec::new(), Vec::new());
    for (_, p) in params.iter() {
        let Ok(t) = file.tensor(&p.name) else {
            missing.push(p.name.clone());
            continue;
        };
        if t.dtype() != Dtype::F32 {
            wrong.push(format!("{} is {:?}, expected F32", p.name, t.dtype()));
        } else if t.shape() != p.shape.as_slice() {
            wrong.push(format!("{} has shape {:?}, expected {:?}", p.name, t.shape(), p.shape));
        } else {
            let read = f32s(t.data());
            if let Some(bad) = not_finite(&read) {
                unfinite.push(format!("{} ({bad})", p.name));
            }
            values[p.offset..p.offset + p.len].copy_from_slice(&read);
        }
    }
    let mut unexpected: Vec<String> =
        file.names().into_iter().filter(|n| params.by_name(n).is_none() && !extra(n)).map(String::from).collect();
    unexpected.sort();
    if missing.is_empty() && unexpected.is_empty() && wrong.is_empty() && unfinite.is_empty() {
        return Ok(values);
    }
    let list = |what: &str, names: &[String]| {
        (!names.is_empty()).then(|| format!("{} {what}: {}", names.len(), names.join(", ")))
    };
    let problems: Vec<String> = [
        list("missing tensor(s)", &missing),
        list("unexpected tensor(s)", &unexpected),
        list("tensor(s) of the wrong shape or dtype", &wrong),
        list("tensor(s) holding values that are not finite (a file broken or written by a diverged run)", &unfinite),
    ]
    .into_iter()
    .flatten()
    .collect();
    let message = format!("{} does not fit this network: {}", path.display(), problems.join("; "));
    Err(Error::BadFile { path: path.to_path_buf(), message })
}

/// How many of `values` are NaN or infinite, as a phrase (`"3 of 120 values NaN or
/// infinite"`); `None` when all are finite. No trained weight or Adam moment is ever either.
pub fn not_finite(values: &[f32]) -> Option<String> {
    let bad = values.iter().filter(|v| !v.is_finite()).count();
    (bad > 0).then(|| format!("{bad} of {} values NaN or infinite", values.len()))
}

/// [`load_params`] with nothing else allowed in the file.
pub fn load_safetensors(path: &Path, params: &ParamSet) -> Result<Vec<f32>> {
    load_params(path, params, &|_| false)
}
