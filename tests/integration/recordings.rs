//! Recordings as people have them: Udacity simulator logs and DonkeyCar tubs (written by
//! `autojoin data synth --format`, then given the quirks real ones have: the recording
//! machine's absolute paths, a header line, a missing image, a deleted record), and the AutoJoin
//! authors' layout, whose labels are already wheel degrees / 15.06.

use std::path::{Path, PathBuf};
use std::process::Command;

use autojoin::data::{self, Cameras, LoadOptions, STEERING_RATIO, Source, SynthSpec};

fn dir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("autojoin-recordings-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    d
}

fn synth(format: &str, dir: &Path, count: usize) {
    let spec = SynthSpec { dir: dir.to_path_buf(), count, seed: 5, size: None };
    data::write_synthetic(data::format_named(format).unwrap(), &spec).unwrap();
}

fn load(path: &Path, options: &LoadOptions) -> autojoin::Result<data::Dataset> {
    data::load(&Source::parse(path.to_str().unwrap())?, options).map(|(d, _)| d)
}

fn autojoin(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_autojoin")).args(args).output().unwrap()
}

/// The same frames as a SullyChen folder (wheel degrees) and in the authors' layout (labels
/// already divided by 15.06) load with the same labels: once written by `data synth`, once by
/// hand from the SullyChen index.
#[test]
fn the_authors_layout_gives_the_labels_of_the_same_frames_sullychen_index() {
    let (sully, authors, by_hand) = (dir("same-sully"), dir("same-authors"), dir("same-by-hand"));
    synth("sullychen", &sully, 10);
    synth("authors", &authors, 10);
    let a = load(&sully, &LoadOptions::default()).unwrap();
    let b = load(&authors, &LoadOptions::default()).unwrap();
    assert_eq!(a.len(), 10);
    for (x, y) in a.labels.iter().zip(&b.labels) {
        assert!((x - y).abs() < 1e-5, "{x} vs {y}");
    }
    // By hand: the SullyChen index's wheel degrees / 15.06, as Shen et al.'s standardize_data.py
    // writes them, the images copied under train/ and test/clean/.
    let index = std::fs::read_to_string(sully.join("data.txt")).unwrap();
    let (mut train, mut test) = (String::new(), String::new());
    for (k, line) in index.lines().enumerate() {
        let (name, wheel) = line.split_once(' ').unwrap();
        let (rows, folder) = if k < 7 { (&mut train, "train") } else { (&mut test, "test/clean") };
        std::fs::create_dir_all(by_hand.join(folder)).unwrap();
        std::fs::copy(sully.join(name), by_hand.join(folder).join(name)).unwrap();
        *rows += &format!("{name},frame {k},{}\n", wheel.parse::<f64>().unwrap() / 15.06);
    }
    std::fs::write(by_hand.join("labels_train.csv"), train).unwrap();
    std::fs::write(by_hand.join("labels_test.csv"), test).unwrap();
    let c = load(&by_hand, &LoadOptions::default()).unwrap();
    for (x, y) in a.labels.iter().zip(&c.labels) {
        assert!((x - y).abs() < 1e-6, "{x} vs {y}");
    }
    let std = |l: &[f32]| {
        let m = l.iter().sum::<f32>() / l.len() as f32;
        (l.iter().map(|v| (v - m).powi(2)).sum::<f32>() / l.len() as f32).sqrt()
    };
    assert!((std(&a.labels) - std(&c.labels)).abs() < 1e-5, "data stats' std agrees");
    for d in [sully, authors, by_hand] {
        std::fs::remove_dir_all(d).unwrap();
    }
}

