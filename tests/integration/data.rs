//! Data sources as a user meets them: both SullyChen line forms, CSV with and without header,
//! every kind of bad entry, and the synth -> stats round trip.

use std::path::{Path, PathBuf};
use std::process::Command;

use autojoin::data::{self, Source, SplitMode, Splits};

fn dir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("autojoin-data-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn jpeg(path: &Path, w: u32, h: u32, shade: u8) {
    image::RgbImage::from_fn(w, h, |x, y| image::Rgb([shade, (x % 256) as u8, (y % 256) as u8])).save(path).unwrap();
}

#[test]
fn sullychen_reads_both_line_forms_and_converts_wheel_degrees() {
    let d = dir("sully");
    jpeg(&d.join("0.jpg"), 455, 256, 10);
    jpeg(&d.join("1.jpg"), 455, 256, 200);
    std::fs::write(d.join("data.txt"), "0.jpg 15.06\n1.jpg -30.12,2018-10-26 09:16:31:339\n\n").unwrap();
    let (set, report) =
        data::load(&Source::parse(d.to_str().unwrap()).unwrap(), &autojoin::data::LoadOptions::default()).unwrap();
    assert_eq!(set.len(), 2);
    assert!(report.skipped.is_empty());
    assert!((set.labels[0] - 1.0).abs() < 1e-6 && (set.labels[1] + 2.0).abs() < 1e-6, "{:?}", set.labels);
    assert_eq!(set.images.len(), 2 * autojoin::frame::LEN, "frames are resized to 200x66 RGB");
    // Area averaging keeps the flat red channel (up to JPEG's loss).
    assert!(set.image(1).chunks_exact(3).all(|p| p[0].abs_diff(200) <= 8));
}

#[test]
fn csv_with_and_without_header_paths_relative_to_the_index() {
    let d = dir("csv");
    std::fs::create_dir_all(d.join("img")).unwrap();
    jpeg(&d.join("img/a.png"), 200, 66, 1);
    jpeg(&d.join("img/b.png"), 300, 100, 2);
    std::fs::write(d.join("with.csv"), "path,angle\nimg/a.png,3.0\nimg/b.png,-6.0\n").unwrap();
    std::fs::write(d.join("without.csv"), "img/a.png,3.0\nimg/b.png,-6.0\n").unwrap();
    // As a spreadsheet saves it: a byte order mark, capitals, quoted fields, CRLF line ends.
    std::fs::write(
        d.join("saved.csv"),
        "\u{feff}\"Path\",\"Angle\",\"Split\"\r\n\"img/a.png\",\"3.0\",\"train\"\r\n\"img/b.png\",\"-6.0\",\"validation\"\r\n",
    )
    .unwrap();
    for name in ["with.csv", "without.csv", "saved.csv"] {
        let (set, _) = data::load(
            &Source::parse(d.join(name).to_str().unwrap()).unwrap(),
            &autojoin::data::LoadOptions::default(),
        )
        .unwrap();
        assert_eq!(set.len(), 2, "{name}");
        assert!((set.labels[1] * data::STEERING_RATIO + 6.0).abs() < 1e-5);
    }
}

#[test]
fn every_bad_entry_names_the_file_and_line_and_skip_bad_reports_them() {
    let d = dir("bad");
    jpeg(&d.join("good.jpg"), 64, 32, 5);
    std::fs::write(d.join("corrupt.jpg"), b"this is not a jpeg").unwrap();
    let cases = [
        ("missing.jpg 1.0", "missing.jpg"),
        ("corrupt.jpg 1.0", "corrupt.jpg"),
        ("good.jpg", "expected `NAME.jpg ANGLE`"),
        ("good.jpg abc", "not a number"),
        ("good.jpg inf", "not finite"),
        ("good.jpg NaN", "not finite"),
    ];
    for (line, what) in cases {
        std::fs::write(d.join("data.txt"), format!("good.jpg 2.0\n{line}\ngood.jpg 3.0\n")).unwrap();
        let source = Source::parse(d.to_str().unwrap()).unwrap();
        let err = data::load(&source, &autojoin::data::LoadOptions::default()).unwrap_err().to_string();
        assert!(err.contains("data.txt:2") && err.contains(what), "{line:?}: {err}");
        let (set, report) = data::load(&source, &autojoin::data::LoadOptions::skipping_bad(true)).unwrap();
        assert_eq!(set.len(), 2, "{line:?}: the two good frames remain");
        assert_eq!(report.skipped.len(), 1);
        assert!(report.summary().unwrap().contains("data.txt:2"));
    }
    // Nothing usable at all is an error, with or without --skip-bad.
    std::fs::write(d.join("data.txt"), "missing.jpg 1.0\n").unwrap();
    let source = Source::parse(d.to_str().unwrap()).unwrap();
    assert!(
        data::load(&source, &autojoin::data::LoadOptions::skipping_bad(true))
            .unwrap_err()
            .to_string()
            .contains("no usable frames")
    );
    std::fs::write(d.join("data.txt"), "").unwrap();
    assert!(data::load(&source, &autojoin::data::LoadOptions::default()).is_err());
    assert!(Source::parse("/no/such/place").is_err());
    assert!(Source::parse("synthetic:0").is_err());
}

