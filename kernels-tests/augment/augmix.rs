//! AugMix's kernels against their CPU references: the chain draws, the mixing weights, the
//! convex mix, perturbation from an earlier pass's 8-bit result, and chain passes over a
//! compacted list of images.

use autojoin::ops::augment::augmix::{MIX_WEIGHTS, Mix, MixWeights};
use autojoin::ops::augment::perturb::{Perturb, ScheduleSpecs, pack_images};
use autojoin::ops::{DType, View};
use autojoin::perturb::{
    AUGMIX_DEPTH, AUGMIX_IMAGES, AUGMIX_WIDTH, Draw, SCHEDULE_WORDS, SPEC_WORDS, Schedule, Spec, augmix_slot,
};
use rand::{Rng, SeedableRng};

use crate::harness::{ELEMENTWISE_TOLERANCE, Init, Pair, backends, describe_seed, seed};

/// Every chain slot's specs GPU = CPU, bit for bit; each chain's first op is a real op and its
/// depth is uniform on {1, 2, 3} (the identity follows the last op); the ops spread over the
/// Single cases.
#[test]
fn chain_draws_match_the_cpu_and_have_depths_one_to_three() {
    let batch = 211;
    let schedule = Schedule::autojoin(seed(17) as u32);
    let words = schedule.words(3, 2, batch as u32);
    let mut drawn = vec![vec![Spec::IDENTITY; batch]; 18];
    for a in 0..AUGMIX_IMAGES {
        for j in 0..AUGMIX_WIDTH {
            for t in 0..AUGMIX_DEPTH {
                let slot = augmix_slot(a, j, t);
                let mut results = Vec::new();
                for mut backend in backends() {
                    let sched = backend.alloc(SCHEDULE_WORDS, DType::U32, "schedule").unwrap();
                    let specs = backend.alloc(batch * SPEC_WORDS, DType::U32, "specs").unwrap();
                    backend.write_u32(specs, 0, &vec![u32::MAX; batch * SPEC_WORDS]).unwrap();
                    backend.write_u32(sched, 0, &words).unwrap();
                    let draw = Draw::AugMixOp(slot);
                    let op = ScheduleSpecs { schedule: View::whole(sched), specs: View::whole(specs), batch, draw };
                    backend.execute(&[op.op()]).unwrap();
                    results.push(backend.read_u32(specs).unwrap());
                }
                assert_eq!(results[0], results[1], "slot {slot}: GPU and CPU draws differ");
                assert_eq!(results[0], results[2], "slot {slot}: native and reference draws differ");
                drawn[slot as usize] = bytemuck::cast_slice::<u32, Spec>(&results[0]).to_vec();
            }
        }
    }
    let mut depths = [0usize; AUGMIX_DEPTH + 1];
    let mut distinct = std::collections::HashSet::new();
    for chain in 0..AUGMIX_IMAGES * AUGMIX_WIDTH {
        let steps = &drawn[chain * AUGMIX_DEPTH..][..AUGMIX_DEPTH];
        for i in 0..batch {
            let ops: Vec<Spec> = steps.iter().map(|step| step[i]).collect();
            let depth = ops.iter().take_while(|s| **s != Spec::IDENTITY).count();
            assert!(depth >= 1, "chain {chain} of image {i} starts with the identity");
            assert!(ops[depth..].iter().all(|s| *s == Spec::IDENTITY), "chain {chain} of image {i}: {ops:?}");
            depths[depth] += 1;
            distinct.extend(ops[..depth].iter().map(|s| format!("{:?}", s.with_noise_key(0))));
        }
    }
    let n = (AUGMIX_IMAGES * AUGMIX_WIDTH * batch) as f64;
    for (d, &count) in depths.iter().enumerate().skip(1) {
        assert!((count as f64 / n - 1.0 / 3.0).abs() < 0.04, "depth {d} in {count} of {n} chains: {depths:?}");
    }
    assert!(distinct.len() >= 70, "{} distinct Single cases drawn", distinct.len());
}