/// A Udacity log as the simulator writes it (no header, absolute paths) read from another
/// machine: every path is stale, so each image is found as `IMG/<name>` beside the log; the
/// steering in [-1, 1] becomes wheel degrees by --angle-scale (default 25 degrees x 15.06); a
/// header line is recognised only as the seven column names; a missing image names the log's
/// line (or is skipped); all three cameras with --cameras all, their side images' steering
/// moved by --side-offset and kept out of validation and test.
#[test]
fn a_udacity_log_from_another_machine_loads_with_every_camera() {
    let recorded = dir("udacity-recorded");
    synth("udacity", &recorded, 30);
    let log = std::fs::read_to_string(recorded.join("driving_log.csv")).unwrap();
    let first = log.lines().next().unwrap();
    assert!(first.starts_with('/') && first.contains("/IMG/center_"), "absolute paths: {first}");
    assert_eq!(first.split(',').count(), 7);
    // Moved to another machine: the recorded paths no longer exist.
    let moved = dir("udacity-moved");
    std::fs::rename(&recorded, &moved).unwrap();
    let set = load(&moved, &LoadOptions::default()).unwrap();
    assert_eq!(set.len(), 30);
    let steering: Vec<f32> = log.lines().map(|l| l.split(',').nth(3).unwrap().parse().unwrap()).collect();
    for (label, s) in set.labels.iter().zip(&steering) {
        assert!((label - s * 25.0).abs() < 1e-4, "{label} vs {s} x 25");
    }
    let scaled = load(
        &moved.join("driving_log.csv"),
        &LoadOptions { angle_scale: Some(2.0 * STEERING_RATIO), ..LoadOptions::default() },
    )
    .unwrap();
    assert!((scaled.labels[3] - steering[3] * 2.0).abs() < 1e-5);
    // Newer versions' header line.
    let header = format!("center,left,right,steering,throttle,brake,speed\n{log}");
    std::fs::write(moved.join("driving_log.csv"), &header).unwrap();
    assert_eq!(load(&moved, &LoadOptions::default()).unwrap().len(), 30);
    // A header of other names is a frame, and a bad one.
    std::fs::write(moved.join("driving_log.csv"), format!("centre,left,right,steer,throttle,brake,speed\n{log}"))
        .unwrap();
    let err = load(&moved, &LoadOptions::default()).unwrap_err().to_string();
    assert!(err.contains("driving_log.csv:1") && err.contains("steering \"steer\""), "{err}");
    // A missing image.
    std::fs::write(moved.join("driving_log.csv"), &log).unwrap();
    let gone = first.split(',').next().unwrap().rsplit('/').next().unwrap().to_string();
    let line5: String = log.lines().nth(4).unwrap().split(',').next().unwrap().rsplit('/').next().unwrap().into();
    std::fs::remove_file(moved.join("IMG").join(&line5)).unwrap();
    let err = load(&moved, &LoadOptions::default()).unwrap_err().to_string();
    assert!(err.contains("driving_log.csv:5") && err.contains(&line5) && err.contains("--skip-bad"), "{err}");
    let skipped = load(&moved, &LoadOptions::skipping_bad(true)).unwrap();
    assert_eq!(skipped.len(), 29);
    assert!(!gone.is_empty());
    // Steering outside the simulator's range.
    let wild = log.replacen(&format!(",{},", steering[0]), ",1.5,", 1);
    std::fs::write(moved.join("driving_log.csv"), wild).unwrap();
    let err = load(&moved, &LoadOptions::default()).unwrap_err().to_string();
    assert!(err.contains("driving_log.csv:1") && err.contains("outside [-1, 1]"), "{err}");
    std::fs::write(moved.join("driving_log.csv"), &log).unwrap();
    std::fs::copy(moved.join("IMG").join(format!("left{}", &line5["center".len()..])), moved.join("IMG").join(&line5))
        .unwrap();
    // All three cameras.
    let all = LoadOptions { cameras: Cameras::All, ..LoadOptions::default() };
    let three = load(&moved, &all).unwrap();
    assert_eq!(three.len(), 90);
    let views = three.views.as_ref().unwrap();
    for (k, s) in steering.iter().enumerate() {
        let (c, l, r) = (3 * k, 3 * k + 1, 3 * k + 2);
        assert!(!views[c].side && views[l].side && views[r].side);
        assert!((three.labels[l] - (s + 0.2) * 25.0).abs() < 1e-4, "left camera steers back right");
        assert!((three.labels[r] - (s - 0.2) * 25.0).abs() < 1e-4);
    }
    let splits = data::Splits::of(&three, 0, data::SplitMode::Auto, moved.to_str().unwrap()).unwrap();
    assert!(splits.test.iter().chain(&splits.validation).all(|&i| !views[i].side), "side cameras only train");
    let row_of = |i: usize| views[i].row;
    for &t in &splits.test {
        assert!(splits.train.iter().all(|&i| row_of(i) != row_of(t)), "a row's images share one split");
    }
    assert_eq!(splits.test.len() + splits.validation.len() + splits.train.len() / 3, 30);
    std::fs::remove_dir_all(moved).unwrap();
}

