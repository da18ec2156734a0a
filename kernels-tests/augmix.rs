//! AugMix's and AugMax's kernels against their CPU references: the chain draws, the mixing
//! weights, the convex mix, perturbation from an earlier pass's 8-bit result, the consistency
//! loss (with a hand-worked case and a finite-difference check of its gradient), and AugMax's
//! start and ascent step (its slopes against finite differences).

use autojoin::ops::augmax::{AUGMAX_STATE, AugMaxAscend, AugMaxStart, weights_of};
use autojoin::ops::augmix::{MIX_WEIGHTS, Mix, MixWeights};
use autojoin::ops::consistency::{Consistency, ViewPredictions};
use autojoin::ops::loss::LossKind;
use autojoin::ops::perturb::{Perturb, ScheduleSpecs, pack_images};
use autojoin::ops::{Backend, DType, View};
use autojoin::perturb::{
    AUGMIX_DEPTH, AUGMIX_IMAGES, AUGMIX_WIDTH, Draw, SCHEDULE_WORDS, SPEC_WORDS, Schedule, Spec, augmix_slot,
};
use rand::{Rng, SeedableRng};

use crate::harness::{ELEMENTWISE_TOLERANCE, Init, Pair, REDUCTION_TOLERANCE, describe_seed, gpu, seed};