/// The mixing weights GPU = CPU; m in [0, 1), w on the simplex; over many images m averages
/// 1/2 and each w_j 1/3 (Beta(1, 1) and Dirichlet(1, 1, 1)).
#[test]
fn mixing_weights_are_beta_and_dirichlet_draws_on_gpu_as_on_cpu() {
    let batch = 4001;
    let words = Schedule::autojoin(seed(23) as u32).words(1, 4, batch as u32);
    for image in 0..AUGMIX_IMAGES as u32 {
        let mut p = Pair::new(seed(23), &[("weights", batch * MIX_WEIGHTS, Init::Output)]);
        let mut schedule_bufs = Vec::new();
        for b in p.all_mut() {
            let id = b.alloc(SCHEDULE_WORDS, DType::U32, "schedule").unwrap();
            b.write_u32(id, 0, &words).unwrap();
            schedule_bufs.push(id);
        }
        assert!(schedule_bufs.iter().all(|&b| b == schedule_bufs[0]));
        let op = MixWeights { schedule: View::whole(schedule_bufs[0]), weights: p.view("weights"), batch, image };
        p.run(&[op.op()]);
        p.assert_close("weights", 0..batch * MIX_WEIGHTS, ELEMENTWISE_TOLERANCE, "mixing weights");
        let w = p.gpu.read_f32(p.buf("weights")).unwrap();
        let mut means = [0.0f64; MIX_WEIGHTS];
        for i in 0..batch {
            let x = &w[i * MIX_WEIGHTS..(i + 1) * MIX_WEIGHTS];
            assert!((0.0..1.0).contains(&x[0]), "m = {}", x[0]);
            assert!(x[1..].iter().all(|&v| v >= 0.0) && (x[1] + x[2] + x[3] - 1.0).abs() < 1e-5, "w = {x:?}");
            for (m, &v) in means.iter_mut().zip(x) {
                *m += v as f64 / batch as f64;
            }
        }
        assert!((means[0] - 0.5).abs() < 0.02, "mean m {}", means[0]);
        assert!(means[1..].iter().all(|m| (m - 1.0 / 3.0).abs() < 0.02), "mean w {means:?}");
    }
}

/// The convex mix on random images GPU = CPU at offsets (odd sizes); nothing outside the output
/// view is written; m = 0 gives the clean image exactly; the result stays in [0, 1].
#[test]
fn the_mix_matches_the_cpu_and_is_a_convex_combination() {
    let (batch, len) = (5, 1013);
    let n = batch * len;
    let s = seed(31);
    let unit = Init::Random(0.0, 1.0);
    let mut p = Pair::new(
        s,
        &[
            ("weights", batch * MIX_WEIGHTS, unit),
            ("x", n + 3, unit),
            ("c0", n, unit),
            ("c1", n, unit),
            ("c2", n, unit),
            ("out", 2 * n + 7, Init::Output),
        ],
    );
    // Image 1 has m = 0; weights on the simplex for all.
    let mut rng = rand::rngs::StdRng::seed_from_u64(s);
    let mut weights = Vec::new();
    for i in 0..batch {
        let e: Vec<f32> = (0..3).map(|_| rng.random_range(0.01..1.0)).collect();
        let sum: f32 = e.iter().sum();
        weights.extend([if i == 1 { 0.0 } else { rng.random_range(0.0..1.0) }, e[0] / sum, e[1] / sum, e[2] / sum]);
    }
    let id = p.buf("weights");
    for b in p.all_mut() {
        b.write_f32(id, 0, &weights).unwrap();
    }
    let op = Mix {
        batch,
        len,
        weights: p.view("weights"),
        x: p.at("x", 3),
        chains: [p.view("c0"), p.view("c1"), p.view("c2")],
        out: p.at("out", n + 7),
    };
    p.run(&[op.op()]);
    p.assert_close("out", n + 7..2 * n + 7, ELEMENTWISE_TOLERANCE, "mixed images");
    let out = p.gpu.read_f32(p.buf("out")).unwrap();
    assert!(out[..n + 7].iter().all(|v| v.is_nan()), "the mix wrote outside its output ({})", describe_seed(s));
    let x = p.gpu.read_f32(p.buf("x")).unwrap();
    let mixed = &out[n + 7..];
    assert_eq!(&mixed[len..2 * len], &x[3 + len..3 + 2 * len], "m = 0 is the clean image");
    assert!(mixed.iter().all(|v| (0.0..=1.0).contains(v)), "a convex combination of [0, 1] images left [0, 1]");
}

/// A pass reading an earlier pass's 8-bit result gives what the same pass gives from the packed
/// image, on both backends: chains of ops are exact compositions.
#[test]
fn a_pass_reads_an_earlier_passs_8_bit_result() {
    let (h, w, batch): (usize, usize, usize) = (11, 17, 3);
    let len = h * w * 3;
    let s = seed(37);
    let mut rng = rand::rngs::StdRng::seed_from_u64(s);
    let images: Vec<Vec<u8>> = (0..batch).map(|_| (0..len).map(|_| rng.random()).collect()).collect();
    let specs = [
        autojoin::perturb::Perturbation::Darker(3).spec(0.5),
        autojoin::perturb::Perturbation::Blur.spec(0.1),
        autojoin::perturb::Perturbation::Noise.spec(0.3).with_noise_key(9),
    ];
    for mut b in backends() {
        let packed = b.alloc(batch * len.div_ceil(4), DType::U32, "packed").unwrap();
        let unpacked = b.alloc(batch * len, DType::U32, "unpacked").unwrap();
        let spec_buf = b.alloc(batch * SPEC_WORDS, DType::U32, "specs").unwrap();
        let from_packed = b.alloc(batch * len, DType::U32, "from packed").unwrap();
        let from_unpacked = b.alloc(batch * len, DType::U32, "from unpacked").unwrap();
        let refs: Vec<&[u8]> = images.iter().map(|i| i.as_slice()).collect();
        b.write_u32(packed, 0, &pack_images(&refs)).unwrap();
        let bytes: Vec<u32> = images.iter().flatten().map(|&v| v as u32).collect();
        b.write_u32(unpacked, 0, &bytes).unwrap();
        b.write_u32(spec_buf, 0, &Spec::words(&specs)).unwrap();
        let pass = |source, unpacked_source, out| {
            Perturb {
                batch,
                height: h,
                width: w,
                specs: View::whole(spec_buf),
                source: View::whole(source),
                unpacked_source,
                only: None,
                network: None,
                bytes: Some(View::whole(out)),
                clean: None,
            }
            .op()
        };
        b.execute(&[pass(packed, false, from_packed), pass(unpacked, true, from_unpacked)]).unwrap();
        assert_eq!(b.read_u32(from_packed).unwrap(), b.read_u32(from_unpacked).unwrap(), "on {}", b.name());
    }
}