/// A DonkeyCar v2 tub as DonkeyCar writes one (catalogs of records, images in `images/`): its
/// `user/angle` in [-1, 1] by --angle-scale; a record marked deleted in the manifest is no
/// frame; a missing image names the catalog's line. A v1 tub (`record_N.json` beside the
/// images) reads in the order of N.
#[test]
fn donkeycar_tubs_of_both_versions_load() {
    let tub = dir("donkey");
    synth("donkey", &tub, 12);
    let set = load(&tub, &LoadOptions::default()).unwrap();
    assert_eq!(set.len(), 12);
    let catalog = std::fs::read_to_string(tub.join("catalog_0.catalog")).unwrap();
    let angles: Vec<f64> = catalog
        .lines()
        .map(|l| serde_json::from_str::<serde_json::Value>(l).unwrap()["user/angle"].as_f64().unwrap())
        .collect();
    assert!((set.labels[4] as f64 - angles[4] * 25.0).abs() < 1e-4);
    let manifest = std::fs::read_to_string(tub.join("manifest.json")).unwrap();
    std::fs::write(tub.join("manifest.json"), manifest.replace("\"deleted_indexes\":[]", "\"deleted_indexes\":[2,7]"))
        .unwrap();
    let kept = load(&tub, &LoadOptions::default()).unwrap();
    assert_eq!(kept.len(), 10);
    assert!((kept.labels[2] as f64 - angles[3] * 25.0).abs() < 1e-4, "record 2 is gone");
    std::fs::remove_file(tub.join("images/5_cam_image_array_.jpg")).unwrap();
    let err = load(&tub, &LoadOptions::default()).unwrap_err().to_string();
    assert!(err.contains("catalog_0.catalog:6") && err.contains("5_cam_image_array_.jpg"), "{err}");
    assert_eq!(load(&tub, &LoadOptions::skipping_bad(true)).unwrap().len(), 9);
    let err = data::load(
        &Source::parse(tub.to_str().unwrap()).unwrap(),
        &LoadOptions { cameras: Cameras::All, ..LoadOptions::default() },
    )
    .unwrap_err()
    .to_string();
    assert!(err.contains("--cameras all applies to Udacity"), "{err}");
    // Version 1, by hand: records out of name order on disk, a frame of angle -0.5.
    let v1 = dir("donkey-v1");
    std::fs::create_dir_all(&v1).unwrap();
    for (n, angle) in [(10, 0.25), (2, -0.5), (1, 1.0)] {
        std::fs::copy(tub.join("images/0_cam_image_array_.jpg"), v1.join(format!("{n}_cam-image_array_.jpg"))).unwrap();
        let record = serde_json::json!({"cam/image_array": format!("{n}_cam-image_array_.jpg"), "user/angle": angle});
        std::fs::write(v1.join(format!("record_{n}.json")), record.to_string()).unwrap();
    }
    let old = load(&v1, &LoadOptions::default()).unwrap();
    assert_eq!(old.labels, [25.0, -12.5, 6.25]);
    for d in [tub, v1] {
        std::fs::remove_dir_all(d).unwrap();
    }
}

