//! The chaos test: `train` and `compare` killed at random — SIGKILL or SIGINT after a random
//! delay, inside a file write (between a temporary file and its rename, the crash hook), or at
//! a step of the first epoch (before any checkpoint) — and started again as a requeue loop
//! would (`train --resume` always, `compare` as it is) until
//! they finish; `eval` killed the same way. Then each run must be the straight run's: the same
//! model bit for bit, a log with one row per epoch, no temporary file, no lock; an evaluation's
//! reports are whole or absent. Seeded: `AUTOJOIN_CHAOS_SEED` (default 7) and
//! `AUTOJOIN_CHAOS_ROUNDS` (default 1 round of each) explore more.

use std::path::{Path, PathBuf};
use std::process::{Child, Command};
use std::time::{Duration, Instant};

use rand::{Rng, SeedableRng};

fn env_number(name: &str, default: u64) -> u64 {
    std::env::var(name).ok().and_then(|v| v.parse().ok()).unwrap_or(default)
}

fn dir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("autojoin-chaos-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    d
}

fn spawn(args: &[String], env: Option<(&str, String)>) -> Child {
    let mut command = Command::new(env!("CARGO_BIN_EXE_autojoin"));
    command.args(args).stdout(std::process::Stdio::null()).stderr(std::process::Stdio::null());
    if let Some((k, v)) = env {
        command.env(k, v);
    }
    command.spawn().unwrap()
}

