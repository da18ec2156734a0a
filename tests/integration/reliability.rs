//! Never losing a run or an input: bad settings, occupied folders, locks, crashes, device
//! faults and NaN losses, tried as a user would meet them, through the command line.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn autojoin(args: &[&str], env: &[(&str, &str)]) -> Output {
    let mut command = Command::new(env!("CARGO_BIN_EXE_autojoin"));
    command.args(args);
    for (k, v) in env {
        command.env(k, v);
    }
    command.output().expect("run autojoin")
}

fn dir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("autojoin-reliability-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    d
}

fn text(out: &Output) -> String {
    format!("{}{}", String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr))
}

/// A tiny training run into `out` (one epoch unless `extra` says otherwise).
fn train(out: &Path, extra: &[&str], env: &[(&str, &str)]) -> Output {
    let mut args = vec!["train", "--data", "synthetic:60", "--batch-size", "8", "--no-eval", "--out"];
    args.push(out.to_str().unwrap());
    args.extend(extra);
    autojoin(&args, env)
}

fn names_in(d: &Path) -> Vec<String> {
    let mut names: Vec<String> =
        std::fs::read_dir(d).unwrap().map(|e| e.unwrap().file_name().to_string_lossy().into_owned()).collect();
    names.sort();
    names
}

fn tensors(path: &Path) -> Vec<(String, Vec<u8>)> {
    let bytes = std::fs::read(path).unwrap();
    let file = safetensors::SafeTensors::deserialize(&bytes).unwrap();
    let mut out: Vec<(String, Vec<u8>)> = file.tensors().into_iter().map(|(n, t)| (n, t.data().to_vec())).collect();
    out.sort();
    out
}

#[test]
fn every_bad_setting_is_refused_before_any_work_and_names_its_flag() {
    let out = dir("settings");
    let o = out.to_str().unwrap();
    let cases: &[(&[&str], &str)] = &[
        (&["train", "--lr", "-1", "--out", o], "--lr -1"),
        (&["train", "--lr", "inf", "--out", o], "--lr inf"),
        (&["train", "--lambda2=-10", "--out", o], "--lambda2 -10"),
        (&["train", "--lambda1", "nan", "--out", o], "--lambda1 NaN"),
        (&["train", "--lambda2", "0", "--out", o], "--lambda2 0: nothing would train the steering head"),
        (&["train", "--method", "standard", "--lambda2", "5", "--out", o], "--lambda2 applies to --method autojoin"),
        (&["train", "--intensity-min", "0.9", "--intensity-max", "0.1", "--out", o], "exceeds --intensity-max"),
        (&["train", "--intensity-max", "2", "--out", o], "--intensity-max 2"),
        (&["train", "--epochs", "0", "--out", o], "--epochs"),
        (&["train", "--flip", "1.5", "--out", o], "--flip 1.5"),
        (&["train", "--balance", "1", "--out", o], "--balance 1: give 2 to"),
        (&["train", "--balance", "4", "--balance-repeat", "0.5", "--out", o], "--balance-repeat 0.5"),
        (&["train", "--crop", "60", "--out", o], "TOP,BOTTOM"),
        (&["train", "--crop", "40,40", "--out", o], "--crop 40,40 leaves no pixels of a 200 x 66 frame"),
        (&["data", "stats", "--balance", "0"], "--balance 0"),
        (&["train", "--ops", "sepia", "--out", o], "sepia"),
        (&["train", "--ops", "shadow,lighting", "--out", o], "--ops: shadow is named twice"),
        (&["train", "--eval-limit", "0", "--out", o], "--eval-limit"),
        (&["train", "--data", "synthetic:100000000", "--out", o], "GB"),
        (&["train", "--data", "/nonexistent/index.csv", "--out", o], "/nonexistent/index.csv"),
        (&["train", "--out", "/proc/version/run"], "/proc/version"),
        (&["train", "--method", "advbn", "--advbn-epochs", "0", "--out", o], "--advbn-epochs"),
        (&["train", "--method", "shen", "--epochs", "3", "--out", o], "--rounds, --round-epochs"),
        (&["train", "--method", "advbn", "--init-from", "/nonexistent-run", "--out", o], "/nonexistent-run"),
        (&["train", "--method", "fsri", "--init-from", "/nonexistent-run", "--out", o], "--method advbn"),
        (&["train", "--method", "advbn", "--init-from", o, "--out", o, "--force"], "own folder"),
        (&["perturb", "--image", "x.png", "--op", "blur", "--intensity", "-0.1", "--out", "y.png"], "-0.1"),
        (&["data", "synth", "--count", "100000000000", "--out", o], "10000000"),
        (&["eval", "--run", o, "--json", "/nonexistent/r.json"], "/nonexistent"),
        (&["eval", "--run", o, "--suite", "pgd", "--epsilons", "2"], "--epsilons: 2"),
        (&["eval", "--run", o, "--suite", "fgsn"], "unknown suite"),
        (
            &["eval", "--run", o, "--suite", "fgsm", "--attack-from", "/nonexistent-run"],
            "/nonexistent-run/model.safetensors",
        ),
        (
            &[
                "attack",
                "--run",
                o,
                "--image",
                "x.png",
                "--label",
                "1",
                "--method",
                "fgsm",
                "--epsilon",
                "0.1",
                "--out",
                "a.gif",
            ],
            ".png or .jpg",
        ),
    ];
    for (args, expected) in cases {
        let r = autojoin(args, &[]);
        let said = text(&r);
        assert!(!r.status.success(), "{args:?} was accepted: {said}");
        assert!(said.contains(expected), "{args:?}: expected {expected:?} in: {said}");
        assert!(!said.contains("panicked"), "{args:?} panicked: {said}");
        assert!(!out.exists(), "{args:?} left {} behind", out.display());
    }
}

