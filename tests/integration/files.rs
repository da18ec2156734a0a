//! Every file checked whole, as PyTorch's strict loading checks a state dict: a model,
//! checkpoint or `config.json` that holds more, less or other than the run's is refused with
//! each difference named, and a write that fails (a full disk) leaves the previous file and
//! stops naming the path. Each case starts from a copy of one small trained AutoJoin run.

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use safetensors::tensor::{Dtype, TensorView};

use crate::fixtures::{PILOTNET, autojoin, autojoin_pilotnet as trained, text};

fn dir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("autojoin-files-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    d
}

/// A copy of the trained run's files to break (its TensorBoard folder left out).
fn copy(name: &str) -> PathBuf {
    let d = dir(name);
    std::fs::create_dir_all(&d).unwrap();
    for entry in std::fs::read_dir(trained()).unwrap() {
        let path = entry.unwrap().path();
        if path.is_file() {
            std::fs::copy(&path, d.join(path.file_name().unwrap())).unwrap();
        }
    }
    d
}

/// A safetensors file's tensors (name -> dtype, shape, bytes) and metadata.
type Tensors = HashMap<String, (Dtype, Vec<usize>, Vec<u8>)>;

/// The model file's metadata, a JSON object under one key, changed by `f`.
fn model_meta(m: &mut HashMap<String, String>, f: impl FnOnce(&mut HashMap<String, String>)) {
    let mut inner: HashMap<String, String> = serde_json::from_str(&m["autojoin"]).unwrap();
    f(&mut inner);
    m.insert("autojoin".into(), serde_json::to_string(&inner).unwrap());
}

fn read(path: &Path) -> (Tensors, HashMap<String, String>) {
    let bytes = std::fs::read(path).unwrap();
    let (_, meta) = safetensors::SafeTensors::read_metadata(&bytes).unwrap();
    let file = safetensors::SafeTensors::deserialize(&bytes).unwrap();
    let tensors =
        file.tensors().into_iter().map(|(n, t)| (n, (t.dtype(), t.shape().to_vec(), t.data().to_vec()))).collect();
    (tensors, meta.metadata().clone().unwrap_or_default())
}

fn write(path: &Path, tensors: &Tensors, meta: Option<HashMap<String, String>>) {
    let views: Vec<(String, TensorView)> = tensors
        .iter()
        .map(|(n, (dtype, shape, data))| (n.clone(), TensorView::new(*dtype, shape.clone(), data).unwrap()))
        .collect();
    std::fs::write(path, safetensors::serialize(views, meta).unwrap()).unwrap();
}

/// Change a copy's file `name` with `change`, then run `args` (RUN standing for the copy's
/// folder): it must fail, saying each of `says`.
fn refused(case: &str, name: &str, change: impl FnOnce(&Path), args: &[&str], says: &[&str]) {
    let d = copy(case);
    change(&d.join(name));
    let args: Vec<&str> = args.iter().map(|a| if *a == "RUN" { d.to_str().unwrap() } else { a }).collect();
    let out = autojoin(&args, &[]);
    let said = text(&out);
    assert!(!out.status.success(), "{case}: accepted: {said}");
    assert!(!said.contains("panicked"), "{case}: {said}");
    for s in says {
        assert!(said.contains(s), "{case}: does not say {s:?}: {said}");
    }
    std::fs::remove_dir_all(d).unwrap();
}

const EVAL: [&str; 7] = ["eval", "--run", "RUN", "--suite", "clean", "--limit", "4"];

fn resume(run: &str) -> Vec<&str> {
    let mut args = PILOTNET.to_vec();
    args.extend(["--out", run, "--epochs", "2", "--resume"]);
    args
}