#[test]
fn splits_are_deterministic_disjoint_and_complete() {
    let s = Splits::new(1000, 7);
    assert_eq!(s, Splits::new(1000, 7));
    assert_ne!(s, Splits::new(1000, 8));
    assert_eq!((s.test.len(), s.validation.len(), s.train.len()), (200, 80, 720));
    let mut all: Vec<usize> = s.train.iter().chain(&s.validation).chain(&s.test).copied().collect();
    all.sort();
    assert_eq!(all, (0..1000).collect::<Vec<_>>());
}

/// A block split deals out whole blocks of neighbouring frames (a recorded drive's neighbours
/// are near-identical, so a random split leaks training frames into the test set): disjoint and
/// complete, about 20% / 8% / 72%, and a test frame's neighbours are test frames except at the
/// edges of its block. `auto` means blocks for recorded data and random for the synthetic set.
#[test]
fn block_splits_keep_neighbouring_frames_together() {
    use autojoin::data::SPLIT_BLOCK;
    let len = 5000;
    let s = Splits::with_mode(len, 3, SplitMode::Blocks, "drive/");
    let mut all: Vec<usize> = s.train.iter().chain(&s.validation).chain(&s.test).copied().collect();
    all.sort();
    assert_eq!(all, (0..len).collect::<Vec<_>>());
    assert_eq!((s.test.len(), s.validation.len(), s.train.len()), (1000, 400, 3600));
    let in_test: std::collections::HashSet<usize> = s.test.iter().copied().collect();
    let crossings = (1..len).filter(|&i| in_test.contains(&i) != in_test.contains(&(i - 1))).count();
    assert!(crossings <= 2 * s.test.len() / SPLIT_BLOCK, "{crossings} test/other boundaries");
    let random = Splits::with_mode(len, 3, SplitMode::Random, "drive/");
    let random_crossings = {
        let t: std::collections::HashSet<usize> = random.test.iter().copied().collect();
        (1..len).filter(|&i| t.contains(&i) != t.contains(&(i - 1))).count()
    };
    assert!(random_crossings > 10 * crossings, "a random split scatters: {random_crossings}");
    assert_eq!(Splits::with_mode(len, 3, SplitMode::Auto, "drive/"), s);
    assert_eq!(Splits::with_mode(len, 3, SplitMode::Auto, "synthetic:5000"), Splits::new(len, 3));
    // A small source still gets enough blocks for all three splits.
    let small = Splits::with_mode(60, 1, SplitMode::Blocks, "a.csv");
    assert!(!small.test.is_empty() && !small.validation.is_empty() && small.train.len() > 30, "{small:?}");
}

/// The authors' layout: `labels_train.csv` (`NAME.ext,...,LABEL`, images in `train/` as
/// `NAME.jpg`, the label already wheel degrees / 15.06) and `labels_test.csv` (images in
/// `test/clean/`). The test split is exactly the test index, validation a tenth of the training
/// index; `--split random` may still mix them.
#[test]
fn the_authors_train_and_test_indexes_are_the_given_split() {
    let d = dir("authors");
    std::fs::create_dir_all(d.join("train")).unwrap();
    std::fs::create_dir_all(d.join("test/clean")).unwrap();
    let mut train = String::new();
    for i in 0..30 {
        jpeg(&d.join(format!("train/{i}.jpg")), 455, 256, i as u8);
        train += &format!("{i}.png,frame {i},{}\n", i as f32 * 1.5);
    }
    jpeg(&d.join("test/clean/t0.jpg"), 455, 256, 100);
    jpeg(&d.join("test/clean/t1.jpg"), 455, 256, 101);
    std::fs::write(d.join("labels_train.csv"), train).unwrap();
    std::fs::write(d.join("labels_test.csv"), "t0.jpg,-15.06\nt1.jpg,30.12\n").unwrap();
    let name = d.to_str().unwrap();
    let source = Source::parse(name).unwrap();
    assert_eq!(source, Source::Files { format: &data::authors::Authors, path: d.clone() });
    let (set, _) = data::load(&source, &autojoin::data::LoadOptions::default()).unwrap();
    assert_eq!(set.len(), 32);
    assert!((set.labels[31] - 30.12).abs() < 1e-6 && (set.labels[3] - 4.5).abs() < 1e-6, "labels as given");
    let s = Splits::of(&set, 3, SplitMode::Auto, name).unwrap();
    assert_eq!(s.test, [30, 31]);
    assert_eq!(s.validation.len(), 3);
    let mut all: Vec<usize> = s.train.iter().chain(&s.validation).copied().collect();
    all.sort();
    assert_eq!(all, (0..30).collect::<Vec<_>>());
    assert_eq!(s, Splits::of(&set, 3, SplitMode::Given, name).unwrap());
    assert_eq!(Splits::of(&set, 3, SplitMode::Random, name).unwrap(), Splits::new(32, 3));
    std::fs::remove_file(d.join("labels_test.csv")).unwrap();
    let err = source.check(&autojoin::data::LoadOptions::default()).unwrap_err().to_string();
    assert!(err.contains("labels_test.csv"), "{err}");
}