/// The variables that steer the device are checked as flags are: wgpu only warns of a value it
/// does not take and goes on without it.
#[test]
fn a_variable_with_a_value_it_does_not_take_is_refused_naming_it() {
    let out = dir("variables");
    let o = out.to_str().unwrap();
    let cases = [
        ("WGPU_BACKEND", "vulkan,metl", "WGPU_BACKEND=\"vulkan,metl\": metl is not a backend"),
        ("AUTOJOIN_VALIDATE", "yes", "AUTOJOIN_VALIDATE=\"yes\": it takes 1"),
        ("WGPU_POWER_PREF", "fast", "WGPU_POWER_PREF=\"fast\": it takes low, high or none"),
        ("AUTOJOIN_GPU_MEMORY_MIB", "lots", "AUTOJOIN_GPU_MEMORY_MIB=\"lots\": give the memory"),
        ("AUTOJOIN_LIMITS", "low", "AUTOJOIN_LIMITS=\"low\""),
    ];
    for (variable, value, expected) in cases {
        let r = autojoin(&["train", "--device", "gpu", "--epochs", "1", "--out", o], &[(variable, value)]);
        let said = text(&r);
        assert!(!r.status.success() && said.contains(expected), "{variable}={value}: {said}");
        assert!(!said.contains("panicked") && !said.contains("WARN"), "{variable}={value}: {said}");
        assert!(!out.exists(), "{variable}={value} left {} behind", out.display());
    }
}

#[test]
fn a_finished_run_is_never_replaced_without_force_and_resume_keeps_its_settings() {
    let out = dir("occupied");
    assert!(train(&out, &["--epochs", "1"], &[]).status.success());
    let model = std::fs::read(out.join("model.safetensors")).unwrap();
    let again = train(&out, &["--epochs", "1"], &[]);
    assert!(!again.status.success() && text(&again).contains("--force"), "{}", text(&again));
    assert_eq!(std::fs::read(out.join("model.safetensors")).unwrap(), model, "the run is untouched");
    let changed = train(&out, &["--resume", "--epochs", "2", "--lr", "0.01", "--method", "fsri"], &[]);
    let said = text(&changed);
    assert!(!changed.status.success() && said.contains("--lr 0.01 (the run has 0.001)"), "{said}");
    assert!(said.contains("--method fsri (the run has autojoin)"), "{said}");
    let forced = train(&out, &["--epochs", "1", "--force", "--seed", "4"], &[]);
    assert!(forced.status.success() && text(&forced).contains("replacing"), "{}", text(&forced));
    assert_ne!(std::fs::read(out.join("model.safetensors")).unwrap(), model, "--force replaced the run");
    std::fs::remove_dir_all(&out).unwrap();
}