/// The compaction lists exactly the non-identity specs, in order, with the pass grid (GPU = CPU);
/// a pass over the list writes the listed images as a full pass would and leaves the others'
/// outputs untouched.
#[test]
fn a_pass_over_a_compacted_list_touches_only_the_listed_images() {
    use autojoin::ops::augment::perturb::{CompactImages, ImageList};
    use autojoin::perturb::Perturbation;
    let (h, w, batch): (usize, usize, usize) = (13, 21, 37);
    let len = h * w * 3;
    let s = seed(59);
    let mut rng = rand::rngs::StdRng::seed_from_u64(s);
    let specs: Vec<Spec> = (0..batch)
        .map(|i| match i % 4 {
            0 => Spec::IDENTITY.with_noise_key(i as u32),
            1 => Perturbation::Lighter(4).spec(0.5),
            2 => Perturbation::Blur.spec(0.1),
            _ => Perturbation::Noise.spec(0.2).with_noise_key(i as u32),
        })
        .collect();
    let listed: Vec<u32> = (0..batch as u32).filter(|i| i % 4 != 0).collect();
    let images: Vec<u32> = (0..batch * len).map(|_| rng.random_range(0..256)).collect();
    let mut results = Vec::new();
    for mut b in backends() {
        let spec_buf = b.alloc(batch * SPEC_WORDS, DType::U32, "specs").unwrap();
        let source = b.alloc(batch * len, DType::U32, "source").unwrap();
        let list = ImageList {
            images: View::whole(b.alloc(batch, DType::U32, "list").unwrap()),
            grid: View::whole(b.alloc(3, DType::U32, "grid").unwrap()),
        };
        let full = b.alloc(batch * len, DType::U32, "full pass").unwrap();
        let partial = b.alloc(batch * len, DType::U32, "listed pass").unwrap();
        b.write_u32(spec_buf, 0, &Spec::words(&specs)).unwrap();
        b.write_u32(source, 0, &images).unwrap();
        b.write_u32(list.images.buf, 0, &vec![u32::MAX; batch]).unwrap();
        b.write_u32(partial, 0, &vec![u32::MAX; batch * len]).unwrap();
        let pass = |only, out| {
            Perturb {
                batch,
                height: h,
                width: w,
                specs: View::whole(spec_buf),
                source: View::whole(source),
                unpacked_source: true,
                only,
                network: None,
                bytes: Some(View::whole(out)),
                clean: None,
            }
            .op()
        };
        let compact = CompactImages { specs: View::whole(spec_buf), batch, height: h, width: w, list };
        b.execute(&[compact.op(), pass(None, full), pass(Some(list), partial)]).unwrap();
        let got = b.read_u32(list.images.buf).unwrap();
        assert_eq!(&got[..listed.len()], listed.as_slice(), "on {}", b.name());
        assert_eq!(b.read_u32(list.grid.buf).unwrap(), [3, 2, listed.len() as u32], "on {}", b.name());
        let (full, partial) = (b.read_u32(full).unwrap(), b.read_u32(partial).unwrap());
        for i in 0..batch {
            let range = i * len..(i + 1) * len;
            if i % 4 == 0 {
                assert!(partial[range].iter().all(|&v| v == u32::MAX), "unlisted image {i} written on {}", b.name());
            } else {
                assert_eq!(partial[range.clone()], full[range], "listed image {i} on {}", b.name());
            }
        }
        results.push(partial);
    }
    let worst = results[0].iter().zip(&results[1]).map(|(&a, &b)| (a as i64 - b as i64).abs()).max().unwrap();
    assert!(worst <= 1, "GPU and CPU listed passes differ by {worst} grey levels ({})", describe_seed(s));
    assert_eq!(results[0], results[2], "the native backend runs the reference perturbation ({})", describe_seed(s));
}
