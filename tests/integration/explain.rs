//! `explain`: VisualBackProp maps of PilotNet and ResNet-50 runs, the same on both backends, and
//! figures written only where nothing would be overwritten.

use std::path::{Path, PathBuf};

use autojoin::device::DeviceChoice;
use autojoin::eval::saliency;
use autojoin::frame::{HEIGHT, WIDTH};

use crate::fixtures::{autojoin, autojoin_pilotnet, resnet50, text};

/// Three different 200 x 66 frames (an odd count; PilotNet's batch of 8 pads them).
fn frames() -> Vec<Vec<u8>> {
    let sample =
        autojoin::frame::load(Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/assets/sample-frame.jpg")), None)
            .unwrap();
    let mirrored: Vec<u8> =
        sample.chunks(WIDTH * 3).flat_map(|row| row.chunks(3).rev().flatten().copied().collect::<Vec<_>>()).collect();
    let darker: Vec<u8> = sample.iter().map(|&v| v / 2).collect();
    vec![sample, mirrored, darker]
}

/// GPU maps against the CPU reference's (max difference 1e-3 on a [0, 1] scale; f32 sums of up
/// to 2048 channels in another order), each map spanning [0, 1], and the angles alike.
fn both_backends_agree(run: &Path) {
    let frames = frames();
    let gpu = saliency(run, &frames, DeviceChoice::Gpu).unwrap();
    let cpu = saliency(run, &frames, DeviceChoice::Cpu).unwrap();
    assert_eq!(gpu.maps.len(), 3);
    for (i, (g, c)) in gpu.maps.iter().zip(&cpu.maps).enumerate() {
        assert_eq!(g.len(), HEIGHT * WIDTH);
        let worst = g.iter().zip(c).map(|(a, b)| (a - b).abs()).fold(0.0f32, f32::max);
        assert!(worst <= 1e-3, "{}: frame {i}: GPU and CPU maps differ by {worst}", run.display());
        let (low, high) = g.iter().fold((f32::MAX, f32::MIN), |(l, h), &v| (l.min(v), h.max(v)));
        assert!(low.abs() < 1e-6 && (high - 1.0).abs() < 1e-6, "frame {i}: map spans {low} ..= {high}");
    }
    assert_ne!(gpu.maps[0], gpu.maps[1], "a mirrored frame has another map");
    for (g, c) in gpu.angles.iter().zip(&cpu.angles) {
        assert!((g - c).abs() <= 1e-3, "angles {g} and {c}");
    }
}

#[test]
fn pilotnet_maps_are_the_same_on_gpu_and_cpu() {
    both_backends_agree(autojoin_pilotnet());
}

#[test]
fn resnet50_maps_are_the_same_on_gpu_and_cpu() {
    both_backends_agree(resnet50());
}

fn folder(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("autojoin-explain-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    dir
}

/// Two images and a perturbation: one figure each, of one row (one run) and two frame-and-map
/// pairs; a second call refuses to overwrite them before any work, `--force` replaces them; two
/// images of one name are refused before anything is made.
#[test]
fn explain_writes_a_figure_per_image_and_overwrites_nothing() {
    let out = folder("out");
    let sample = concat!(env!("CARGO_MANIFEST_DIR"), "/assets/sample-frame.jpg");
    let copy = folder("copy").with_extension("jpg");
    std::fs::copy(sample, &copy).unwrap();
    let run = autojoin_pilotnet().to_str().unwrap();
    let args = ["explain", "--run", run, sample, copy.to_str().unwrap(), "--op", "fog", "--severity", "4", "--out"];
    let explain = |extra: &[&str]| autojoin(&[&args[..], &[out.to_str().unwrap()], extra].concat(), &[]);

    let first = explain(&[]);
    assert!(first.status.success(), "{}", text(&first));
    let figure = image::open(out.join("sample-frame.png")).unwrap();
    let other = image::open(out.join(copy.file_stem().unwrap()).with_extension("png")).unwrap();
    assert_eq!(figure.width(), other.width());
    assert!(figure.width() >= 4 * WIDTH as u32, "two frames and two maps side by side: {}", figure.width());

    let again = explain(&[]);
    assert!(!again.status.success());
    assert!(text(&again).contains("sample-frame.png exists"), "{}", text(&again));
    let forced = explain(&["--force"]);
    assert!(forced.status.success(), "{}", text(&forced));

    let clash = folder("clash");
    std::fs::create_dir_all(&clash).unwrap();
    std::fs::copy(sample, clash.join("sample-frame.png")).unwrap();
    let fresh = folder("fresh");
    let same_names = autojoin(
        &[
            "explain",
            "--run",
            run,
            sample,
            clash.join("sample-frame.png").to_str().unwrap(),
            "--out",
            fresh.to_str().unwrap(),
        ],
        &[],
    );
    assert!(!same_names.status.success());
    assert!(text(&same_names).contains("rename one"), "{}", text(&same_names));
    assert!(!fresh.exists(), "nothing is made when the request is refused");
}
