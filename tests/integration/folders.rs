//! Which folders a command writes a run or a comparison into, and what it leaves of what was
//! there: a user's own files always survive; a run killed before its first checkpoint, or before
//! it wrote anything, gets out under a requeue loop that always passes `--resume`.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn dir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("autojoin-folders-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    d
}

fn text(out: &Output) -> String {
    format!("{}{}", String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr))
}

/// `autojoin --device cpu ARGS` (the native backend: fast, and deterministic whatever the cores).
fn autojoin(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_autojoin")).arg("--device").arg("cpu").args(args).output().unwrap()
}

/// A tiny training run into `out`.
fn train(out: &Path, extra: &[&str]) -> Output {
    let mut args = vec!["train", "--data", "synthetic:60", "--batch-size", "8", "--epochs", "2", "--no-eval", "--out"];
    args.push(out.to_str().unwrap());
    args.extend(extra);
    autojoin(&args)
}

fn model(run: &Path) -> Vec<u8> {
    std::fs::read(run.join("model.safetensors")).unwrap()
}

/// The folder a start killed in its first epoch leaves (its settings, its board, a dead
/// process's lock, a temporary file), and the one a start killed before it wrote anything
/// leaves (the lock alone): `--resume` finishes both, each saying what it did, and each ends
/// with the straight run's model, byte for byte, and without the lock.
#[test]
fn a_run_killed_before_its_first_checkpoint_resumes() {
    let straight = dir("straight");
    assert!(train(&straight, &[]).status.success());
    // Killed in epoch 0: what `train` has written by then, from a real start, less what an epoch writes.
    let killed = dir("killed-in-epoch-0");
    assert!(train(&killed, &[]).status.success());
    for file in ["model.safetensors", "checkpoint.safetensors", "log.csv", "curves.png"] {
        std::fs::remove_file(killed.join(file)).unwrap();
    }
    std::fs::write(killed.join("lock"), "4194999\n").unwrap();
    std::fs::write(killed.join(".checkpoint.safetensors.4194999.tmp"), b"half").unwrap();
    let plain = train(&killed, &[]);
    assert!(
        !plain.status.success() && text(&plain).contains("--resume continues it (from its beginning"),
        "{}",
        text(&plain)
    );
    let resumed = train(&killed, &["--resume"]);
    let said = text(&resumed);
    assert!(resumed.status.success() && said.contains("stopped before its first checkpoint"), "{said}");
    assert_eq!(model(&killed), model(&straight), "the restarted run is the straight one");
    assert!(!killed.join("lock").exists());
    let boards: Vec<_> = std::fs::read_dir(killed.join("tb")).unwrap().collect();
    assert_eq!(boards.len(), 1, "the killed start's event file went with it");
    // Killed before it wrote its settings: only the lock is there.
    let early = dir("killed-at-start");
    std::fs::create_dir_all(&early).unwrap();
    std::fs::write(early.join("lock"), "4194999\n").unwrap();
    let resumed = train(&early, &["--resume"]);
    assert!(resumed.status.success() && text(&resumed).contains("holds no run yet"), "{}", text(&resumed));
    assert_eq!(model(&early), model(&straight));
    for d in [straight, killed, early] {
        std::fs::remove_dir_all(d).unwrap();
    }
}

