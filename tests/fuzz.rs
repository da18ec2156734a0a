//! Property tests of every parser a user's file reaches: the SullyChen and CSV indexes,
//! `config.json`, and safetensors models and checkpoints. Each must give a value or an error
//! that names the file, never a panic. `AUTOJOIN_FUZZ_CASES=N` runs N cases per parser (the
//! default keeps `cargo test` quick); each test prints how many it ran.

use std::path::{Path, PathBuf};

use autojoin::data::{self, Format};
use autojoin::nn::{self, Objective};
use autojoin::run::RunDir;
use autojoin::train::TrainConfig;
use proptest::prelude::*;
use proptest::test_runner::{Config, TestRunner};

fn cases(default: u32) -> u32 {
    std::env::var("AUTOJOIN_FUZZ_CASES").ok().and_then(|v| v.parse().ok()).unwrap_or(default)
}

fn runner(default: u32) -> TestRunner {
    TestRunner::new(Config { cases: cases(default), failure_persistence: None, ..Config::default() })
}

fn temp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("autojoin-fuzz-{name}-{}", std::process::id()));
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// Lines that look like index lines, mostly: names, angles (good, bad, huge, NaN), dates,
/// separators, stray unicode.
fn index_text() -> impl Strategy<Value = String> {
    let angle = prop_oneof![
        any::<f32>().prop_map(|v| v.to_string()),
        Just("nan".to_string()),
        Just("-inf".to_string()),
        Just("1e40".to_string()),
        "[-+]?[0-9]{0,4}\\.?[0-9]{0,3}",
        "\\PC{0,6}",
    ];
    let line = prop_oneof![
        (r"[a-z0-9_]{0,8}\.jpg", angle.clone(), r"(,2018-10-2[0-9] [0-9:]{0,12})?")
            .prop_map(|(n, a, d)| format!("{n} {a}{d}")),
        (r"[a-z/\.\x22 ]{0,12}", angle).prop_map(|(p, a)| format!("{p},{a}")),
        "\\PC{0,30}",
        Just(String::new()),
    ];
    prop::collection::vec(line, 0..12).prop_map(|lines| lines.join("\n"))
}

#[test]
fn index_parsers_never_panic_and_name_file_and_line() {
    let index = Path::new("/data/set/data.txt");
    let mut runner = runner(1000);
    let ran = std::cell::Cell::new(0);
    runner
        .run(&(index_text(), any::<bool>()), |(text, csv)| {
            ran.set(ran.get() + 1);
            let format = if csv { Format::Csv } else { Format::SullyChen };
            let lines = text.lines().count();
            let (entries, problems) = data::parse_index(&text, format, index, Path::new("/data/set"));
            for p in &problems {
                prop_assert!(p.to_string().starts_with("/data/set/data.txt:"), "{p}");
                prop_assert!((1..=lines).contains(&p.line));
            }
            for e in &entries {
                // Names are relative to the index's folder (absolute ones stand as they are); one
                // that is no image file is refused when decoded, naming file and line.
                prop_assert!(e.angle.is_finite() && (1..=lines).contains(&e.line), "{e:?}");
            }
            prop_assert!(entries.len() + problems.len() <= lines);
            Ok(())
        })
        .unwrap();
    eprintln!("fuzz: {} index texts parsed (SullyChen and CSV), 0 panics", ran.get());
}

#[test]
fn config_files_never_panic_and_errors_name_the_file() {
    let dir = temp("config");
    let run = RunDir::new(&dir);
    let good = serde_json::to_string_pretty(&TrainConfig::default()).unwrap();
    let mut runner = runner(500);
    let ran = std::cell::Cell::new(0);
    let mutated = (prop::collection::vec((any::<prop::sample::Index>(), any::<u8>()), 0..6), 0..good.len());
    runner
        .run(&(mutated, "\\PC{0,40}", any::<bool>()), |((edits, cut), junk, garbage)| {
            ran.set(ran.get() + 1);
            let mut bytes = good.clone().into_bytes();
            for (at, b) in edits {
                let i = at.index(bytes.len());
                bytes[i] = b;
            }
            bytes.truncate(cut.max(1));
            let text = if garbage { junk.into_bytes() } else { bytes };
            std::fs::write(run.file(autojoin::run::CONFIG), &text).unwrap();
            match run.read_config::<TrainConfig>() {
                Ok(c) => {
                    let _ = c.validate(); // a value: validation decides, without panicking
                }
                Err(e) => prop_assert!(e.to_string().contains("config.json"), "{e}"),
            }
            if let Err(e) = run.settings() {
                prop_assert!(e.to_string().contains("config.json"), "{e}");
            }
            Ok(())
        })
        .unwrap();
    std::fs::remove_dir_all(&dir).unwrap();
    eprintln!("fuzz: {} config.json files read, 0 panics", ran.get());
}

#[test]
fn safetensors_loaders_never_panic_and_errors_name_the_file() {
    let dir = temp("safetensors");
    let path = dir.join("model.safetensors");
    let params = nn::pilotnet(1, Objective::Regression).unwrap().graph.params;
    let values = params.initial_values(1);
    nn::save_safetensors(&path, &params, &values).unwrap();
    let good = std::fs::read(&path).unwrap();
    let mut runner = runner(300);
    let ran = std::cell::Cell::new(0);
    // Edits land mostly in the header (its first few hundred bytes), where the parser looks.
    let edit = (0usize..600, any::<u8>());
    runner
        .run(
            &(prop::collection::vec(edit, 0..8), any::<bool>(), prop::collection::vec(any::<u8>(), 0..64)),
            |(edits, truncate, junk)| {
                ran.set(ran.get() + 1);
                let mut bytes = if junk.len() > 48 { junk } else { good.clone() };
                for (at, b) in edits {
                    if !bytes.is_empty() {
                        let i = at % bytes.len();
                        bytes[i] = b;
                    }
                }
                if truncate {
                    bytes.truncate(bytes.len() / 2);
                }
                std::fs::write(&path, &bytes).unwrap();
                if let Err(e) = nn::load_tensors(&path) {
                    prop_assert!(e.to_string().contains("model.safetensors"), "{e}");
                }
                match nn::load_safetensors(&path, &params) {
                    Ok(v) => prop_assert_eq!(v.len(), values.len()),
                    Err(e) => prop_assert!(e.to_string().contains("model.safetensors"), "{e}"),
                }
                Ok(())
            },
        )
        .unwrap();
    std::fs::remove_dir_all(&dir).unwrap();
    eprintln!("fuzz: {} safetensors files loaded, 0 panics", ran.get());
}
