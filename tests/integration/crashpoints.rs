//! Every crash point of a command, not random ones (as SQLite's crash tests stop at the N-th
//! write): each durable write and state change calls `fsutil::point`, so a straight run lists
//! them (`AUTOJOIN_POINTS`); then for each point N the command is killed there
//! (`AUTOJOIN_CRASH_AT=N`, as a kill -9) and run again as a user would (`train --resume`, the
//! others as they were), and what it leaves must be the straight run's: the same files, byte for
//! byte where nothing differs by nature (timings), no temporary file and no lock. A file of the
//! straight run that no point names fails the test: a new write must be a point.

use std::path::{Path, PathBuf};
use std::process::Command;

fn dir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("autojoin-crashpoints-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// `autojoin --device cpu ARGS` with `env`: whether it exited by itself, and its output.
fn autojoin(args: &[String], env: &[(&str, String)]) -> (Option<i32>, String) {
    let mut command = Command::new(env!("CARGO_BIN_EXE_autojoin"));
    command.args(["--device", "cpu"]).args(args);
    for (k, v) in env {
        command.env(k, v);
    }
    let out = command.output().unwrap();
    (out.status.code(), format!("{}{}", String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr)))
}

fn words(text: &str) -> Vec<String> {
    text.split_whitespace().map(String::from).collect()
}

/// Every file under `d` (relative paths, sorted) with its bytes.
fn files(d: &Path) -> Vec<(String, Vec<u8>)> {
    let mut found = Vec::new();
    let mut stack = vec![d.to_path_buf()];
    while let Some(at) = stack.pop() {
        let Ok(entries) = std::fs::read_dir(&at) else { continue };
        for entry in entries.flatten() {
            let path = entry.path();
            if path.is_dir() {
                stack.push(path);
            } else {
                let name = path.strip_prefix(d).unwrap().to_string_lossy().into_owned();
                found.push((name, std::fs::read(&path).unwrap()));
            }
        }
    }
    found.sort();
    found
}

/// A CSV's rows without the columns named `seconds` and `images_per_s`.
fn without_timings(csv: &str) -> String {
    let header: Vec<&str> = csv.lines().next().unwrap_or_default().split(',').collect();
    let keep: Vec<bool> = header.iter().map(|c| *c != "seconds" && *c != "images_per_s").collect();
    let rows =
        csv.lines().map(|l| l.split(',').zip(&keep).filter(|(_, k)| **k).map(|(f, _)| f).collect::<Vec<_>>().join(","));
    rows.collect::<Vec<_>>().join("\n")
}

/// What must equal the straight run's: every file (paths in them relative to `d`), but for
/// what differs by nature: timings (a log's columns, a report's lines, the log a checkpoint's
/// metadata holds: its tensors are compared), file times (compare's cache key), TensorBoard's
/// files (wall times, one per process), and what is drawn from the numbers compared (images,
/// the comparison's Markdown and CSV forms of its JSON).
fn outcome(d: &Path) -> Vec<(String, String)> {
    let root = d.display().to_string();
    files(d)
        .into_iter()
        .filter(|(name, _)| {
            let drawn = [".png", ".jpg", "comparison.md", "comparison.csv"].iter().any(|e| name.ends_with(e));
            !name.contains("events.out.tfevents.") && !drawn
        })
        .map(|(name, bytes)| {
            let text = String::from_utf8_lossy(&bytes).replace(&root, "D");
            let kept = if name.ends_with("log.csv") {
                without_timings(&text)
            } else if name.ends_with(".safetensors") {
                let file = safetensors::SafeTensors::deserialize(&bytes).unwrap();
                let mut tensors: Vec<(String, Vec<u8>)> =
                    file.tensors().into_iter().map(|(n, t)| (n, t.data().to_vec())).collect();
                tensors.sort();
                format!("{tensors:?}")
            } else if [".json", ".md", ".csv", ".txt"].iter().any(|e| name.ends_with(e)) {
                let timing = |l: &&str| ["second", "images_per", "img/s", "modified"].iter().any(|t| l.contains(t));
                text.lines().filter(|l| !timing(l)).collect::<Vec<_>>().join("\n")
            } else {
                format!("{bytes:?}")
            };
            (name, kept)
        })
        .collect()
}