/// `--angle-scale` applies only to recordings in [-1, 1], and is a positive number of degrees.
#[test]
fn recording_options_are_refused_where_they_mean_nothing() {
    let sully = dir("options");
    synth("sullychen", &sully, 3);
    let scaled = LoadOptions { angle_scale: Some(100.0), ..LoadOptions::default() };
    let err = load(&sully, &scaled).unwrap_err().to_string();
    assert!(err.contains("--angle-scale applies to") && err.contains("SullyChen"), "{err}");
    let err = data::load(&Source::Synthetic { count: 4, seed: 0 }, &scaled).unwrap_err().to_string();
    assert!(err.contains("synthetic set"), "{err}");
    let tub = dir("options-tub");
    synth("donkey", &tub, 3);
    let err = load(&tub, &LoadOptions { angle_scale: Some(-3.0), ..LoadOptions::default() }).unwrap_err().to_string();
    assert!(err.contains("--angle-scale -3"), "{err}");
    // A folder of two formats is named, not guessed.
    std::fs::copy(sully.join("data.txt"), tub.join("data.txt")).unwrap();
    let err = Source::parse(tub.to_str().unwrap()).unwrap_err().to_string();
    assert!(err.contains("more than one format") && err.contains("DonkeyCar") && err.contains("SullyChen"), "{err}");
    for d in [sully, tub] {
        std::fs::remove_dir_all(d).unwrap();
    }
}

/// Both recordings end to end from the command line: `data stats` says the format and unit,
/// `data preview` draws a grid, `train` trains (all three Udacity cameras) and `eval` evaluates
/// the run's test frames.
#[test]
fn udacity_and_donkeycar_recordings_train_and_evaluate_end_to_end() {
    for (format, extra) in [("udacity", &["--cameras", "all"][..]), ("donkey", &[][..])] {
        let d = dir(&format!("e2e-{format}"));
        let data = d.join("recording");
        let made = autojoin(&["data", "synth", "--format", format, "--count", "40", "--out", data.to_str().unwrap()]);
        assert!(made.status.success(), "{}", String::from_utf8_lossy(&made.stderr));
        let stats = autojoin(&["data", "stats", "--data", data.to_str().unwrap()]);
        let said = String::from_utf8_lossy(&stats.stdout).to_string();
        assert!(stats.status.success() && said.contains("frames: 40") && said.contains("in [-1, 1] x 376.5"), "{said}");
        let grid = d.join("preview.png");
        let preview = autojoin(&["data", "preview", "--data", data.to_str().unwrap(), "--out", grid.to_str().unwrap()]);
        assert!(preview.status.success() && grid.exists(), "{}", String::from_utf8_lossy(&preview.stderr));
        let run = d.join("run");
        let mut args = vec!["train", "--method", "standard", "--data", data.to_str().unwrap(), "--epochs", "1"];
        args.extend(["--batch-size", "4", "--no-eval", "--out", run.to_str().unwrap()]);
        args.extend(extra);
        let trained = autojoin(&args);
        assert!(trained.status.success(), "{format}: {}", String::from_utf8_lossy(&trained.stderr));
        // The suites are checked elsewhere: here that the run's own test frames evaluate.
        let evaluated = autojoin(&["eval", "--run", run.to_str().unwrap(), "--suite", "clean", "--limit", "4"]);
        assert!(evaluated.status.success(), "{format}: {}", String::from_utf8_lossy(&evaluated.stderr));
        let report = std::fs::read_to_string(run.join("report.md")).unwrap();
        assert!(report.contains("4 test frames") && report.contains("| clean |"), "{report}");
        let config: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(run.join("config.json")).unwrap()).unwrap();
        assert_eq!(config["cameras"], if extra.is_empty() { "center" } else { "all" }, "the run records its options");
        std::fs::remove_dir_all(d).unwrap();
    }
}

