use autojoin::ops::Op;
use autojoin::ops::nn::activation::{Derivative, Kind};
use autojoin::ops::nn::reduce::SumAxis;

use crate::harness::{Init, Pair, REDUCTION_TOLERANCE as TOL, seed};

/// (outer, mid, inner): total sums short and long (the long one is split over workgroups),
/// row sums, column sums (one invocation per output), and a conv-bias-like middle axis.
const SHAPES: [(usize, usize, usize); 7] =
    [(1, 1, 1), (1, 1, 1_000_003), (1, 37, 501), (129, 4_161, 1), (5, 3, 1_001), (128, 24, 3_038), (3, 7, 1)];

/// Every shape plain and adding to its output; the adding one also reads x through ELU's
/// derivative (a fused activation's bias gradient), so every path (serial, one workgroup per
/// output, split) is checked both ways.
#[test]
fn sum_axis_matches_cpu() {
    for (t, &(outer, mid, inner)) in SHAPES.iter().enumerate() {
        for accumulate in [false, true] {
            let len = outer * mid * inner;
            let p = Pair::new(
                seed(t as u64 * 2 + accumulate as u64),
                &[
                    ("x", len + 2, Init::Random(-1.0, 1.0)),
                    ("out", mid + 1, if accumulate { Init::Random(-1.0, 1.0) } else { Init::Output }),
                    ("y", len, Init::Random(-0.9, 1.0)),
                ],
            );
            let derivative = accumulate.then(|| Derivative { kind: Kind::Elu, y: p.view("y") });
            let op = Op::SumAxis(SumAxis {
                x: p.at("x", 2),
                out: p.at("out", 1),
                outer,
                mid,
                inner,
                scale: 0.5,
                accumulate,
                derivative,
            });
            p.run(&[op]);
            p.assert_close("out", 1..mid + 1, TOL, &format!("sum {outer}x{mid}x{inner} accumulate={accumulate}"));
        }
    }
}

#[test]
fn mean_of_a_known_sequence() {
    // 1 + 2 + ... + n = n (n + 1) / 2, so the mean is (n + 1) / 2; every partial sum is an
    // integer below 2^24 for this n, hence exact in f32 in any order.
    let n = 4_097;
    let p = Pair::new(seed(50), &[("x", n, Init::Output), ("mean", 1, Init::Output)]);
    let values: Vec<f32> = (1..=n).map(|v| v as f32).collect();
    let mut p = p;
    let x = p.buf("x");
    for b in p.all_mut() {
        b.write_f32(x, 0, &values).unwrap();
    }
    p.run(&[SumAxis::total(p.view("x"), p.view("mean"), n, 1.0 / n as f32)]);
    for b in [&p.gpu, &p.native] {
        assert_eq!(b.read_f32(p.buf("mean")).unwrap()[0], 2_049.0, "mean on {}", b.name());
    }
    p.assert_close("mean", 0..1, TOL, "mean");
}