/// A folder that holds someone's files and no run (a `tb/` of their own, a lone `log.csv`) is
/// refused by `train` with and without `--force` and `--resume`, naming what it holds, and by
/// `compare`; nothing in it changes. A run folder's `--force` deletes the run's files only:
/// a note beside them, and a file of the user's in its `tb/`, stay.
#[test]
fn a_users_files_survive_every_command_pointed_at_their_folder() {
    let mine = dir("mine");
    std::fs::create_dir_all(mine.join("tb")).unwrap();
    std::fs::write(mine.join("tb/mine.txt"), "precious").unwrap();
    let lone = dir("lone-log");
    std::fs::create_dir_all(&lone).unwrap();
    std::fs::write(lone.join("log.csv"), "my,own,columns\n").unwrap();
    for (folder, held) in [(&mine, "tb"), (&lone, "log.csv")] {
        for extra in [&[][..], &["--force"], &["--resume"]] {
            let r = train(folder, extra);
            let said = text(&r);
            assert!(!r.status.success() && said.contains(&format!("holds {held} and no run")), "{extra:?}: {said}");
        }
        let o = folder.to_str().unwrap();
        let r = autojoin(&["compare", "--data", "synthetic:60", "--epochs", "1", "--methods", "standard", "--out", o]);
        assert!(
            !r.status.success() && text(&r).contains(&format!("holds {held}, which is not a comparison's")),
            "{}",
            text(&r)
        );
    }
    assert_eq!(std::fs::read_to_string(mine.join("tb/mine.txt")).unwrap(), "precious");
    assert_eq!(std::fs::read_dir(&mine).unwrap().count(), 1);
    assert_eq!(std::fs::read_to_string(lone.join("log.csv")).unwrap(), "my,own,columns\n");
    assert_eq!(std::fs::read_dir(&lone).unwrap().count(), 1);
    // A run with a user's note beside it and a file of theirs in its board.
    let run = dir("run-with-notes");
    assert!(train(&run, &[]).status.success());
    std::fs::write(run.join("notes.txt"), "mine").unwrap();
    std::fs::write(run.join("tb/mine.txt"), "mine").unwrap();
    let forced = train(&run, &["--force", "--seed", "3"]);
    assert!(forced.status.success(), "{}", text(&forced));
    assert_eq!(std::fs::read_to_string(run.join("notes.txt")).unwrap(), "mine");
    assert_eq!(std::fs::read_to_string(run.join("tb/mine.txt")).unwrap(), "mine");
    let events = std::fs::read_dir(run.join("tb"))
        .unwrap()
        .filter(|e| e.as_ref().unwrap().file_name().to_string_lossy().starts_with("events.out.tfevents."));
    assert_eq!(events.count(), 1, "the replaced run's event file went, the new one's is there");
    for d in [mine, lone, run] {
        std::fs::remove_dir_all(d).unwrap();
    }
}

/// `perturb --out` and `data preview --out` replace an existing file only with `--force`.
#[test]
fn perturb_and_preview_replace_an_output_only_with_force() {
    let d = dir("perturb");
    std::fs::create_dir_all(&d).unwrap();
    let image = d.join("in.png");
    let frame = d.join("frame.png");
    let r = autojoin(&["data", "preview", "--data", "synthetic:4", "--count", "1", "--out", image.to_str().unwrap()]);
    assert!(r.status.success(), "{}", text(&r));
    std::fs::write(&frame, b"mine").unwrap();
    let args = ["perturb", "--image", image.to_str().unwrap(), "--op", "blur", "--out", frame.to_str().unwrap()];
    let r = autojoin(&args);
    assert!(!r.status.success() && text(&r).contains("exists; choose another --out, or --force"), "{}", text(&r));
    assert_eq!(std::fs::read(&frame).unwrap(), b"mine");
    let r = autojoin(&[&args[..], &["--force"]].concat());
    assert!(r.status.success(), "{}", text(&r));
    assert_ne!(std::fs::read(&frame).unwrap(), b"mine");
    let preview = ["data", "preview", "--data", "synthetic:4", "--count", "1", "--out", image.to_str().unwrap()];
    let again = autojoin(&preview);
    assert!(!again.status.success() && text(&again).contains("--force to replace it"), "{}", text(&again));
    assert!(autojoin(&[&preview[..], &["--force"]].concat()).status.success());
    // Not even --force writes over one of the source's own images.
    let set = d.join("set");
    assert!(autojoin(&["data", "synth", "--count", "3", "--out", set.to_str().unwrap()]).status.success());
    let frame0 = set.join("0.jpg");
    let before = std::fs::read(&frame0).unwrap();
    let over = ["data", "preview", "--data", set.to_str().unwrap(), "--out", frame0.to_str().unwrap(), "--force"];
    let r = autojoin(&over);
    assert!(!r.status.success() && text(&r).contains("is an input of this command"), "{}", text(&r));
    assert_eq!(std::fs::read(&frame0).unwrap(), before);
    std::fs::remove_dir_all(d).unwrap();
}
