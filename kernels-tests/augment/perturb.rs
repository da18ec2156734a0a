//! The perturbation engine: GPU against the CPU reference, pixel by pixel, and its properties.

use autojoin::ops::augment::perturb::{Perturb, ScheduleSpecs, image_words, pack_images};
use autojoin::ops::{Backend, BufId, DType, View};
use autojoin::perturb::{Draw, Perturbation as Op, SCHEDULE_WORDS, SPEC_WORDS, Schedule, Spec, combined, reference};
use rand::{Rng, SeedableRng};

use crate::harness::{describe_seed, gpu, seed};

/// Odd, non-square images: neither side a multiple of a workgroup, the blur kernel (up to 107)
/// wider than both sides so reflect-101 repeats.
const HEIGHT: usize = 23;
const WIDTH: usize = 37;

fn random_images(seed: u64, n: usize) -> Vec<Vec<u8>> {
    let mut rng = rand::rngs::StdRng::seed_from_u64(seed);
    (0..n).map(|_| (0..HEIGHT * WIDTH * 3).map(|_| rng.random()).collect()).collect()
}

/// Where the network input starts in its buffer (a block of a larger batch, as MaxUp's copies).
const NETWORK_OFFSET: usize = 5;

/// A `Perturb` of `images` by `specs` on a backend, its 8-bit result poisoned (u32::MAX is no
/// 8-bit value) in the returned buffer; the network input and clean target as given.
fn batch_op(
    backend: &mut Backend,
    images: &[Vec<u8>],
    specs: &[Spec],
    network: Option<View>,
    clean: Option<View>,
) -> (Perturb, BufId) {
    let n = images.len();
    let values = n * HEIGHT * WIDTH * 3;
    let src = backend.alloc(n * image_words(HEIGHT, WIDTH), DType::U32, "source").unwrap();
    let spec_buf = backend.alloc(n * SPEC_WORDS, DType::U32, "specs").unwrap();
    let bytes = backend.alloc(values, DType::U32, "bytes").unwrap();
    let refs: Vec<&[u8]> = images.iter().map(|v| v.as_slice()).collect();
    backend.write_u32(src, 0, &pack_images(&refs)).unwrap();
    backend.write_u32(spec_buf, 0, &Spec::words(specs)).unwrap();
    backend.write_u32(bytes, 0, &vec![u32::MAX; values]).unwrap();
    let op = Perturb {
        batch: n,
        height: HEIGHT,
        width: WIDTH,
        specs: View::whole(spec_buf),
        source: View::whole(src),
        unpacked_source: false,
        only: None,
        network,
        bytes: Some(View::whole(bytes)),
        clean,
    };
    (op, bytes)
}

/// Run one mixed batch through `Perturb` on a backend; returns (8-bit result, network input,
/// clean target). The network input's buffer before its view stays untouched.
fn run(backend: &mut Backend, images: &[Vec<u8>], specs: &[Spec]) -> (Vec<u32>, Vec<f32>, Vec<f32>) {
    let values = images.len() * HEIGHT * WIDTH * 3;
    let network = backend.alloc(NETWORK_OFFSET + values, DType::F32, "network").unwrap();
    let clean = backend.alloc(values, DType::F32, "clean").unwrap();
    // Poison the float outputs: NaN is no pixel.
    backend.write_f32(network, 0, &vec![f32::NAN; NETWORK_OFFSET + values]).unwrap();
    backend.write_f32(clean, 0, &vec![f32::NAN; values]).unwrap();
    let (op, bytes) =
        batch_op(backend, images, specs, Some(View::at(network, NETWORK_OFFSET)), Some(View::whole(clean)));
    backend.execute(&[op.op()]).unwrap();
    let mut input = backend.read_f32(network).unwrap();
    assert!(
        input.drain(..NETWORK_OFFSET).all(f32::is_nan),
        "{}: wrote before the network input's view",
        backend.name()
    );
    (backend.read_u32(bytes).unwrap(), input, backend.read_f32(clean).unwrap())
}