#[test]
fn one_process_at_a_time_writes_a_run_folder_and_stale_locks_are_recovered() {
    let out = dir("lock");
    std::fs::create_dir_all(&out).unwrap();
    // A live owner: this test process.
    std::fs::write(out.join("lock"), format!("{}\n", std::process::id())).unwrap();
    let busy = train(&out, &["--epochs", "1"], &[]);
    assert!(!busy.status.success() && text(&busy).contains("in use by process"), "{}", text(&busy));
    assert_eq!(names_in(&out), ["lock"], "the other process's folder is left as it was");
    // A dead owner (no such pid): the lock is taken over, and released at the end.
    std::fs::write(out.join("lock"), "4194999\n").unwrap();
    let r = train(&out, &["--epochs", "1"], &[]);
    assert!(r.status.success(), "{}", text(&r));
    assert!(!out.join("lock").exists(), "the lock is released");
    // A killed owner that is not reaped yet (a zombie) is gone too.
    let mut zombie = Command::new("true").spawn().unwrap();
    std::thread::sleep(std::time::Duration::from_millis(300));
    std::fs::write(out.join("lock"), format!("{}\n", zombie.id())).unwrap();
    let r = train(&out, &["--epochs", "2", "--resume"], &[]);
    assert!(r.status.success(), "{}", text(&r));
    zombie.wait().unwrap();
    std::fs::remove_dir_all(&out).unwrap();
}

#[test]
fn a_nan_loss_stops_at_once_says_where_and_keeps_only_what_is_really_there() {
    let out = dir("nan");
    let r = train(&out, &["--epochs", "2", "--lr", "1e30"], &[]);
    let said = text(&r);
    assert!(!r.status.success());
    assert!(said.contains("epoch 0") && said.contains("between steps") && said.contains("--lr"), "{said}");
    assert!(said.contains("nothing was kept"), "{said}");
    assert!(!out.exists(), "a run that saved nothing leaves no folder");
}

#[test]
fn a_lost_device_ends_with_a_message_and_the_last_checkpoint_which_resumes() {
    let out = dir("device-lost");
    let r = train(&out, &["--epochs", "2"], &[("AUTOJOIN_FAIL_AT", "1:2")]);
    let said = text(&r);
    assert!(!r.status.success() && said.contains("device lost") && said.contains("epoch 1"), "{said}");
    assert!(said.contains("checkpoint after epoch 0"), "{said}");
    assert!(!said.contains("panicked"), "{said}");
    assert_eq!(
        names_in(&out),
        ["checkpoint.safetensors", "config.json", "curves.png", "log.csv", "model.safetensors", "tb"]
    );
    assert!(train(&out, &["--epochs", "2", "--resume"], &[]).status.success());
    std::fs::remove_dir_all(&out).unwrap();
}