/// One way of stopping a process: a signal after a delay, or the crash hook inside the K-th
/// write of a file.
#[derive(Debug)]
enum Kill {
    Signal(i32, Duration),
    InsideWrite(&'static str, u32),
    /// At this step of epoch 0 (`AUTOJOIN_KILL_AT`).
    InFirstEpoch(u32),
}

impl Kill {
    fn draw(rng: &mut rand::rngs::StdRng, files: &[&'static str], longest: Duration) -> Kill {
        match rng.random_range(0..4) {
            0 => Kill::InsideWrite(files[rng.random_range(0..files.len())], rng.random_range(1..4)),
            3 => Kill::InFirstEpoch(rng.random_range(0..3)),
            k => {
                let signal = if k == 1 { 9 } else { 2 };
                Kill::Signal(signal, Duration::from_millis(rng.random_range(300..longest.as_millis() as u64)))
            }
        }
    }
}

/// Run `args` (from `args_for(attempt)`) until it finishes, killing each attempt as `rng`
/// draws: the kills that landed, and the attempts.
fn until_done(
    rng: &mut rand::rngs::StdRng,
    files: &[&'static str],
    longest: Duration,
    args_for: &dyn Fn() -> Vec<String>,
    check_between: &dyn Fn(),
) -> (u32, u32) {
    let (mut kills, mut attempts) = (0, 0);
    loop {
        attempts += 1;
        assert!(attempts < 40, "no attempt finished");
        // After a few kills, let it finish.
        let kill = (attempts <= 4).then(|| Kill::draw(rng, files, longest));
        let hook = match &kill {
            Some(Kill::InsideWrite(name, k)) => Some(("AUTOJOIN_CRASH_BEFORE_RENAME", format!("{name}:{k}"))),
            Some(Kill::InFirstEpoch(step)) => Some(("AUTOJOIN_KILL_AT", format!("0:{step}"))),
            _ => None,
        };
        let mut child = spawn(&args_for(), hook);
        if let Some(Kill::Signal(signal, delay)) = kill {
            let start = Instant::now();
            while start.elapsed() < delay && child.try_wait().unwrap().is_none() {
                std::thread::sleep(Duration::from_millis(20));
            }
            if child.try_wait().unwrap().is_none() {
                let _ = Command::new("kill").args([format!("-{signal}"), child.id().to_string()]).status();
            }
        }
        let status = child.wait().unwrap();
        if status.success() {
            return (kills, attempts);
        }
        kills += 1;
        check_between();
    }
}

fn files_in(d: &Path) -> Vec<String> {
    let mut names: Vec<String> = std::fs::read_dir(d)
        .map(|r| r.map(|e| e.unwrap().file_name().to_string_lossy().into_owned()).collect())
        .unwrap_or_default();
    names.sort();
    names
}

/// No temporary file and no lock in `d`.
fn clean(d: &Path) -> Result<(), String> {
    let left: Vec<String> = files_in(d).into_iter().filter(|n| n.starts_with('.') || n == "lock").collect();
    if left.is_empty() { Ok(()) } else { Err(format!("{} holds {left:?}", d.display())) }
}

fn straight(args: &[String]) {
    let status = Command::new(env!("CARGO_BIN_EXE_autojoin")).args(args).output().unwrap();
    assert!(status.status.success(), "{}", String::from_utf8_lossy(&status.stderr));
}

/// A run's model, and its log's losses and curriculum without the timings.
fn run_result(d: &Path) -> (Vec<u8>, Vec<String>) {
    let model = std::fs::read(d.join("model.safetensors")).unwrap();
    let log = std::fs::read_to_string(d.join("log.csv")).unwrap();
    let rows = log.lines().map(|l| {
        let f: Vec<&str> = l.split(',').collect();
        [&f[..f.len() - 3], &f[f.len() - 1..]].concat().join(",")
    });
    (model, rows.collect())
}

#[test]
fn runs_killed_at_random_finish_as_the_straight_run() {
    let rounds = env_number("AUTOJOIN_CHAOS_ROUNDS", 1);
    let mut rng = rand::rngs::StdRng::seed_from_u64(env_number("AUTOJOIN_CHAOS_SEED", 7));
    let train = |out: &Path| -> Vec<String> {
        let mut args: Vec<String> =
            ["train", "--data", "synthetic:24", "--batch-size", "4", "--epochs", "3", "--no-eval", "--out"]
                .map(String::from)
                .to_vec();
        args.push(out.display().to_string());
        // As a requeue loop would: `--resume` whatever the folder holds.
        args.push("--resume".into());
        args
    };
    let reference = dir("train-straight");
    straight(&train(&reference));
    let expected = run_result(&reference);
    assert_eq!(expected.1.len(), 4, "a header and 3 epochs");
    let compare = |out: &Path| -> Vec<String> {
        let args =
            "compare --methods standard,fsri --data synthetic:24 --batch-size 4 --epochs 2 --suites clean --limit 4";
        let mut args: Vec<String> = args.split(' ').map(String::from).collect();
        args.extend(["--out".into(), out.display().to_string()]);
        args
    };
    let compare_reference = dir("compare-straight");
    straight(&compare(&compare_reference));
    let table = |d: &Path| {
        let mut v: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(d.join("comparison.json")).unwrap()).unwrap();
        for row in v["rows"].as_array_mut().unwrap() {
            let row = row.as_object_mut().unwrap();
            row.retain(|k, _| !k.contains("second") && k != "run");
        }
        v["rows"].clone()
    };
    let (mut total_kills, mut attempts, mut differ) = (0, 0, 0);
    for round in 0..rounds {
        let d = dir(&format!("train-{round}"));
        let writes = ["checkpoint.safetensors", "model.safetensors", "log.csv", "config.json", "curves.png"];
        let (kills, tries) = until_done(&mut rng, &writes, Duration::from_secs(12), &|| train(&d), &|| {});
        (total_kills, attempts) = (total_kills + kills, attempts + tries);
        if run_result(&d) != expected {
            differ += 1;
        }
        assert_eq!(run_result(&d).1, expected.1, "round {round}: the log");
        clean(&d).unwrap();
        // Evaluations of the finished run, killed at random: reports whole or absent after every
        // kill (a killed one's lock and temporary file stay until the next start clears them),
        // and no temporary file or lock once one finishes.
        let eval = || -> Vec<String> {
            ["eval", "--run", d.to_str().unwrap(), "--suite", "clean,combined", "--limit", "4"]
                .map(String::from)
                .to_vec()
        };
        let whole = || {
            let present: Vec<bool> =
                ["report.md", "report.json", "report.png"].iter().map(|f| d.join(f).exists()).collect();
            assert!(present.iter().all(|&p| p) || present.iter().all(|&p| !p), "a partial report set: {present:?}");
            if present[0] {
                let json = std::fs::read_to_string(d.join("report.json")).unwrap();
                serde_json::from_str::<serde_json::Value>(&json).expect("report.json is whole");
                image::open(d.join("report.png")).expect("report.png is whole");
            }
        };
        let (kills, tries) = until_done(&mut rng, &["report.md", "report.json"], Duration::from_secs(6), &eval, &whole);
        (total_kills, attempts) = (total_kills + kills, attempts + tries);
        whole();
        clean(&d).unwrap();
        std::fs::remove_dir_all(&d).unwrap();

        let c = dir(&format!("compare-{round}"));
        let writes = ["checkpoint.safetensors", "compare-evaluation.json", "comparison.json", "log.csv"];
        let (kills, tries) = until_done(&mut rng, &writes, Duration::from_secs(30), &|| compare(&c), &|| {});
        (total_kills, attempts) = (total_kills + kills, attempts + tries);
        if table(&c) != table(&compare_reference) {
            differ += 1;
        }
        for method in ["standard", "fsri"] {
            assert_eq!(
                run_result(&c.join(method)),
                run_result(&compare_reference.join(method)),
                "round {round}: compare's {method} run"
            );
            clean(&c.join(method)).unwrap();
        }
        clean(&c).unwrap();
        std::fs::remove_dir_all(&c).unwrap();
    }
    eprintln!("chaos: {rounds} round(s), {attempts} starts, {total_kills} kills, {differ} runs not identical");
    assert_eq!(differ, 0);
    for d in [reference, compare_reference] {
        std::fs::remove_dir_all(d).unwrap();
    }
}
