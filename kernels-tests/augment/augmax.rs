//! AugMax's start and ascent step against their CPU references, its slopes against finite
//! differences of the mix.

use autojoin::ops::augment::augmax::{AUGMAX_STATE, AugMaxAscend, AugMaxStart, weights_of};
use autojoin::ops::augment::augmix::{MIX_WEIGHTS, Mix};
use autojoin::ops::{Backend, DType, View};
use autojoin::perturb::{SCHEDULE_WORDS, Schedule};

use crate::harness::{ELEMENTWISE_TOLERANCE, Init, Pair, describe_seed, seed};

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
    for b in p.all_mut() {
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