/// A kill -9 between the temporary write of the second checkpoint and its rename: the folder
/// holds the first epoch's checkpoint and a log that does not run ahead of it; resuming finishes
/// bit for bit as a straight run and leaves no temporary file or lock.
#[test]
fn a_crash_during_the_checkpoint_write_resumes_exactly_without_leftovers() {
    let (straight, crashed) = (dir("straight"), dir("crashed"));
    assert!(train(&straight, &["--epochs", "2"], &[]).status.success());
    let r = train(&crashed, &["--epochs", "2"], &[("AUTOJOIN_CRASH_BEFORE_RENAME", "checkpoint.safetensors:2")]);
    assert!(!r.status.success(), "the hook kills the process");
    let leftovers: Vec<String> = names_in(&crashed).into_iter().filter(|n| n.starts_with('.')).collect();
    assert_eq!(leftovers.len(), 1, "the crash left its temporary file: {leftovers:?}");
    let log = std::fs::read_to_string(crashed.join("log.csv")).unwrap();
    assert_eq!(log.lines().count(), 2, "the log holds epoch 0 only, as the checkpoint does: {log}");
    let resumed = train(&crashed, &["--epochs", "2", "--resume"], &[]);
    assert!(resumed.status.success(), "{}", text(&resumed));
    assert_eq!(
        names_in(&crashed),
        ["checkpoint.safetensors", "config.json", "curves.png", "log.csv", "model.safetensors", "tb"]
    );
    assert_eq!(
        std::fs::read(straight.join("model.safetensors")).unwrap(),
        std::fs::read(crashed.join("model.safetensors")).unwrap()
    );
    assert!(tensors(&straight.join("checkpoint.safetensors")) == tensors(&crashed.join("checkpoint.safetensors")));
    for d in [straight, crashed] {
        std::fs::remove_dir_all(d).unwrap();
    }
}

#[test]
fn outputs_never_overwrite_inputs_and_are_written_as_their_extension_says() {
    let d = dir("outputs");
    std::fs::create_dir_all(&d).unwrap();
    let synth = d.join("set");
    assert!(autojoin(&["data", "synth", "--out", synth.to_str().unwrap(), "--count", "3"], &[]).status.success());
    let frame = synth.join("0.jpg");
    let original = std::fs::read(&frame).unwrap();
    let f = frame.to_str().unwrap();
    let same = format!("{}/../set/0.jpg", synth.display());
    for target in [f, same.as_str()] {
        let r = autojoin(&["perturb", "--image", f, "--op", "blur", "--out", target], &[]);
        assert!(!r.status.success() && text(&r).contains("is an input"), "{}", text(&r));
    }
    assert_eq!(std::fs::read(&frame).unwrap(), original, "the input is untouched");
    let r = autojoin(&["perturb", "--image", f, "--op", "blur", "--out", d.join("x.gif").to_str().unwrap()], &[]);
    assert!(!r.status.success() && text(&r).contains(".png or .jpg"), "{}", text(&r));
    for (name, format) in [("b.jpg", image::ImageFormat::Jpeg), ("b.png", image::ImageFormat::Png)] {
        let path = d.join(name);
        assert!(
            autojoin(&["perturb", "--image", f, "--op", "blur", "--out", path.to_str().unwrap()], &[]).status.success()
        );
        assert_eq!(image::ImageReader::open(&path).unwrap().with_guessed_format().unwrap().format(), Some(format));
    }
    // A data set is an input too: writing another over it is refused.
    let r = autojoin(&["data", "synth", "--out", synth.to_str().unwrap(), "--count", "2"], &[]);
    assert!(!r.status.success() && text(&r).contains("holds a data set"), "{}", text(&r));
    std::fs::remove_dir_all(&d).unwrap();
}

