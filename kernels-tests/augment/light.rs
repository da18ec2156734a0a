//! The lighting changes (`perturb::light`): GPU and native against the CPU reference at odd sizes,
//! and hand properties of each: a shadow leaves what it does not cover as it was, glare grows
//! with severity near its sun, night darkens and over-exposure brightens with severity.

use autojoin::ops::Backend;
use autojoin::ops::augment::perturb::apply;
use autojoin::perturb::light::{LEVELS, Light, Lighting};
use autojoin::perturb::{Perturbation, Spec, reference};
use rand::{Rng, SeedableRng};

use crate::harness::{describe_seed, gpu, native, seed};

/// Odd sizes: neither side a multiple of the 8x8 tiles.
const HEIGHT: usize = 29;
const WIDTH: usize = 83;

fn spec(l: Lighting, t: f32, key: u32) -> Spec {
    Perturbation::Light(l).spec(t).with_noise_key(key)
}

/// A road-like frame: sky above, a grey road with a lighter lane line, some texture.
fn frame(seed: u64, height: usize, width: usize) -> Vec<u8> {
    let mut rng = rand::rngs::StdRng::seed_from_u64(seed);
    let mut img = Vec::with_capacity(height * width * 3);
    for y in 0..height {
        for x in 0..width {
            let base: [i32; 3] = if y < height / 3 {
                [120, 160, 210]
            } else if (x as i32 - width as i32 / 2).abs() < 2 {
                [230, 230, 220]
            } else {
                [100, 100, 105]
            };
            let jitter = rng.random_range(-20..=20);
            img.extend(base.map(|v| (v + jitter).clamp(0, 255) as u8));
        }
    }
    img
}

/// Mean Rec. 601 luminance.
fn luminance(img: &[u8]) -> f64 {
    let sum: f64 = img.chunks_exact(3).map(|p| 0.299 * p[0] as f64 + 0.587 * p[1] as f64 + 0.114 * p[2] as f64).sum();
    sum / (img.len() / 3) as f64
}

/// Every lighting change at every severity, mixed in one batch with identity and paper-op specs,
/// on random images: the GPU and the native backend give the CPU reference's bytes within one
/// grey level (exp, pow and cos differ in their last bits between devices), NaN-poisoned
/// outputs all written (`apply` reads back every value; the poison test is in perturb.rs).
#[test]
fn every_lighting_matches_the_cpu_at_odd_sizes() {
    let s = seed(4600);
    let mut rng = rand::rngs::StdRng::seed_from_u64(s);
    let mut specs = vec![Spec::IDENTITY, Perturbation::Blur.spec(0.3).with_noise_key(3)];
    for l in Lighting::ALL {
        for t in [0.0, 0.13].into_iter().chain(LEVELS).chain([1.5]) {
            specs.push(spec(l, t, rng.random()));
        }
    }
    let images: Vec<Vec<u8>> =
        (0..specs.len()).map(|_| (0..HEIGHT * WIDTH * 3).map(|_| rng.random()).collect()).collect();
    let refs: Vec<&[u8]> = images.iter().map(Vec::as_slice).collect();
    let cpu = apply(&mut Backend::cpu(), HEIGHT, WIDTH, &refs, &specs).unwrap();
    for (name, mut backend) in [("gpu", Backend::gpu(gpu()).unwrap()), ("native", native())] {
        let other = apply(&mut backend, HEIGHT, WIDTH, &refs, &specs).unwrap();
        for (k, (a, b)) in cpu.iter().zip(&other).enumerate() {
            let worst = a.iter().zip(b).map(|(&x, &y)| (x as i32 - y as i32).abs()).max().unwrap();
            assert!(worst <= 1, "{name}, spec {k} ({:?}): {worst} grey levels off ({})", specs[k], describe_seed(s));
        }
    }
    // The reference's passes agree with the lighting's own per-pixel function.
    for (k, sp) in specs.iter().enumerate().skip(2) {
        let l = Lighting::of_kind(sp.light).unwrap();
        let mut direct = images[k].clone();
        Light::new(l, sp.light_level, sp.noise_key, HEIGHT, WIDTH).apply(&mut direct);
        assert_eq!(reference::perturb(&images[k], HEIGHT, WIDTH, sp), direct, "spec {k}");
        assert_eq!(cpu[k], direct, "spec {k}");
    }
}