/// One command's every crash point: the straight run into `out`, then a crash at each point and
/// the rerun (`rerun` adds flags to the command). Returns how many points there were.
fn every_point(name: &str, prepare: &dyn Fn(&Path), command: &dyn Fn(&Path) -> Vec<String>, rerun: &[&str]) -> usize {
    let straight = dir(&format!("{name}-straight"));
    prepare(&straight);
    let given: Vec<String> = files(&straight).into_iter().map(|(f, _)| f).collect();
    let list = straight.join("points.txt");
    let (code, said) = autojoin(&command(&straight), &[("AUTOJOIN_POINTS", list.display().to_string())]);
    assert_eq!(code, Some(0), "{name}: {said}");
    let points: Vec<String> = std::fs::read_to_string(&list).unwrap().lines().map(String::from).collect();
    std::fs::remove_file(&list).unwrap();
    let expected = outcome(&straight);
    // Every file the straight run wrote is named by a point.
    for (file, _) in files(&straight) {
        let base = Path::new(&file).file_name().unwrap().to_string_lossy().into_owned();
        let named = points.iter().any(|p| p == &format!("renamed {base}"))
            || (base.starts_with("events.out.tfevents.") && points.iter().any(|p| p == "created an event file"));
        let prepared = given.contains(&file);
        assert!(named || prepared, "{name}: {file} was written at no crash point (points: {points:?})");
    }
    for (n, point) in points.iter().enumerate() {
        let d = dir(&format!("{name}-at-{n}"));
        prepare(&d);
        let (code, said) = autojoin(&command(&d), &[("AUTOJOIN_CRASH_AT", (n + 1).to_string())]);
        assert_eq!(code, None, "{name}: point {} ({point}) was not reached: {said}", n + 1);
        if outcome(&d) != expected {
            let (code, said) = autojoin(&[command(&d), rerun.iter().map(|s| s.to_string()).collect()].concat(), &[]);
            assert_eq!(code, Some(0), "{name}: the rerun after point {} ({point}): {said}", n + 1);
        }
        let got = outcome(&d);
        let differ: Vec<&String> = expected
            .iter()
            .chain(&got)
            .filter(|f| !(got.contains(f) && expected.contains(f)))
            .map(|(f, _)| f)
            .collect();
        assert!(
            differ.is_empty(),
            "{name}: after a crash at point {} ({point}) and a rerun these differ: {differ:?}",
            n + 1
        );
        let left: Vec<String> = files(&d)
            .into_iter()
            .map(|(f, _)| f)
            .filter(|f| f.ends_with("lock") || f.contains("/.") || f.starts_with('.'))
            .collect();
        assert!(left.is_empty(), "{name}: after point {} ({point}): {left:?} left", n + 1);
        std::fs::remove_dir_all(d).unwrap();
    }
    std::fs::remove_dir_all(straight).unwrap();
    eprintln!("{name}: {} crash points, each ends as the straight run", points.len());
    points.len()
}

/// A finished run in `d/in/run` (copied from one trained once), for the commands that read one.
fn with_run(source: &Path) -> impl Fn(&Path) + '_ {
    move |d: &Path| {
        let run = d.join("in/run");
        std::fs::create_dir_all(&run).unwrap();
        for entry in std::fs::read_dir(source).unwrap().flatten() {
            if entry.path().is_file() {
                std::fs::copy(entry.path(), run.join(entry.file_name())).unwrap();
            }
        }
    }
}

#[test]
fn every_crash_point_of_each_command_ends_as_the_straight_run() {
    let train = |d: &Path| {
        words(&format!("train --data synthetic:40 --batch-size 8 --epochs 2 --no-eval --out {}/run", d.display()))
    };
    let trained = every_point("train", &|_| {}, &train, &["--resume"]);
    assert!(trained >= 20, "train: only {trained} points");

    let source = dir("source");
    let (code, said) = autojoin(&train(&source), &[]);
    assert_eq!(code, Some(0), "{said}");
    let run = source.join("run");
    let prepared = with_run(&run);
    let eval = |d: &Path| words(&format!("eval --run {}/in/run --suite clean --limit 8", d.display()));
    let evaluated = every_point("eval", &prepared, &eval, &[]);
    let predict = |d: &Path| {
        words(&format!("predict --run {0}/in/run --data synthetic:6 --out {0}/predictions.csv", d.display()))
    };
    let predicted = every_point("predict", &prepared, &predict, &[]);
    let export = |d: &Path| words(&format!("export --run {0}/in/run --out {0}/model.onnx", d.display()));
    let exported = every_point("export", &prepared, &export, &[]);
    let synth = |d: &Path| words(&format!("data synth --count 5 --out {}/set", d.display()));
    let synthesised = every_point("synth", &|_| {}, &synth, &[]);
    let compare = |d: &Path| {
        words(&format!(
            "compare --methods standard --data synthetic:40 --batch-size 8 --epochs 1 --suites clean --limit 8 --out {}/c",
            d.display()
        ))
    };
    let compared = every_point("compare", &|_| {}, &compare, &[]);
    for (name, n) in [
        ("eval", evaluated),
        ("predict", predicted),
        ("export", exported),
        ("synth", synthesised),
        ("compare", compared),
    ] {
        assert!(n >= 2, "{name}: only {n} points");
    }
    std::fs::remove_dir_all(source).unwrap();
}

/// `ablate` (several variants through compare's machinery), at its smallest study's points.
#[test]
fn every_crash_point_of_an_ablation_ends_as_the_straight_run() {
    let ablate = |d: &Path| {
        words(&format!(
            "ablate --study dae --data synthetic:24 --batch-size 8 --epochs 1 --suites clean --limit 4 --out {}/a",
            d.display()
        ))
    };
    let points = every_point("ablate", &|_| {}, &ablate, &[]);
    assert!(points >= 20, "ablate: only {points} points");
}