/// Nothing guessed: a line that is almost a header, or almost a frame, is refused naming the
/// file, line and field — never taken for something else.
#[test]
fn an_index_line_that_is_almost_right_is_refused_naming_file_line_and_field() {
    let d = dir("almost");
    std::fs::create_dir_all(d.join("img")).unwrap();
    std::fs::write(
        d.join("img/a.jpg"),
        std::fs::read(Path::new(env!("CARGO_MANIFEST_DIR")).join("assets/sample-frame.jpg")).unwrap(),
    )
    .unwrap();
    let cases: &[(&str, &str, &str)] = &[
        // A CSV index whose first line names a column the format does not define is a frame.
        ("index.csv", "path,angle,speed\nimg/a.jpg,1\n", "index.csv:1: angle \"speed\" is not a number"),
        ("index.csv", "path,path,angle\nimg/a.jpg,img/a.jpg,1\n", "index.csv:1: the header names `path` twice"),
        ("index.csv", "angle,split\n1,train\n", "index.csv:1: a header names both `path` and `angle`"),
        ("index.csv", "path,angle,split\nimg/a.jpg,1\n", "index.csv:2: 2 fields, the header has 3"),
        ("index.csv", "img/a.jpg,1\nimg/a.jpg;2\n", "index.csv:2: expected `path,angle`"),
        ("index.csv", "img/a.jpg,1\n,2\n", "index.csv:2: no image path"),
        ("driving_log.csv", "img/a.jpg,img/a.jpg,img/a.jpg,0.1,0,0\n", "driving_log.csv:1: 6 fields, expected 7"),
        (
            "driving_log.csv",
            "img/a.jpg,img/a.jpg,img/a.jpg,0.1,full,0,3\n",
            "driving_log.csv:1: throttle \"full\" is not a number",
        ),
        ("driving_log.csv", ",img/a.jpg,img/a.jpg,0.1,0,0,3\n", "driving_log.csv:1: no image in the center column"),
    ];
    for (name, text, says) in cases {
        let index = d.join(name);
        std::fs::write(&index, text).unwrap();
        let err = load(&index, &LoadOptions::default()).map(|s| s.len()).unwrap_err().to_string();
        assert!(err.contains(says), "{text:?}: {err}");
        std::fs::remove_file(&index).unwrap();
    }
    // The authors' index knows no header: a first row of names is a bad frame.
    let authors = dir("almost-authors");
    std::fs::create_dir_all(authors.join("train")).unwrap();
    std::fs::write(authors.join("labels_train.csv"), "name,label\n").unwrap();
    std::fs::write(authors.join("labels_test.csv"), "").unwrap();
    let err = load(&authors, &LoadOptions::default()).unwrap_err().to_string();
    assert!(err.contains("labels_train.csv:1: label \"label\" is not a number"), "{err}");
    // A tub's records and manifest.
    let tub = dir("almost-tub");
    synth("donkey", &tub, 3);
    let catalog = std::fs::read_to_string(tub.join("catalog_0.catalog")).unwrap();
    let manifest = std::fs::read_to_string(tub.join("manifest.json")).unwrap();
    let broken: [(&str, String, &str); 5] = [
        ("catalog_0.catalog", catalog.replacen("{", "[", 1), "catalog_0.catalog:1: not a JSON record"),
        (
            "catalog_0.catalog",
            catalog.replacen("user/angle", "user/angel", 1),
            "catalog_0.catalog:1: no `user/angle` number",
        ),
        ("manifest.json", "[]\n[]\n{}\n{}\n".into(), "manifest.json: 4 JSON lines; a v2 manifest has five"),
        ("manifest.json", format!("{manifest}{{"), "manifest.json: line 6 is not JSON"),
        ("manifest.json", manifest.replacen("{", "{,", 1), "manifest.json: line 3 is not JSON"),
    ];
    for (file, text, says) in broken {
        let original = std::fs::read(tub.join(file)).unwrap();
        std::fs::write(tub.join(file), text).unwrap();
        let err = load(&tub, &LoadOptions::default()).unwrap_err().to_string();
        assert!(err.contains(says), "{file}: {err}");
        std::fs::write(tub.join(file), original).unwrap();
    }
    for d in [d, authors, tub] {
        std::fs::remove_dir_all(d).unwrap();
    }
}