#[test]
fn a_synthetic_set_is_written_whole_or_not_at_all() {
    let d = dir("synth-whole");
    std::fs::create_dir_all(&d).unwrap();
    let out = d.join("set");
    let args = ["data", "synth", "--out", out.to_str().unwrap(), "--count", "12"];
    // A write that fails half-way (a full disk) leaves neither frames nor its staging folder.
    let r = autojoin(&args, &[("AUTOJOIN_FAIL_WRITE", "5.jpg:1")]);
    assert!(
        !r.status.success() && text(&r).contains("5.jpg") && text(&r).contains(&format!("writing {}", out.display())),
        "{}",
        text(&r)
    );
    assert!(names_in(&d).is_empty(), "{:?}", names_in(&d));
    // One killed half-way leaves no frame where it was asked to write; its staging folder is
    // hidden beside, and the next one removes it and writes the whole set.
    let r = autojoin(&args, &[("AUTOJOIN_CRASH_BEFORE_RENAME", "7.jpg:1")]);
    assert!(!r.status.success());
    let left = names_in(&d);
    assert!(left.len() == 1 && left[0].starts_with(".set.") && left[0].ends_with(".partial"), "{left:?}");
    let r = autojoin(&args, &[]);
    assert!(r.status.success(), "{}", text(&r));
    assert_eq!(names_in(&d), ["set"]);
    assert_eq!(names_in(&out).len(), 13, "12 frames and data.txt");
    // A folder that holds anything is refused, named, and left as it was; an empty one is taken.
    let mine = d.join("mine");
    std::fs::create_dir_all(&mine).unwrap();
    std::fs::write(mine.join("0.jpg"), "my own frame").unwrap();
    let r = autojoin(&["data", "synth", "--out", mine.to_str().unwrap(), "--count", "3"], &[]);
    assert!(!r.status.success() && text(&r).contains("holds 0.jpg"), "{}", text(&r));
    assert_eq!(std::fs::read(mine.join("0.jpg")).unwrap(), b"my own frame");
    std::fs::remove_file(mine.join("0.jpg")).unwrap();
    let r = autojoin(&["data", "synth", "--out", mine.to_str().unwrap(), "--count", "3"], &[]);
    assert!(r.status.success(), "{}", text(&r));
    assert_eq!(names_in(&mine), ["0.jpg", "1.jpg", "2.jpg", "data.txt"]);
    std::fs::remove_dir_all(&d).unwrap();
}

#[test]
fn a_start_that_fails_leaves_the_folder_as_it_was() {
    let d = dir("failed-start");
    let r = train(&d, &["--data", "/nonexistent-folder"], &[]);
    assert!(!r.status.success());
    assert!(!d.exists(), "no folder is made for a run that cannot start");
    // A folder with other files keeps them, and gains nothing.
    std::fs::create_dir_all(&d).unwrap();
    std::fs::write(d.join("notes.txt"), "mine").unwrap();
    let r = train(&d, &["--epochs", "1", "--lr", "1e30"], &[]);
    assert!(!r.status.success());
    assert_eq!(names_in(&d), ["notes.txt"]);
    std::fs::remove_dir_all(&d).unwrap();
}

/// A batch the adapter's memory cannot hold (`AUTOJOIN_GPU_MEMORY_MIB` says how much there is,
/// as a user of a GPU whose memory wgpu does not report would) is refused before anything is
/// allocated or written, naming the largest batch that fits; that batch trains.
#[test]
fn a_batch_beyond_the_adapters_memory_is_refused_with_the_largest_that_fits() {
    let out = dir("memory");
    let budget = [("AUTOJOIN_GPU_MEMORY_MIB", "40")];
    let o = out.to_str().unwrap();
    let args = |batch: &str| {
        ["--device", "gpu", "train", "--data", "synthetic:60", "--no-eval", "--epochs", "1", "--batch-size", batch]
            .into_iter()
            .chain(["--out", o])
            .map(String::from)
            .collect::<Vec<_>>()
    };
    let run = |batch: &str| autojoin(&args(batch).iter().map(String::as_str).collect::<Vec<_>>(), &budget);
    let r = run("40");
    let said = text(&r);
    assert!(!r.status.success() && said.contains("AUTOJOIN_GPU_MEMORY_MIB allows 40 MiB"), "{said}");
    assert!(!out.exists(), "nothing was written");
    let fits: String = said
        .split("the largest batch that fits is ")
        .nth(1)
        .unwrap()
        .chars()
        .take_while(char::is_ascii_digit)
        .collect();
    let fits: usize = fits.parse().unwrap();
    assert!((4..40).contains(&fits), "{said}");
    let r = run(&fits.to_string());
    assert!(r.status.success(), "{}", text(&r));
    std::fs::remove_dir_all(&out).unwrap();
}
