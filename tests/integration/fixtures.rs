//! Runs several test areas start from, each trained once per test binary.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::sync::OnceLock;

pub fn autojoin(args: &[&str], env: &[(&str, &str)]) -> Output {
    let mut command = Command::new(env!("CARGO_BIN_EXE_autojoin"));
    command.args(args);
    for (k, v) in env {
        command.env(k, v);
    }
    command.output().expect("run autojoin")
}

pub fn text(out: &Output) -> String {
    format!("{}{}", String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr))
}

/// `autojoin data synth --format FORMAT --count COUNT --out OUT`, which must succeed.
pub fn synth(format: &str, count: usize, out: &Path) {
    let count = count.to_string();
    let made = autojoin(&["data", "synth", "--format", format, "--count", &count, "--out", out.to_str().unwrap()], &[]);
    assert!(made.status.success(), "{}", text(&made));
}

fn trained(name: &str, args: &[&str]) -> PathBuf {
    let d = std::env::temp_dir().join(format!("autojoin-fixture-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    let mut all = args.to_vec();
    all.extend(["--no-eval", "--out", d.to_str().unwrap()]);
    let out = autojoin(&all, &[]);
    assert!(out.status.success(), "{}", text(&out));
    d
}

/// The arguments of [`autojoin_pilotnet`]'s training, but for `--out` (and `--epochs`, which
/// a resume may raise).
pub const PILOTNET: [&str; 8] = ["train", "--data", "synthetic:40", "--batch-size", "4", "--seed", "3", "--no-eval"];

/// A PilotNet AutoJoin run of one epoch (its model holds a decoder beside the network).
pub fn autojoin_pilotnet() -> &'static Path {
    static RUN: OnceLock<PathBuf> = OnceLock::new();
    RUN.get_or_init(|| trained("pilotnet", &[&PILOTNET[..7], &["--epochs", "1"]].concat()))
}

/// A ResNet-50 Standard run of one epoch on a few frames.
pub fn resnet50() -> &'static Path {
    static RUN: OnceLock<PathBuf> = OnceLock::new();
    RUN.get_or_init(|| {
        let args =
            ["train", "--model", "resnet50", "--method", "standard", "--data", "synthetic:12", "--batch-size", "2"];
        trained("resnet50", &[&args[..], &["--epochs", "1"]].concat())
    })
}
