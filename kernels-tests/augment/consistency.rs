//! AugMix's consistency loss against its CPU reference, with a hand-worked case and a
//! finite-difference check of its gradient.

use autojoin::ops::Dest;
use autojoin::ops::augment::consistency::{Consistency, ViewPredictions};
use autojoin::ops::nn::loss::LossKind;
use autojoin::ops::{Backend, DType, View};

use crate::harness::{ELEMENTWISE_TOLERANCE, Init, Pair, REDUCTION_TOLERANCE, backends, seed};

fn consistency(p: &Pair, kind: LossKind, samples: usize, views: usize, accumulate: bool) -> Consistency {
    Consistency {
        on: ViewPredictions {
            kind,
            pred: p.at("pred", 1),
            target: p.view("target"),
            samples,
            views,
            weight: 1.5,
            grad: Some(Dest { view: p.at("grad", 2), accumulate }),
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
                    grad: Some(Dest { view: View::at(ids[2], 2), accumulate: false }),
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
                grad: Some(Dest { view: View::at(grad, 2), accumulate: false }),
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