/// Every op at intensities {0, 0.02, 0.5, 1.0} and every Combined case, all in one mixed batch
/// (one dispatch per pass): GPU and CPU differ by at most 1 grey level per pixel. Float
/// functions (exp, log, cos, HSV's float path) differ in the last bits between devices, which
/// can move a value across a rounding boundary, hence 1 rather than 0.
#[test]
fn every_op_matches_the_cpu_within_one_grey_level() {
    let s = seed(4000);
    let mut specs = Vec::new();
    let mut names = Vec::new();
    for op in Op::ALL {
        for c in [0.0, 0.02, 0.5, 1.0] {
            specs.push(op.spec(c).with_noise_key(specs.len() as u32 * 7919 + 1));
            names.push(format!("{} at {c}", op.name()));
        }
    }
    for case in 1..=6 {
        specs.push(combined(case).unwrap().with_noise_key(case as u32));
        names.push(format!("combined_{case}"));
    }
    let images = random_images(s, specs.len());
    let (cpu, cpu_net, cpu_clean) = run(&mut Backend::cpu(), &images, &specs);
    let (gpu_bytes, gpu_net, gpu_clean) = run(&mut Backend::gpu(gpu()).unwrap(), &images, &specs);
    let per_image = HEIGHT * WIDTH * 3;
    for (i, name) in names.iter().enumerate() {
        let range = i * per_image..(i + 1) * per_image;
        let worst = cpu[range.clone()]
            .iter()
            .zip(&gpu_bytes[range.clone()])
            .map(|(&a, &b)| (a as i64 - b as i64).abs())
            .max()
            .unwrap();
        assert!(worst <= 1, "{name}: GPU and CPU differ by {worst} grey levels ({})", describe_seed(s));
        assert!(gpu_bytes[range.clone()].iter().all(|&v| v <= 255), "{name}: unwritten or out-of-range output");
    }
    // The network input is the 8-bit result / 255 in CHW; the clean target is the source.
    let to_chw = |hwc: &[u32], image: usize, c: usize, p: usize| hwc[image * per_image + 3 * p + c] as f32 / 255.0;
    for image in [0, specs.len() - 1] {
        for p in [0, HEIGHT * WIDTH / 2, HEIGHT * WIDTH - 1] {
            for c in 0..3 {
                let chw = image * per_image + c * HEIGHT * WIDTH + p;
                assert_eq!(gpu_net[chw], to_chw(&gpu_bytes, image, c, p));
                assert_eq!(cpu_net[chw], to_chw(&cpu, image, c, p));
                assert_eq!(gpu_clean[chw], images[image][3 * p + c] as f32 / 255.0);
                assert_eq!(cpu_clean[chw], gpu_clean[chw]);
            }
        }
    }
}

/// Like ops share their scratch buffers (a program of AugMix's 19 perturbations held 38
/// batch-sized temporaries before): two perturbations in one program allocate what one does
/// (on a device of its own, so no other test's buffers are counted), and each still gives what
/// the CPU reference gives, the second run right after the first over the same temporaries.
#[test]
fn perturbations_in_one_program_share_their_scratch() {
    let s = seed(4100);
    let n = 3;
    let specs: Vec<Vec<Spec>> = (0..2)
        .map(|k| (0..n).map(|i| Op::ALL[(5 * k + 4 * i) % Op::ALL.len()].spec(0.7).with_noise_key(i as u32)).collect())
        .collect();
    let images: Vec<Vec<Vec<u8>>> = (0..2).map(|k| random_images(s + k, n)).collect();
    let values = n * HEIGHT * WIDTH * 3;
    let device = std::sync::Arc::new(autojoin::gpu::Gpu::new(autojoin::ops::needs::request).unwrap());
    let mut results = Vec::new();
    let mut scratch = Vec::new();
    for ops in [1, 2] {
        let mut b = Backend::gpu(device.clone()).unwrap();
        let (perturbs, outputs): (Vec<_>, Vec<_>) = (0..2)
            .map(|k| {
                let (op, bytes) = batch_op(&mut b, &images[k], &specs[k], None, None);
                (op.op(), bytes)
            })
            .unzip();
        let before = device.storage_bytes();
        let program = b.compile(&perturbs[..ops]).unwrap();
        scratch.push(device.storage_bytes() - before);
        b.run(&program).unwrap();
        results.push(outputs[..ops].iter().map(|&o| b.read_u32(o).unwrap()).collect::<Vec<_>>());
    }
    assert!(scratch[0] >= 2 * values as u64 * 4, "a perturbation's two temporaries: {} bytes", scratch[0]);
    assert_eq!(scratch[1], scratch[0], "the second perturbation allocates nothing of its own");
    for k in 0..2 {
        let (cpu, _, _) = run(&mut Backend::cpu(), &images[k], &specs[k]);
        let gpu = &results[1][k];
        let worst = cpu.iter().zip(gpu).map(|(&a, &b)| (a as i64 - b as i64).abs()).max().unwrap();
        assert!(worst <= 1, "perturbation {k} of the program: {worst} grey levels off ({})", describe_seed(s));
    }
    assert_eq!(results[0][0], results[1][0], "the first perturbation alone and in the program");
}

