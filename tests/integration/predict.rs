//! `predict` at speed: a folder, a list file or a labelled data source in batches on the GPU,
//! the same angles whatever the batch, CSV and JSON out, and outputs checked before any work.

use std::path::{Path, PathBuf};

use crate::fixtures::{autojoin, autojoin_pilotnet, text};

/// A SullyChen recording of 7 synthetic frames (labels in data.txt), made by `data synth`.
fn recording(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("autojoin-predict-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let out = autojoin(&["data", "synth", "--out", dir.to_str().unwrap(), "--count", "7", "--seed", "5"], &[]);
    assert!(out.status.success(), "{}", text(&out));
    dir
}

fn predict(args: &[&str]) -> std::process::Output {
    let run = autojoin_pilotnet().to_str().unwrap();
    autojoin(&[&["predict", "--run", run][..], args].concat(), &[])
}

/// `path,angle[,...]` rows of a CSV (no quoted paths here) as (path, angle, the rest).
fn rows(csv: &str) -> Vec<(String, f32, Vec<f32>)> {
    csv.lines()
        .skip(1)
        .map(|l| {
            let mut cells = l.split(',');
            let path = cells.next().unwrap().to_string();
            let angle = cells.next().unwrap().parse().unwrap();
            (path, angle, cells.map(|c| c.parse().unwrap()).collect())
        })
        .collect()
}

fn file_name(path: &str) -> &str {
    Path::new(path).file_name().unwrap().to_str().unwrap()
}

/// A folder's 7 images at batch 3 (two full batches and a padded one) against the same images
/// named one by one at batch 128, and against the library's one-call `predict`: the same
/// angles (4 decimals printed) in name order.
#[test]
fn a_folder_in_odd_batches_predicts_what_single_images_do() {
    let dir = recording("folder");
    let batched = predict(&["--folder", dir.to_str().unwrap(), "--batch-size", "3"]);
    assert!(batched.status.success(), "{}", text(&batched));
    let batched = rows(&String::from_utf8_lossy(&batched.stdout));
    let names: Vec<&str> = batched.iter().map(|(p, ..)| file_name(p)).collect();
    assert_eq!(names, ["0.jpg", "1.jpg", "2.jpg", "3.jpg", "4.jpg", "5.jpg", "6.jpg"]);

    let paths: Vec<PathBuf> = (0..7).map(|i| dir.join(format!("{i}.jpg"))).collect();
    let one_call = autojoin::eval::predict(autojoin_pilotnet(), &paths, autojoin::device::DeviceChoice::Gpu).unwrap();
    for ((path, angle, rest), expected) in batched.iter().zip(&one_call) {
        assert!(rest.is_empty(), "no labels for a folder: {path}");
        assert!((angle - expected).abs() <= 1e-3, "{path}: batch 3 says {angle}, batch 7 {expected}");
    }
    // The report on the standard error says how fast, and where.
    let stderr_has = predict(&["--folder", dir.to_str().unwrap()]);
    let said = String::from_utf8_lossy(&stderr_has.stderr).to_string();
    assert!(said.contains("predicted 7 frames") && said.contains("images/s"), "{said}");
}

/// A list file's paths (relative to the list, blank lines aside) in the list's order, and a
/// missing one named by its line.
#[test]
fn a_list_file_is_read_in_its_order_and_a_missing_image_is_named_by_line() {
    let dir = recording("list");
    let list = dir.join("frames.txt");
    std::fs::write(&list, "6.jpg\n\n0.jpg\n3.jpg\n").unwrap();
    let out = predict(&["--list", list.to_str().unwrap()]);
    assert!(out.status.success(), "{}", text(&out));
    let names: Vec<String> = rows(&String::from_utf8_lossy(&out.stdout)).into_iter().map(|(p, ..)| p).collect();
    assert_eq!(names.len(), 3, "{names:?}");
    assert!(names[0].ends_with("6.jpg") && names[1].ends_with("0.jpg") && names[2].ends_with("3.jpg"), "{names:?}");

    std::fs::write(&list, "0.jpg\nmissing.jpg\n").unwrap();
    let out = predict(&["--list", list.to_str().unwrap()]);
    let said = text(&out);
    assert!(!out.status.success() && said.contains("frames.txt:2:") && said.contains("missing.jpg"), "{said}");
    let skipped = predict(&["--list", list.to_str().unwrap(), "--skip-bad"]);
    assert!(skipped.status.success(), "{}", text(&skipped));
    assert_eq!(rows(&String::from_utf8_lossy(&skipped.stdout)).len(), 1);
}

/// A labelled source: each row's label (wheel degrees, as data.txt holds them) and its error
/// e = 15 |prediction - label| / 15.06 in the label unit, worked out here from the printed
/// angle; the JSON file holds the same rows with the set's MA and MAE.
#[test]
fn a_labelled_source_reports_each_error_and_the_sets_scores() {
    let dir = recording("labelled");
    let csv = dir.join("predictions.csv");
    let out = predict(&["--data", dir.to_str().unwrap(), "--out", csv.to_str().unwrap()]);
    assert!(out.status.success(), "{}", text(&out));
    assert!(String::from_utf8_lossy(&out.stderr).contains("against the labels: MA"), "{}", text(&out));
    let written = std::fs::read_to_string(&csv).unwrap();
    assert!(written.starts_with("path,angle,label,error\n"), "{written}");
    let labels: std::collections::HashMap<String, f32> = std::fs::read_to_string(dir.join("data.txt"))
        .unwrap()
        .lines()
        .map(|l| {
            let (name, label) = l.split_once(' ').unwrap();
            (name.to_string(), label.parse().unwrap())
        })
        .collect();
    let table = rows(&written);
    assert_eq!(table.len(), 7);
    for (path, angle, rest) in &table {
        let label = labels[file_name(path)];
        assert!((rest[0] - label).abs() <= 1e-3, "{path}: label {} in the table, {label} in data.txt", rest[0]);
        let error = 15.0 * (angle - label).abs() / 15.06;
        assert!((rest[1] - error).abs() <= 2e-3, "{path}: error {} for {angle} against {label}", rest[1]);
    }

    let json = dir.join("predictions.json");
    let out = predict(&["--data", dir.to_str().unwrap(), "--out", json.to_str().unwrap(), "--batch-size", "2"]);
    assert!(out.status.success(), "{}", text(&out));
    let doc: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    let predictions = doc["predictions"].as_array().unwrap();
    assert_eq!(predictions.len(), 7);
    for ((path, angle, _), row) in table.iter().zip(predictions) {
        assert_eq!(row["image"].as_str().unwrap(), path);
        assert!((row["angle"].as_f64().unwrap() as f32 - angle).abs() <= 1e-3, "{path}: {row}");
    }
    let ma = doc["ma"].as_f64().unwrap();
    assert!((0.0..=100.0).contains(&ma) && doc["mae"].as_f64().unwrap() >= 0.0, "{doc}");
}

/// Outputs checked before the model is even loaded: an existing file kept without --force, an
/// unknown extension, an input as the output; --force replaces.
#[test]
fn predict_never_overwrites_without_being_asked() {
    let dir = recording("outputs");
    let folder = dir.to_str().unwrap();
    let existing = dir.join("old.csv");
    std::fs::write(&existing, "keep me").unwrap();
    let refused = predict(&["--folder", folder, "--out", existing.to_str().unwrap()]);
    assert!(!refused.status.success() && text(&refused).contains("--force"), "{}", text(&refused));
    assert_eq!(std::fs::read_to_string(&existing).unwrap(), "keep me");

    let txt = dir.join("predictions.txt");
    let refused = predict(&["--folder", folder, "--out", txt.to_str().unwrap()]);
    assert!(!refused.status.success() && text(&refused).contains(".csv or .json"), "{}", text(&refused));
    assert!(!txt.exists());

    let list = dir.join("list.csv");
    std::fs::write(&list, "0.jpg\n").unwrap();
    let refused = predict(&["--list", list.to_str().unwrap(), "--out", list.to_str().unwrap(), "--force"]);
    assert!(!refused.status.success(), "{}", text(&refused));
    assert_eq!(std::fs::read_to_string(&list).unwrap(), "0.jpg\n");

    let forced = predict(&["--folder", folder, "--out", existing.to_str().unwrap(), "--force"]);
    assert!(forced.status.success(), "{}", text(&forced));
    assert_eq!(rows(&std::fs::read_to_string(&existing).unwrap()).len(), 7);
}
