use autojoin::ops::adam::{Adam, AdamConfig};
use autojoin::ops::loss::{Loss, LossKind};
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
                    grad: Some((p.view("grad"), accumulate)),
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
                grad: Some((v(2), false)),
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

#[test]
fn adam_matches_cpu_over_several_steps() {
    let n = 10_007;
    let r = Init::Random(-1.0, 1.0);
    let mut p = Pair::new(
        seed(900),
        &[
            ("params", n, r),
            ("grads", n, r),
            ("m", n + 5, Init::Output),
            ("v", n + 5, Init::Output),
            ("scalars", 3, Init::Output),
        ],
    );
    // Moments start at zero on both backends, as a fresh optimiser's.
    let (m, v, scalars) = (p.buf("m"), p.buf("v"), p.buf("scalars"));
    for b in [&mut p.cpu, &mut p.gpu] {
        for id in [m, v] {
            b.write_f32(id, 0, &vec![0.0; n + 5]).unwrap();
        }
    }
    let config = AdamConfig { lr: 1e-2, ..AdamConfig::default() };
    let adam = Adam {
        config,
        params: p.view("params"),
        grads: p.view("grads"),
        m: p.at("m", 5),
        v: p.at("v", 5),
        n,
        scalars: p.view("scalars"),
        loss_scale: None,
    };
    for t in 1..=3 {
        for b in [&mut p.cpu, &mut p.gpu] {
            b.write_f32(scalars, 0, &config.step_scalars(t)).unwrap();
        }
        p.run(&[adam.clone().op()]);
    }
    p.assert_close("params", 0..n, ELEMENTWISE_TOLERANCE, "parameters after 3 Adam steps");
    p.assert_close("m", 5..n + 5, ELEMENTWISE_TOLERANCE, "first moment");
    p.assert_close("v", 5..n + 5, ELEMENTWISE_TOLERANCE, "second moment");
}

#[test]
fn adam_first_step_moves_each_parameter_by_lr() {
    // With m = v = 0, step 1 gives m/bc1 = g and sqrt(v/bc2) = |g|: every parameter moves by
    // lr * sign(g) (up to eps), whatever the gradient's size. PyTorch behaves the same.
    let mut b = Backend::gpu(crate::harness::gpu()).unwrap();
    let ids: Vec<_> = [3, 3, 3, 3, 3].iter().map(|&n| b.alloc(n, DType::F32, "adam").unwrap()).collect();
    b.write_f32(ids[0], 0, &[1.0, 1.0, 1.0]).unwrap();
    b.write_f32(ids[1], 0, &[0.5, -1e-3, 40.0]).unwrap();
    let config = AdamConfig { lr: 0.1, ..AdamConfig::default() };
    b.write_f32(ids[4], 0, &config.step_scalars(1)).unwrap();
    let v = |i: usize| View::whole(ids[i]);
    b.execute(&[
        Adam { config, params: v(0), grads: v(1), m: v(2), v: v(3), n: 3, scalars: v(4), loss_scale: None }.op()
    ])
    .unwrap();
    let p = b.read_f32(ids[0]).unwrap();
    for (got, want) in p.iter().zip([0.9, 1.1, 0.9]) {
        assert!((got - want).abs() < 1e-5, "{p:?}");
    }
}
