//! A model trained elsewhere into autojoin: an ONNX file becomes a run folder (`config.json`
//! with the model's contract, a copy of the file as `source.onnx`, its weights in
//! `model.safetensors`), which every command that reads a run then takes: `eval`, `predict`,
//! `explain`, `attack`, `export`. The run's test split is the one `train` makes of the same data
//! and seed, so a model and its fine-tuned copy (`train --init-from onnx:PATH`) are evaluated on
//! the same frames.

use std::path::{Path, PathBuf};

use crate::error::{Error, Result};
use crate::models::{Backbone, Model};
use crate::run::{Contract, FolderState, Identity, RunDir, RunSettings, SOURCE_ONNX};

/// The method name an imported model's run records.
pub const IMPORTED: &str = "imported";

/// Where a model is imported to and what its run evaluates on.
#[derive(Clone, Debug)]
pub struct ImportRequest {
    /// The ONNX file and how it reads images and writes angles (`contract.path` is the file).
    pub contract: Contract,
    /// The run folder to make (one that holds this very import is taken as it is).
    pub out: PathBuf,
    /// The data source whose test split the run evaluates on, as `train --data` names it.
    pub data: String,
    pub load: crate::data::LoadOptions,
    pub seed: u64,
    pub split: crate::data::SplitMode,
    /// The batch evaluation and prediction run at.
    pub batch_size: usize,
}

/// The model `request` names as a run folder: made, or, where `out` holds the same import
/// already (the same file's bytes, contract and data), taken as it is. Any other run or file
/// there is refused, nothing in it touched.
pub fn onnx(request: &ImportRequest) -> Result<PathBuf> {
    let path = request.contract.path.as_deref().ok_or_else(|| Error::invalid("no model file to import"))?;
    let bytes = std::fs::read(path).map_err(|e| Error::io(path, e))?;
    let backbone = request.contract.read(&bytes, path)?.load();
    let settings = RunSettings {
        data: request.data.clone(),
        method: IMPORTED.into(),
        model: Model::default(),
        batch_size: request.batch_size,
        seed: request.seed,
        load: request.load.clone(),
        split: request.split,
        outputs: crate::models::steering_only(),
        speed_input: false,
        recorded_backbone: Some(backbone),
        onnx: request.contract.clone(),
    };
    let dir = RunDir::new(&request.out);
    match dir.state()? {
        FolderState::Free => {}
        FolderState::Foreign(names) => return Err(FolderState::refusal(&request.out, &names)),
        FolderState::Run { .. } => {
            if same_import(&dir, &settings, &bytes)? {
                return Ok(request.out.clone());
            }
            return Err(Error::run_folder(
                &request.out,
                format!(
                    "{} holds another run (not this import of {} with these settings and data); choose another \
                 --import-to",
                    request.out.display(),
                    path.display()
                ),
            ));
        }
    }
    dir.create()?;
    let _lock = dir.lock()?;
    let imported = backbone.imported()?.expect("an imported backbone");
    let net = backbone.inference_net(1, false, false)?;
    let values = imported.net.values(&net.graph.params)?;
    crate::fsutil::write_atomic(&dir.file(SOURCE_ONNX), &bytes)?;
    let identity = Identity { method: IMPORTED.into(), model: Model::default(), backbone };
    dir.save_model(&net.graph.params, &values, &identity, &[])?;
    // The settings last: a folder without them is no run, and a later import starts it anew.
    dir.write_config(&settings)?;
    Ok(request.out.clone())
}

/// Whether the run in `dir` is an import of `bytes` with `settings`.
fn same_import(dir: &RunDir, settings: &RunSettings, bytes: &[u8]) -> Result<bool> {
    let theirs = match dir.settings() {
        Ok(theirs) => theirs,
        Err(_) => return Ok(false),
    };
    let copy = std::fs::read(dir.file(SOURCE_ONNX)).ok();
    let same_backbone = matches!(theirs.recorded_backbone, Some(Backbone::Onnx(_)));
    let without_backbone = |s: &RunSettings| RunSettings { recorded_backbone: None, ..s.clone() };
    Ok(same_backbone && copy.as_deref() == Some(bytes) && without_backbone(&theirs) == without_backbone(settings))
}

/// The default folder a model is imported into: `runs/<file stem>`.
pub fn default_folder(model: &Path) -> PathBuf {
    let stem = model.file_stem().map_or("imported".into(), |s| s.to_string_lossy().into_owned());
    PathBuf::from("runs").join(stem)
}