/// Pixels no shadow covers equal the input on the GPU; fully covered ones are darkened by
/// 1 - 0.3^t (blue by 85% of that); some pixels of each kind exist.
#[test]
fn a_shadow_leaves_what_it_does_not_cover_untouched() {
    let s = seed(4610);
    let img = frame(s, 66, 200);
    let mut backend = Backend::gpu(gpu()).unwrap();
    for key in [1u32, 2, 3, 4, 5] {
        let t = 0.8;
        let out = apply(&mut backend, 66, 200, &[&img], &[spec(Lighting::Shadow, t, key)]).unwrap().remove(0);
        let light = Light::new(Lighting::Shadow, t, key, 66, 200);
        let dark = 1.0 - 0.3f32.powf(t);
        let (mut free, mut covered) = (0, 0);
        for y in 0..66 {
            for x in 0..200 {
                let p = 3 * (y * 200 + x);
                let cover = light.cover(x, y);
                if cover == 0.0 {
                    assert_eq!(out[p..p + 3], img[p..p + 3], "key {key}: uncovered pixel ({x}, {y}) changed");
                    free += 1;
                } else if cover == 1.0 {
                    for c in 0..3 {
                        let factor = if c == 2 { 1.0 - 0.85 * dark } else { 1.0 - dark };
                        let want = (img[p + c] as f32 * factor).round();
                        assert!((out[p + c] as f32 - want).abs() <= 1.0, "key {key}: ({x}, {y}) channel {c}");
                    }
                    covered += 1;
                }
            }
        }
        assert!(free > 1000 && covered > 100, "key {key}: {free} free, {covered} covered ({})", describe_seed(s));
    }
}

/// Within its bloom's radius of the sun every pixel is at least as bright at each severity as at
/// the one before, and strictly brighter somewhere unsaturated.
#[test]
fn glare_grows_with_severity_near_its_sun() {
    let s = seed(4620);
    let img = frame(s, 66, 200);
    let mut backend = Backend::gpu(gpu()).unwrap();
    for key in [11u32, 12, 13] {
        let specs: Vec<Spec> = LEVELS.iter().map(|&t| spec(Lighting::Glare, t, key)).collect();
        let outs = apply(&mut backend, 66, 200, &[img.as_slice(); 5], &specs).unwrap();
        let [sx, sy] = Light::new(Lighting::Glare, 1.0, key, 66, 200).sun();
        let near: Vec<usize> = (0..66 * 200)
            .filter(|&i| ((i % 200) as f32 + 0.5 - sx).hypot((i / 200) as f32 + 0.5 - sy) < 0.16 * 200.0)
            .collect();
        assert!(!near.is_empty());
        let mut grew = false;
        for w in outs.windows(2) {
            for &i in &near {
                for c in 0..3 {
                    let (a, b) = (w[0][3 * i + c], w[1][3 * i + c]);
                    assert!(b >= a, "key {key}: pixel {i} channel {c} fell from {a} to {b} ({})", describe_seed(s));
                    grew |= b > a;
                }
            }
        }
        assert!(grew, "key {key}: glare never brightened anything");
        // At the sun itself the brightest severity saturates.
        let at = 3 * ((sy as usize).min(65) * 200 + (sx as usize).min(199));
        assert_eq!(outs[4][at..at + 3], [255, 255, 255], "key {key}");
    }
}

/// Night's mean luminance falls with every severity (with and without headlights), and
/// over-exposure's rises while its spread (contrast) shrinks from severity to severity, on GPU
/// and CPU alike.
#[test]
fn night_darkens_and_overexposure_brightens_with_severity() {
    let s = seed(4630);
    let img = frame(s, 66, 200);
    let with_headlights = (0..64).find(|&k| Light::new(Lighting::Night, 1.0, k, 66, 200).headlights()).unwrap();
    let without = (0..64).find(|&k| !Light::new(Lighting::Night, 1.0, k, 66, 200).headlights()).unwrap();
    for mut backend in [Backend::cpu(), Backend::gpu(gpu()).unwrap()] {
        for key in [with_headlights, without] {
            let specs: Vec<Spec> = std::iter::once(0.0).chain(LEVELS).map(|t| spec(Lighting::Night, t, key)).collect();
            let outs = apply(&mut backend, 66, 200, &[img.as_slice(); 6], &specs).unwrap();
            let means: Vec<f64> = outs.iter().map(|o| luminance(o)).collect();
            assert!(means.windows(2).all(|w| w[1] < w[0] - 1.0), "night, key {key}: {means:?}");
            assert!((means[0] - luminance(&img)).abs() < 0.5, "night at 0 changes nothing: {means:?}");
        }
        let specs: Vec<Spec> = LEVELS.iter().map(|&t| spec(Lighting::Overexposure, t, 9)).collect();
        let outs = apply(&mut backend, 66, 200, &[img.as_slice(); 5], &specs).unwrap();
        let spread = |o: &[u8]| {
            let m = o.iter().map(|&v| v as f64).sum::<f64>() / o.len() as f64;
            (o.iter().map(|&v| (v as f64 - m).powi(2)).sum::<f64>() / o.len() as f64).sqrt()
        };
        let means: Vec<f64> = outs.iter().map(|o| luminance(o)).collect();
        let spreads: Vec<f64> = outs.iter().map(|o| spread(o)).collect();
        assert!(luminance(&img) < means[0] && means.windows(2).all(|w| w[1] > w[0]), "over-exposure: {means:?}");
        // Severity 1's gain can stretch mid-tones before the veil takes over; from then on
        // contrast only falls, and ends below the frame's own.
        assert!(spreads.windows(2).all(|w| w[1] < w[0]) && spreads[4] < spread(&img), "contrast: {spreads:?}");
    }
}
