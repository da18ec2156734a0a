//! Property tests of every parser a user's file reaches: the SullyChen, CSV, authors' and Udacity indexes,
//! `config.json`, and safetensors models and checkpoints. Each must give a value or an error
//! that names the file, never a panic. `AUTOJOIN_FUZZ_CASES=N` runs N cases per parser (the
//! default keeps `cargo test` quick); each test prints how many it ran.

use std::path::{Path, PathBuf};

use autojoin::models::{self, Objective};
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
/// separators, headers, Udacity rows, stray unicode.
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
        (r"[a-z/\.\x22 ]{0,12}", angle.clone()).prop_map(|(p, a)| format!("{p},{a}")),
        (r"[A-Z]:\\[a-z]{0,6}\\IMG\\center_[0-9]{1,3}\.jpg", angle.clone(), r"(,[0-9.]{0,4}){3}")
            .prop_map(|(c, a, rest)| format!("{c}, left.jpg, right.jpg,{a}{rest}")),
        prop_oneof![
            Just("path,angle".to_string()),
            Just("angle,split,path".to_string()),
            Just("path,path,angle".to_string()),
            Just("center,left,right,steering,throttle,brake,speed".to_string()),
        ],
        "\\PC{0,30}",
        Just(String::new()),
    ];
    prop::collection::vec(line, 0..12).prop_map(|lines| lines.join("\n"))
}

/// Every index format's parser, on any text: each line that is not blank (and not the
/// format's own header, first) is a frame or a problem naming `file:line` — none is dropped,
/// none guessed to be something else — and no entry has a label that is not finite.
#[test]
fn index_parsers_never_panic_and_name_file_and_line() {
    use autojoin::data::{LoadOptions, Role, authors, csv_index, sullychen, udacity};
    let (index, dir) = (Path::new("/data/set/index.txt"), Path::new("/data/set"));
    let mut runner = runner(1000);
    let ran = std::cell::Cell::new(0);
    runner
        .run(&(index_text(), 0..4usize), |(text, format)| {
            ran.set(ran.get() + 1);
            let listing = match format {
                0 => sullychen::parse(&text, index, dir),
                1 => csv_index::parse(&text, index, dir),
                2 => authors::parse(&text, index, dir, Role::Train),
                _ => udacity::parse(&text, index, dir, &LoadOptions::default(), &|_| true),
            };
            let lines: Vec<&str> = text.lines().collect();
            let first = lines.first().map_or("", |l| l.trim());
            let header = match format {
                1 => first
                    .split(',')
                    .all(|n| csv_index::COLUMNS.contains(&n.trim().trim_matches('"').to_ascii_lowercase().as_str())),
                3 => first.split(',').map(str::trim).eq(udacity::COLUMNS),
                _ => false,
            };
            for p in &listing.problems {
                prop_assert!(p.to_string().starts_with("/data/set/index.txt:"), "{p}");
                prop_assert!((1..=lines.len()).contains(&p.line));
            }
            for e in &listing.entries {
                prop_assert!(e.label.is_finite() && (1..=lines.len()).contains(&e.line), "{e:?}");
            }
            let mut used: Vec<usize> =
                listing.entries.iter().map(|e| e.line).chain(listing.problems.iter().map(|p| p.line)).collect();
            used.sort();
            used.dedup();
            let data_lines =
                lines.iter().enumerate().filter(|(i, l)| !(l.trim().is_empty() || *i == 0 && header)).count();
            // A bad header is reported on line 1 and ends the listing.
            let bad_header = format == 1 && header && listing.problems.iter().any(|p| p.line == 1);
            prop_assert!(
                bad_header || used.len() == data_lines,
                "format {format}: {used:?} of {data_lines} lines in {text:?}"
            );
            Ok(())
        })
        .unwrap();
    eprintln!("fuzz: {} index texts parsed (SullyChen, CSV, authors', Udacity), 0 panics", ran.get());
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
    let params = models::pilotnet(1, Objective::Regression).unwrap().graph.params;
    let values = params.initial_values(1);
    models::save_safetensors(&path, &params, &values, None).unwrap();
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
                if let Err(e) = models::load_tensors(&path) {
                    prop_assert!(e.to_string().contains("model.safetensors"), "{e}");
                }
                match models::load_safetensors(&path, &params) {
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