/// A CSV index whose header names a `split` column gives each frame's split (train, val or
/// test); a bad split names the file and line; `--split given` on a source without one is
/// refused.
#[test]
fn a_split_column_gives_each_frames_split() {
    let d = dir("split-column");
    for i in 0..6 {
        jpeg(&d.join(format!("{i}.jpg")), 200, 66, i as u8);
    }
    let rows =
        "split,angle,path\ntrain,1,0.jpg\ntest,2,1.jpg\nval,3,2.jpg\ntrain,4,3.jpg\nTEST,5,4.jpg\ntrain,6,5.jpg\n";
    let index = d.join("index.csv");
    std::fs::write(&index, rows).unwrap();
    let name = index.to_str().unwrap();
    let (set, _) = data::load(&Source::parse(name).unwrap(), &autojoin::data::LoadOptions::default()).unwrap();
    assert_eq!(set.labels.iter().map(|l| (l * 15.06).round()).collect::<Vec<_>>(), [1.0, 2.0, 3.0, 4.0, 5.0, 6.0]);
    let s = Splits::of(&set, 1, SplitMode::Auto, name).unwrap();
    assert_eq!((s.train, s.validation, s.test), (vec![0, 3, 5], vec![2], vec![1, 4]));
    std::fs::write(&index, "path,angle,split\n0.jpg,1,train\n1.jpg,2,holdout\n").unwrap();
    let err =
        data::load(&Source::parse(name).unwrap(), &autojoin::data::LoadOptions::default()).unwrap_err().to_string();
    assert!(err.contains("index.csv:3") && err.contains("holdout"), "{err}");
    let (synthetic, _) =
        data::load(&Source::parse("synthetic:20").unwrap(), &autojoin::data::LoadOptions::default()).unwrap();
    let err = Splits::of(&synthetic, 1, SplitMode::Given, "synthetic:20").unwrap_err().to_string();
    assert!(err.contains("--split given"), "{err}");
}

#[test]
fn synthetic_frames_are_deterministic_and_labels_spread_like_driving() {
    let (a, la) = data::synthetic::render_many(3, 400, 200, 66);
    let (b, lb) = data::synthetic::render_many(3, 400, 200, 66);
    assert_eq!((a, la.clone()), (b, lb));
    let mean = la.iter().sum::<f32>() / la.len() as f32;
    let gentle = la.iter().filter(|l| l.abs() < 2.0).count();
    let sharp = la.iter().filter(|l| l.abs() > 4.0).count();
    assert!(mean.abs() < 0.5, "mean {mean}");
    assert!(gentle > la.len() / 2 && sharp > 0, "mostly gentle with a tail: {gentle} gentle, {sharp} sharp");
}

#[test]
fn synth_then_stats_round_trips_through_real_files() {
    let d = dir("synth");
    let exe = env!("CARGO_BIN_EXE_autojoin");
    let out = d.join("set");
    let run =
        Command::new(exe).args(["data", "synth", "--out", out.to_str().unwrap(), "--count", "200"]).output().unwrap();
    assert!(run.status.success(), "{}", String::from_utf8_lossy(&run.stderr));
    let stats = Command::new(exe).args(["data", "stats", "--data", out.to_str().unwrap()]).output().unwrap();
    assert!(stats.status.success());
    let said = String::from_utf8_lossy(&stats.stdout).to_string();
    assert!(said.contains("\nframes: 200\n") && !said.contains("best possible"), "{said}");
    assert!(said.contains("SullyChen folder") && said.contains("labels from: steering-wheel degrees"), "{said}");
    // The same frames in memory: the source knows how well any model can do on them.
    let stats = Command::new(exe).args(["data", "stats", "--data", "synthetic:200"]).output().unwrap();
    let said = String::from_utf8_lossy(&stats.stdout).to_string();
    let best = autojoin::metrics::synthetic_best_possible(0, 0..200);
    assert!(said.contains(&format!("best possible: MA {:.1} %, MAE {:.2}", best.ma, best.mae)), "{said}");
    // The labels on disk are the in-memory ones (the JPEGs do not affect them).
    let (disk, _) =
        data::load(&Source::parse(out.to_str().unwrap()).unwrap(), &autojoin::data::LoadOptions::default()).unwrap();
    let (memory, _) =
        data::load(&Source::Synthetic { count: 200, seed: 0 }, &autojoin::data::LoadOptions::default()).unwrap();
    for (a, b) in disk.labels.iter().zip(&memory.labels) {
        assert!((a - b).abs() < 1e-5, "{a} vs {b}");
    }
    // The decoded frames look like the in-memory ones (JPEG and resizing aside).
    let diff: f64 = disk.images.iter().zip(&memory.images).map(|(&x, &y)| (x as f64 - y as f64).abs()).sum::<f64>()
        / disk.images.len() as f64;
    assert!(diff < 20.0, "mean absolute difference {diff}");
}