/// The schedule kernel against the CPU for the paper's 15 ops and for all 19 (`--ops
/// paper,lighting`, past the 16 counter indices a block of 15 takes): the same specs; every
/// aligned block of n images holds each of the n ops once; intensities uniform in [0, c).
#[test]
fn the_schedule_kernel_matches_the_cpu_and_covers_every_op_per_block() {
    let batch = 128;
    for ops in [Op::PAPER.to_vec(), Op::ALL.to_vec()] {
        let n = ops.len();
        let mut schedule = Schedule::autojoin(99);
        schedule.ops = ops;
        schedule.hi = 0.7;
        for (epoch, step) in [(0, 0), (3, 5)] {
            let mut results = Vec::new();
            for mut backend in [Backend::cpu(), Backend::gpu(gpu()).unwrap()] {
                let sched = backend.alloc(SCHEDULE_WORDS, DType::U32, "schedule").unwrap();
                let specs = backend.alloc(batch * SPEC_WORDS, DType::U32, "specs").unwrap();
                backend.write_u32(sched, 0, &schedule.words(epoch, step, batch as u32)).unwrap();
                let op = ScheduleSpecs {
                    schedule: View::whole(sched),
                    specs: View::whole(specs),
                    batch,
                    draw: Draw::Schedule,
                };
                backend.execute(&[op.op()]).unwrap();
                results.push(backend.read_u32(specs).unwrap());
            }
            assert_eq!(results[0], results[1], "{n} ops: GPU and CPU schedules differ at epoch {epoch} step {step}");
        }
        let mut stream = Vec::new();
        for step in 0..4 {
            for i in 0..batch as u32 {
                stream.push(schedule.draw(1, step, batch as u32, i, None));
            }
        }
        for block in stream.chunks_exact(n) {
            let mut got: Vec<u32> = block.iter().map(|(op, _, _)| op.index()).collect();
            got.sort();
            assert_eq!(got, (0..n as u32).collect::<Vec<_>>());
        }
        assert!(stream.iter().all(|&(_, c, _)| (0.0..0.7).contains(&c)));
        let mean = stream.iter().map(|&(_, c, _)| c).sum::<f32>() / stream.len() as f32;
        assert!((mean - 0.35).abs() < 0.03, "intensities should be uniform on [0, 0.7): mean {mean}");
    }
}

/// A structured test image: gradients and stripes, so that blur and distortion change it.
fn scene() -> Vec<u8> {
    let mut img = Vec::with_capacity(66 * 200 * 3);
    for y in 0..66 {
        for x in 0..200 {
            img.push(((x * 255) / 199) as u8);
            img.push(((y * 255) / 65) as u8);
            img.push(if (x / 8 + y / 8) % 2 == 0 { 220 } else { 30 });
        }
    }
    img
}

/// Mean absolute change per value; for H, S and V ops, of that channel in 8-bit HSV, where the
/// op is defined: moving every hue towards 0 can bring an RGB value back closer to where it
/// started (hue is circular), but the hue value itself moves further.
fn mean_change(op: Op, a: &[u8], b: &[u8]) -> f64 {
    use autojoin::perturb::colour::rgb_to_hsv;
    let channel = match op {
        Op::Darker(c) | Op::Lighter(c) if c >= 3 => c - 3,
        _ => {
            return a.iter().zip(b).map(|(&x, &y)| (x as f64 - y as f64).abs()).sum::<f64>() / a.len() as f64;
        }
    };
    let hsv = |p: &[u8]| rgb_to_hsv([p[0] as i32, p[1] as i32, p[2] as i32])[channel];
    let total: f64 = a.chunks_exact(3).zip(b.chunks_exact(3)).map(|(p, q)| (hsv(p) - hsv(q)).abs() as f64).sum();
    total / (a.len() / 3) as f64
}