/// The model file, as evaluation reads it: more, fewer or other tensors than the run's network
/// and what it lists beside it, a file of another run, and files from before the metadata.
#[test]
fn a_model_file_that_is_not_the_runs_is_refused_naming_each_difference() {
    let change = |f: fn(&mut Tensors, &mut HashMap<String, String>)| {
        move |path: &Path| {
            let (mut t, mut m) = read(path);
            f(&mut t, &mut m);
            write(path, &t, Some(m));
        }
    };
    refused(
        "extra",
        "model.safetensors",
        change(|t, _| {
            t.insert("stray.weight".into(), (Dtype::F32, vec![1], vec![0; 4]));
        }),
        &EVAL,
        &["model.safetensors does not fit", "1 unexpected tensor(s): stray.weight"],
    );
    refused(
        "missing",
        "model.safetensors",
        change(|t, _| {
            t.remove("fc4.bias");
            t.remove("conv2.weight");
        }),
        &EVAL,
        &["2 missing tensor(s): conv2.weight, fc4.bias"],
    );
    refused(
        "shape",
        "model.safetensors",
        change(|t, _| t.get_mut("fc3.weight").unwrap().1 = vec![50, 10]),
        &EVAL,
        &["fc3.weight has shape [50, 10], expected [10, 50]"],
    );
    refused(
        "dtype",
        "model.safetensors",
        change(|t, _| {
            let (_, shape, data) = t.remove("fc4.bias").unwrap();
            t.insert("fc4.bias".into(), (Dtype::F16, shape, data[..2].to_vec()));
        }),
        &EVAL,
        &["fc4.bias is F16, expected F32"],
    );
    refused(
        "other-run",
        "model.safetensors",
        change(|_, m| {
            model_meta(m, |m| {
                m.insert("method".into(), "standard".into());
            })
        }),
        &EVAL,
        &[
            "holds a standard pilotnet model (pilotnet)",
            "config.json describes a autojoin pilotnet model",
            "different runs",
        ],
    );
    refused(
        "not-finite",
        "model.safetensors",
        change(|t, _| {
            let data = &mut t.get_mut("conv3.bias").unwrap().2;
            data[4..8].copy_from_slice(&f32::NAN.to_le_bytes());
        }),
        &EVAL,
        &["holding values that are not finite", "conv3.bias (1 of 48 values NaN or infinite)"],
    );
    refused(
        "lists-what-it-lacks",
        "model.safetensors",
        change(|t, _| {
            t.remove("decoder.fc.bias");
        }),
        &EVAL,
        &["lists decoder.fc.bias as saved beside the network but lacks it"],
    );
    // Before the metadata: a decoder beside the network is what those versions saved; a stray
    // tensor is still refused.
    let d = copy("legacy");
    let (t, _) = read(&d.join("model.safetensors"));
    write(&d.join("model.safetensors"), &t, None);
    let out = autojoin(&EVAL.map(|a| if a == "RUN" { d.to_str().unwrap() } else { a }), &[]);
    assert!(out.status.success(), "{}", text(&out));
    std::fs::remove_dir_all(d).unwrap();
    refused(
        "legacy-stray",
        "model.safetensors",
        change(|t, m| {
            m.clear();
            t.insert("head.extra".into(), (Dtype::F32, vec![2], vec![0; 8]));
        }),
        &EVAL,
        &["unexpected tensor(s): head.extra"],
    );
}

/// The checkpoint, as `--resume` reads it, and `config.json`, as evaluation and `--resume` read
/// it: unknown keys, wrong types, missing settings, files of another run.
#[test]
fn a_checkpoint_or_config_that_is_not_the_runs_is_refused_naming_the_key() {
    let checkpoint = |f: fn(&mut Tensors, &mut HashMap<String, String>)| {
        move |path: &Path| {
            let (mut t, mut m) = read(path);
            f(&mut t, &mut m);
            write(path, &t, Some(m));
        }
    };
    let json = |f: fn(&mut serde_json::Value)| {
        move |path: &Path| {
            let mut v: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap();
            f(&mut v);
            std::fs::write(path, v.to_string()).unwrap();
        }
    };
    refused(
        "checkpoint-extra",
        "checkpoint.safetensors",
        checkpoint(|t, _| {
            t.insert("junk".into(), (Dtype::F32, vec![1], vec![0; 4]));
        }),
        &resume("RUN"),
        &["checkpoint.safetensors: unexpected tensor(s) junk", "cannot resume"],
    );
    refused(
        "checkpoint-other-run",
        "checkpoint.safetensors",
        checkpoint(|_, m| {
            m.insert("model".into(), "resnet50".into());
        }),
        &resume("RUN"),
        &["checkpoint.safetensors holds a autojoin resnet50 model", "different runs"],
    );
    refused(
        "checkpoint-key",
        "checkpoint.safetensors",
        checkpoint(|_, m| {
            m.insert("learning_rate".into(), "1".into());
        }),
        &resume("RUN"),
        &["unknown loop state key(s) learning_rate"],
    );
    refused(
        "checkpoint-not-finite",
        "checkpoint.safetensors",
        checkpoint(|t, _| {
            t.get_mut("adam.v").unwrap().2[..4].copy_from_slice(&f32::INFINITY.to_le_bytes());
        }),
        &resume("RUN"),
        &["adam.v holds 1 of", "NaN or infinite; cannot resume"],
    );
    refused(
        "checkpoint-missing",
        "checkpoint.safetensors",
        checkpoint(|t, _| {
            t.remove("adam.v");
        }),
        &resume("RUN"),
        &["no tensor adam.v"],
    );
    for (case, args) in [("config-unknown-eval", &EVAL[..]), ("config-unknown-resume", &resume("RUN")[..])] {
        let change = json(|v| {
            v["learning_rate"] = 0.1.into();
            v["batchsize"] = 3.into();
        });
        refused(case, "config.json", change, args, &["config.json: unknown key(s) batchsize, learning_rate"]);
    }
    refused(
        "config-type",
        "config.json",
        json(|v| v["lr"] = "fast".into()),
        &resume("RUN"),
        &["config.json: `lr` is \"fast\", expected a number"],
    );
    refused(
        "config-type-eval",
        "config.json",
        json(|v| v["batch_size"] = (-4).into()),
        &EVAL,
        &["config.json: `batch_size` is -4, expected a whole number >= 0"],
    );
    refused(
        "config-missing",
        "config.json",
        json(|v| {
            v.as_object_mut().unwrap().remove("method");
        }),
        &EVAL,
        &["config.json", "missing field `method`"],
    );
    // Evaluation checks every key's type, not only those it uses.
    refused(
        "config-type-unused",
        "config.json",
        json(|v| v["epochs"] = 2.5.into()),
        &EVAL,
        &["config.json: `epochs` is 2.5, expected a whole number >= 0"],
    );
    refused("config-null", "config.json", json(|v| v["lr"] = serde_json::Value::Null), &EVAL, &["`lr` is null"]);
    refused(
        "config-twice",
        "config.json",
        |path: &Path| {
            let text = std::fs::read_to_string(path).unwrap();
            std::fs::write(path, text.trim_end().trim_end_matches('}').to_string() + ",\"lr\":0.5}").unwrap();
        },
        &EVAL,
        &["config.json: `lr` is given twice"],
    );
    refused("config-array", "config.json", json(|v| *v = serde_json::json!([1, 2])), &EVAL, &["not a JSON object"]);
    refused(
        "config-other-model",
        "config.json",
        json(|v| {
            v["model"] = "resnet50".into();
            v["backbone"] = "resnet50".into();
        }),
        &EVAL,
        &[
            "model.safetensors holds a autojoin pilotnet model (pilotnet)",
            "describes a autojoin resnet50 model (resnet50)",
        ],
    );
}

