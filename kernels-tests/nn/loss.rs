//! The losses (MSE, L1) and their gradients against the CPU reference and by hand.

use autojoin::ops::Dest;
use autojoin::ops::nn::loss::{Loss, LossKind};
use autojoin::ops::{Backend, DType, View};

use crate::harness::{ELEMENTWISE_TOLERANCE, Init, Pair, REDUCTION_TOLERANCE, seed};

#[test]
fn losses_and_gradients_match_cpu() {
    for (t, kind) in [LossKind::Mse, LossKind::L1].into_iter().enumerate() {
        // Per-sample losses over 1, 3 and 7 samples (43 and 10001 elements each).
        for &(n, samples) in &[(1usize, 1usize), (129, 3), (70_001, 7)] {
            for accumulate in [false, true] {
                let r = Init::Random(-1.0, 1.0);
                let out = if accumulate { r } else { Init::Output };
                let p = Pair::new(
                    seed((t * 100 + n) as u64 + accumulate as u64),
                    &[
                        ("pred", n, r),
                        ("target", n + 1, r),
                        ("grad", n, out),
                        ("value", 2, out),
                        ("per_sample", 8, Init::Output),
                    ],
                );
                let loss = Loss {
                    kind,
                    pred: p.view("pred"),
                    target: p.at("target", 1),
                    n,
                    weight: 3.5,
                    grad: Some(Dest { view: p.view("grad"), accumulate }),
                    grad_scale: None,
                    value: p.at("value", 1),
                    accumulate_value: accumulate,
                    per_sample: Some((p.at("per_sample", 1), samples)),
                };
                p.run(&[loss.op()]);
                let what = format!("{kind:?} n={n} accumulate={accumulate}");
                p.assert_close("grad", 0..n, ELEMENTWISE_TOLERANCE, &format!("{what} gradient"));
                p.assert_close("per_sample", 1..1 + samples, REDUCTION_TOLERANCE, &format!("{what} per sample"));
                p.assert_close("value", 1..2, REDUCTION_TOLERANCE, &format!("{what} value"));
            }
        }
    }
}

#[test]
fn loss_values_of_a_hand_computed_case() {
    // pred - target = [1, -2, 0, 3]: MSE = 14/4 = 3.5, L1 = 6/4 = 1.5; weight 2 doubles them.
    // As two samples [1, -2], [0, 3]: MSE 2 * 5/2 and 2 * 9/2, L1 2 * 3/2 and 2 * 3/2.
    for (kind, expected, grad, per_sample) in [
        (LossKind::Mse, 7.0, [1.0, -2.0, 0.0, 3.0], [5.0, 9.0]), // 2 * 2d / 4
        (LossKind::L1, 3.0, [0.5, -0.5, 0.0, 0.5], [3.0, 3.0]),  // 2 * sign(d) / 4
    ] {
        for mut b in [Backend::cpu(), Backend::gpu(crate::harness::gpu()).unwrap()] {
            let ids: Vec<_> = [4, 4, 4, 1, 2].iter().map(|&n| b.alloc(n, DType::F32, "loss").unwrap()).collect();
            b.write_f32(ids[0], 0, &[2.0, 0.0, 5.0, 3.0]).unwrap();
            b.write_f32(ids[1], 0, &[1.0, 2.0, 5.0, 0.0]).unwrap();
            let v = |i: usize| View::whole(ids[i]);
            let loss = Loss {
                kind,
                pred: v(0),
                target: v(1),
                n: 4,
                weight: 2.0,
                grad: Some(Dest { view: v(2), accumulate: false }),
                grad_scale: None,
                value: v(3),
                accumulate_value: false,
                per_sample: Some((v(4), 2)),
            };
            b.execute(&[loss.op()]).unwrap();
            assert_eq!(b.read_f32(ids[3]).unwrap(), vec![expected], "{kind:?} on {}", b.name());
            assert_eq!(b.read_f32(ids[2]).unwrap(), grad.to_vec(), "{kind:?} gradient on {}", b.name());
            assert_eq!(b.read_f32(ids[4]).unwrap(), per_sample.to_vec(), "{kind:?} per sample on {}", b.name());
        }
    }
}