#[test]
fn colour_ops_at_zero_are_the_identity_and_change_grows_with_intensity() {
    let img = scene();
    for op in Op::ALL {
        let at = |c: f32| reference::perturb(&img, 66, 200, &op.spec(c).with_noise_key(5));
        if matches!(op, Op::Darker(_) | Op::Lighter(_)) {
            assert_eq!(at(0.0), img, "{} at 0 must be the identity", op.name());
        }
        let changes: Vec<f64> = [0.0, 0.25, 0.5, 0.75, 1.0].iter().map(|&c| mean_change(op, &img, &at(c))).collect();
        for w in changes.windows(2) {
            assert!(w[1] >= w[0] - 0.05, "{}: change {changes:?} does not grow with intensity", op.name());
        }
        assert!(changes[4] > changes[0] + 1.0, "{}: intensity 1 barely changes the image: {changes:?}", op.name());
    }
}

#[test]
fn level_intensities_give_the_design_parameters() {
    let params = |op: Op| op.levels().map(|c| op.spec(c));
    assert_eq!(params(Op::Blur).map(|s| s.blur_k), [7, 17, 37, 67, 107]);
    assert_eq!(params(Op::Noise).map(|s| s.noise_sigma.round() as u32), [20, 50, 100, 150, 200]);
    assert_eq!(params(Op::Distort).map(|s| s.distort as u32), [1, 10, 50, 200, 500]);
    assert_eq!(params(Op::Darker(0)).map(|s| s.amount[0]), [0.02, 0.2, 0.5, 0.65, 1.0]);
    // V darker stops at 10 (no black images); H lighter at 179.
    assert_eq!(Op::Darker(5).spec(1.0).target[5], 10.0);
    assert_eq!(Op::Lighter(3).spec(1.0).target[3], 179.0);
    // Even kernel widths become odd.
    assert_eq!(Op::Blur.spec(0.01).blur_k, 9);
}

/// MaxUp's draw: each copy's kernel output equals the CPU's; an image's four copies are four
/// different Single cases; over many images every (op, level) case turns up.
#[test]
fn maxup_copies_are_distinct_single_cases_on_gpu_and_cpu() {
    use autojoin::perturb::MAXUP_COPIES;
    let batch = 97;
    let mut per_image: Vec<Vec<(u32, u32)>> = vec![Vec::new(); batch];
    for copy in 0..MAXUP_COPIES {
        let schedule = Schedule::autojoin(5);
        let mut results = Vec::new();
        for mut backend in [Backend::cpu(), Backend::gpu(gpu()).unwrap()] {
            let sched = backend.alloc(SCHEDULE_WORDS, DType::U32, "schedule").unwrap();
            let specs = backend.alloc(batch * SPEC_WORDS, DType::U32, "specs").unwrap();
            backend.write_u32(sched, 0, &schedule.words(2, 3, batch as u32)).unwrap();
            let draw = Draw::MaxUpCopy(copy);
            let op = ScheduleSpecs { schedule: View::whole(sched), specs: View::whole(specs), batch, draw };
            backend.execute(&[op.op()]).unwrap();
            results.push(backend.read_u32(specs).unwrap());
        }
        assert_eq!(results[0], results[1], "GPU and CPU differ for MaxUp copy {copy}");
        for (i, image) in per_image.iter_mut().enumerate() {
            let (op, c, _) = schedule.draw(2, 3, batch as u32, i as u32, Some(copy));
            let level = op.levels().iter().position(|&l| l == c).expect("a Single level") as u32;
            image.push((op.index(), level));
        }
    }
    let mut seen = std::collections::HashSet::new();
    for copies in &per_image {
        let distinct: std::collections::HashSet<_> = copies.iter().collect();
        assert_eq!(distinct.len(), copies.len(), "an image's copies repeat a case: {copies:?}");
        seen.extend(copies.iter().copied());
    }
    assert!(seen.len() > 70, "{} of 75 cases drawn over {batch} images x 4 copies", seen.len());
}
