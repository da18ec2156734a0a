//! The command line as a user meets it.

use std::process::Command;

fn autojoin(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_autojoin"))
        .args(args)
        .output()
        .expect("run autojoin")
}

#[test]
fn info_with_the_cpu_backend_needs_no_gpu() {
    // An empty backend list hides every adapter, as on a machine without a GPU driver.
    let out = Command::new(env!("CARGO_BIN_EXE_autojoin"))
        .args(["--device", "cpu", "info"])
        .env("WGPU_BACKEND", "noop")
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(String::from_utf8_lossy(&out.stdout).contains("CPU reference backend"));
}

#[test]
fn info_without_an_adapter_fails_and_says_how_to_get_one() {
    let out = Command::new(env!("CARGO_BIN_EXE_autojoin"))
        .arg("info")
        .env("WGPU_BACKEND", "noop")
        .output()
        .unwrap();
    assert!(!out.status.success());
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        stderr.contains("mesa-vulkan-drivers") && stderr.contains("--device cpu"),
        "{stderr}"
    );
}

#[test]
fn info_names_the_adapter_it_uses() {
    let out = autojoin(&["info"]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(stdout.contains("using: adapter"), "{stdout}");
}

#[test]
fn an_unknown_device_is_refused() {
    let out = autojoin(&["--device", "tpu", "info"]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("cpu, gpu or auto"));
}