/// A write that fails half-way (a full disk, simulated by `AUTOJOIN_FAIL_WRITE=NAME:K`) stops
/// the command with the path and the reason, leaves the file it would have replaced as it was
/// and no temporary file; the run still resumes.
#[test]
fn a_write_that_fails_keeps_the_previous_file_and_names_the_path() {
    for name in ["checkpoint.safetensors", "log.csv", "curves.png", "model.safetensors"] {
        let d = copy(&format!("full-{name}"));
        let before = std::fs::read(d.join(name)).unwrap();
        let mut args = PILOTNET.to_vec();
        args.extend(["--out", d.to_str().unwrap(), "--epochs", "3", "--resume", "--lr", "1e-3"]);
        // The second epoch's write of the file fails (the model is written on a new best only:
        // its first write may be the resumed run's first).
        let k = if name == "model.safetensors" { "1" } else { "2" };
        let hook = format!("{name}:{k}");
        let out = autojoin(&args, &[("AUTOJOIN_FAIL_WRITE", &hook)]);
        let said = text(&out);
        if name == "model.safetensors" && out.status.success() {
            // No epoch beat the first one's validation loss: the file was never rewritten.
            assert_eq!(std::fs::read(d.join(name)).unwrap(), before);
            std::fs::remove_dir_all(d).unwrap();
            continue;
        }
        assert!(!out.status.success(), "{name}: the failed write went unnoticed: {said}");
        assert!(
            said.contains(&format!("{}", d.join(name).display())) && said.contains("No space left"),
            "{name}: {said}"
        );
        assert!(!said.contains("panicked") && said.contains("--resume continues from it"), "{said}");
        let temporaries: Vec<String> = std::fs::read_dir(&d)
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .filter(|n| n.starts_with('.'))
            .collect();
        assert!(temporaries.is_empty(), "{name}: {temporaries:?}");
        let again = autojoin(&args, &[]);
        assert!(again.status.success(), "{name}: the run resumes: {}", text(&again));
        let log = std::fs::read_to_string(d.join("log.csv")).unwrap();
        assert_eq!(log.lines().count(), 4, "{name}: a row for each of the 3 epochs, none lost: {log}");
        std::fs::remove_dir_all(d).unwrap();
    }
    // An evaluation whose report cannot be written keeps the old report.
    let d = copy("full-report");
    let run = d.to_str().unwrap();
    assert!(autojoin(&["eval", "--run", run, "--suite", "clean", "--limit", "4"], &[]).status.success());
    let before = std::fs::read(d.join("report.md")).unwrap();
    let out = autojoin(
        &["eval", "--run", run, "--suite", "clean", "--limit", "8"],
        &[("AUTOJOIN_FAIL_WRITE", "report.md:1")],
    );
    assert!(!out.status.success() && text(&out).contains("report.md"), "{}", text(&out));
    assert_eq!(std::fs::read(d.join("report.md")).unwrap(), before, "the old report stays whole");
    std::fs::remove_dir_all(d).unwrap();
}