fn backends() -> [Backend; 2] {
    [Backend::cpu(), Backend::gpu(gpu()).unwrap()]
}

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
        for b in [&mut p.cpu, &mut p.gpu] {
            let id = b.alloc(SCHEDULE_WORDS, DType::U32, "schedule").unwrap();
            b.write_u32(id, 0, &words).unwrap();
            schedule_bufs.push(id);
        }
        assert_eq!(schedule_bufs[0], schedule_bufs[1]);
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
    for b in [&mut p.cpu, &mut p.gpu] {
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

fn consistency(p: &Pair, kind: LossKind, samples: usize, views: usize, accumulate: bool) -> Consistency {
    Consistency {
        on: ViewPredictions {
            kind,
            pred: p.at("pred", 1),
            target: p.view("target"),
            samples,
            views,
            weight: 1.5,
            grad: Some((p.at("grad", 2), accumulate)),
            grad_scale: None,
        },
        lambda: 12.0,
        values: p.at("values", 1),
        accumulate_value: accumulate,
    }
}

/// GPU = CPU for both losses, 1 to 4 views, odd batches, overwriting and accumulating.
#[test]
fn the_consistency_loss_matches_the_cpu() {
    for (t, kind) in [LossKind::Mse, LossKind::L1].into_iter().enumerate() {
        for (samples, views) in [(1, 1), (7, 3), (301, 3), (33, 4)] {
            for accumulate in [false, true] {
                let r = Init::Random(-2.0, 2.0);
                let out = if accumulate { r } else { Init::Output };
                let n = samples * views;
                let p = Pair::new(
                    seed(41 + (t * 1000 + n) as u64 + accumulate as u64),
                    &[("pred", n + 1, r), ("target", samples, r), ("grad", n + 2, out), ("values", 3, out)],
                );
                p.run(&[consistency(&p, kind, samples, views, accumulate).op()]);
                let what = format!("{kind:?} B={samples} K={views} accumulate={accumulate}");
                p.assert_close("grad", 2..n + 2, ELEMENTWISE_TOLERANCE, &format!("{what} gradient"));
                p.assert_close("values", 1..3, REDUCTION_TOLERANCE, &format!("{what} values"));
            }
        }
    }
}

/// One image, three views predicting [1, 2, 6] for the label 0.5, weight 1.5, lambda 12: mean 3,
/// deviations [-2, -1, 3]. MSE: task 1.5 * 0.25, consistency 12 * 14/3 = 56. L1: task 1.5 * 0.5,
/// consistency 12 * (6 + e^-2 + e^-1 + e^-3 - 3) / 3. When all views agree the term is zero.
#[test]
fn consistency_values_worked_by_hand() {
    let e = |d: f32| (-d).exp();
    let cases = [
        (LossKind::Mse, [1.0, 2.0, 6.0], 0.375, 56.0),
        (LossKind::L1, [1.0, 2.0, 6.0], 0.75, 4.0 * (3.0 + e(2.0) + e(1.0) + e(3.0))),
        (LossKind::L1, [0.7, 0.7, 0.7], 0.3, 0.0),
        (LossKind::Mse, [0.7, 0.7, 0.7], 0.06, 0.0),
    ];
    for (kind, pred, task, cons) in cases {
        for mut b in backends() {
            let ids: Vec<_> = [4, 1, 5, 3].iter().map(|&n| b.alloc(n, DType::F32, "consistency").unwrap()).collect();
            b.write_f32(ids[0], 1, &pred).unwrap();
            b.write_f32(ids[1], 0, &[0.5]).unwrap();
            let op = Consistency {
                on: ViewPredictions {
                    kind,
                    pred: View::at(ids[0], 1),
                    target: View::whole(ids[1]),
                    samples: 1,
                    views: 3,
                    weight: 1.5,
                    grad: Some((View::at(ids[2], 2), false)),
                    grad_scale: None,
                },
                lambda: 12.0,
                values: View::at(ids[3], 1),
                accumulate_value: false,
            };
            b.execute(&[op.op()]).unwrap();
            let values = b.read_f32(ids[3]).unwrap();
            let close = |a: f32, x: f32| (a - x).abs() <= 1e-5 * x.abs().max(1.0);
            assert!(close(values[1], task) && close(values[2], cons), "{kind:?} {pred:?} on {}: {values:?}", b.name());
            if cons == 0.0 {
                let grad = b.read_f32(ids[2]).unwrap();
                assert!(grad[3..].iter().all(|&g| g == 0.0), "agreeing views get no consistency gradient: {grad:?}");
            }
        }
    }
}

/// The gradient of task + consistency against central differences on the CPU reference.
#[test]
fn the_consistency_gradient_matches_finite_differences() {
    let (samples, views) = (5, 3);
    let n = samples * views;
    for kind in [LossKind::Mse, LossKind::L1] {
        let mut b = Backend::cpu();
        let pred = b.alloc(n + 1, DType::F32, "pred").unwrap();
        let target = b.alloc(samples, DType::F32, "target").unwrap();
        let grad = b.alloc(n + 2, DType::F32, "grad").unwrap();
        let values = b.alloc(3, DType::F32, "values").unwrap();
        // Predictions well away from the labels (L1's kink) and from each other.
        let p: Vec<f32> = (0..n + 1).map(|i| ((i * 7) % 11) as f32 * 0.3 + 0.1 * i as f32).collect();
        b.write_f32(pred, 0, &p).unwrap();
        b.write_f32(target, 0, &[-5.0, -6.0, 9.0, -7.0, 10.0]).unwrap();
        let op = Consistency {
            on: ViewPredictions {
                kind,
                pred: View::at(pred, 1),
                target: View::whole(target),
                samples,
                views,
                weight: 1.5,
                grad: Some((View::at(grad, 2), false)),
                grad_scale: None,
            },
            lambda: 12.0,
            values: View::at(values, 1),
            accumulate_value: false,
        }
        .op();
        b.execute(std::slice::from_ref(&op)).unwrap();
        let analytic = b.read_f32(grad).unwrap()[2..].to_vec();
        let loss = |b: &Backend| -> f64 {
            b.execute(std::slice::from_ref(&op)).unwrap();
            b.read_f32(values).unwrap()[1..].iter().map(|&v| v as f64).sum()
        };
        let numeric = autojoin::ops::numeric_gradient(&mut b, pred, 1e-2, &loss).unwrap();
        for (i, &a) in analytic.iter().enumerate() {
            let num = numeric[i + 1];
            assert!(
                (num - a as f64).abs() <= 2e-3 + 1e-2 * (a as f64).abs(),
                "{kind:?} [{i}]: analytic {a} numeric {num}"
            );
        }
    }
}

/// AugMax's start GPU = CPU: m and q uniform draws in [0, 1), weights [m, softmax(q)].
#[test]
fn augmax_starts_match_the_cpu() {
    let batch = 301;
    let words = Schedule::autojoin(seed(43) as u32).words(2, 7, batch as u32);
    let mut p = Pair::new(
        seed(43),
        &[("state", batch * AUGMAX_STATE, Init::Output), ("weights", batch * MIX_WEIGHTS, Init::Output)],
    );
    let mut sched = Vec::new();
    for b in [&mut p.cpu, &mut p.gpu] {
        let id = b.alloc(SCHEDULE_WORDS, DType::U32, "schedule").unwrap();
        b.write_u32(id, 0, &words).unwrap();
        sched.push(id);
    }
    let op = AugMaxStart { schedule: View::whole(sched[0]), state: p.view("state"), weights: p.view("weights"), batch };
    p.run(&[op.op()]);
    p.assert_close("state", 0..batch * AUGMAX_STATE, ELEMENTWISE_TOLERANCE, "AugMax state");
    p.assert_close("weights", 0..batch * MIX_WEIGHTS, ELEMENTWISE_TOLERANCE, "AugMax weights");
    let state = p.gpu.read_f32(p.buf("state")).unwrap();
    let weights = p.gpu.read_f32(p.buf("weights")).unwrap();
    for i in 0..batch {
        let s = &state[i * AUGMAX_STATE..(i + 1) * AUGMAX_STATE];
        assert!(s[..4].iter().all(|v| (0.0..1.0).contains(v)) && s[4..].iter().all(|&v| v == 0.0), "{s:?}");
        let w = weights_of(s[0], [s[1], s[2], s[3]]);
        let got = &weights[i * MIX_WEIGHTS..(i + 1) * MIX_WEIGHTS];
        assert!(w.iter().zip(got).all(|(a, b)| (a - b).abs() < 1e-6), "{w:?} vs {got:?}");
    }
}

/// A random problem for one ascent step: gradient, clean image, chains and (m, q) per image.
fn ascent_pair(s: u64, batch: usize, len: usize) -> Pair {
    let unit = Init::Random(0.0, 1.0);
    let n = batch * len;
    Pair::new(
        s,
        &[
            ("grad", n, Init::Random(-1.0, 1.0)),
            ("x", n, unit),
            ("c0", n, unit),
            ("c1", n, unit),
            ("c2", n, unit),
            ("state", batch * AUGMAX_STATE, Init::Random(0.05, 0.95)),
            ("weights", batch * MIX_WEIGHTS, Init::Output),
        ],
    )
}

fn ascend(p: &Pair, batch: usize, len: usize) -> AugMaxAscend {
    AugMaxAscend {
        batch,
        len,
        grad: p.view("grad"),
        x: p.view("x"),
        chains: [p.view("c0"), p.view("c1"), p.view("c2")],
        state: p.view("state"),
        weights: p.view("weights"),
        alpha: 0.1,
    }
}

/// One ascent step GPU = CPU (odd sizes): the slopes within reduction tolerance, and the new
/// (m, q) and weights wherever the slope is not so small that summation order flips its sign.
#[test]
fn an_augmax_step_matches_the_cpu() {
    let (batch, len) = (7, 39_601);
    let s = seed(47);
    let p = ascent_pair(s, batch, len);
    p.run(&[ascend(&p, batch, len).op()]);
    let cpu = p.cpu.read_f32(p.buf("state")).unwrap();
    let gpu = p.gpu.read_f32(p.buf("state")).unwrap();
    for i in 0..batch {
        let (c, g) = (&cpu[i * AUGMAX_STATE..][..AUGMAX_STATE], &gpu[i * AUGMAX_STATE..][..AUGMAX_STATE]);
        for k in 0..4 {
            let slope = c[4 + k];
            assert!(
                (slope - g[4 + k]).abs() <= 1e-3 * slope.abs().max(1.0),
                "image {i} slope {k}: {c:?} vs {g:?} ({})",
                describe_seed(s)
            );
            if slope.abs() > 1e-2 {
                assert!((c[k] - g[k]).abs() < 1e-6, "image {i} value {k}: {c:?} vs {g:?} ({})", describe_seed(s));
            }
        }
    }
    p.assert_close("weights", 0..batch * MIX_WEIGHTS, 1e-5, "weights after a step");
}

/// The slopes the step computes are the derivatives of L(m, q) = <g, mix(x, chains; m, softmax(q))>
/// (a loss whose input gradient is g), by central differences on the CPU mix; m moves by 0.1
/// in the slope's direction and stays in [0, 1].
#[test]
fn augmax_slopes_match_finite_differences_of_the_mix() {
    let (batch, len) = (3, 501);
    let p = ascent_pair(seed(53), batch, len);
    let read = |name: &str| p.cpu.read_f32(p.buf(name)).unwrap();
    let (g, x, chains, start) = (read("grad"), read("x"), [read("c0"), read("c1"), read("c2")], read("state"));
    // Image 0 starts at m = 0.98 and image 1 at m = 0.02: a step past the bounds is clipped.
    let mut start = start;
    start[0] = 0.98;
    start[AUGMAX_STATE] = 0.02;
    let mut cpu = Backend::cpu();
    let ids: Vec<_> =
        [("grad", &g), ("x", &x), ("c0", &chains[0]), ("c1", &chains[1]), ("c2", &chains[2]), ("state", &start)]
            .iter()
            .map(|(name, data)| {
                let id = cpu.alloc(data.len(), DType::F32, name).unwrap();
                cpu.write_f32(id, 0, data).unwrap();
                id
            })
            .collect();
    let weights = cpu.alloc(batch * MIX_WEIGHTS, DType::F32, "weights").unwrap();
    let v = |i: usize| View::whole(ids[i]);
    let op = AugMaxAscend {
        batch,
        len,
        grad: v(0),
        x: v(1),
        chains: [v(2), v(3), v(4)],
        state: v(5),
        weights: View::whole(weights),
        alpha: 0.1,
    };
    cpu.execute(&[op.op()]).unwrap();
    let after = cpu.read_f32(ids[5]).unwrap();
    for i in 0..batch {
        let s = &start[i * AUGMAX_STATE..];
        let loss = |m: f32, q: [f32; 3]| -> f64 {
            let w = weights_of(m, q);
            (0..len)
                .map(|e| {
                    let k = i * len + e;
                    g[k] as f64 * Mix::mixed(&w, x[k], [chains[0][k], chains[1][k], chains[2][k]]) as f64
                })
                .sum()
        };
        let (m, q) = (s[0], [s[1], s[2], s[3]]);
        let h = 1e-3;
        let mut numeric = vec![(loss(m + h, q) - loss(m - h, q)) / (2.0 * h as f64)];
        for j in 0..3 {
            let (mut up, mut down) = (q, q);
            up[j] += h;
            down[j] -= h;
            numeric.push((loss(m, up) - loss(m, down)) / (2.0 * h as f64));
        }
        let slopes = &after[i * AUGMAX_STATE + 4..][..4];
        for (k, (&a, n)) in slopes.iter().zip(&numeric).enumerate() {
            assert!((a as f64 - n).abs() <= 1e-2 * n.abs().max(0.1), "image {i} slope {k}: analytic {a} numeric {n}");
        }
        let m_next = after[i * AUGMAX_STATE];
        let expected = (m + 0.1 * slopes[0].signum()).clamp(0.0, 1.0);
        assert!((m_next - expected).abs() < 1e-6 && (0.0..=1.0).contains(&m_next), "image {i}: m {m} -> {m_next}");
    }
}

/// The compaction lists exactly the non-identity specs, in order, with the pass grid (GPU = CPU);
/// a pass over the list writes the listed images as a full pass would and leaves the others'
/// outputs untouched.
#[test]
fn a_pass_over_a_compacted_list_touches_only_the_listed_images() {
    use autojoin::ops::perturb::{CompactImages, ImageList};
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
}
