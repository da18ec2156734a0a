use autojoin::ops::activation::{Activation, Kind};
use autojoin::ops::{Backend, DType, View};

use crate::harness::{ELEMENTWISE_TOLERANCE as TOL, Init, Pair, seed};

const KINDS: [Kind; 3] = [Kind::Elu, Kind::Relu, Kind::Sigmoid];

#[test]
fn forward_and_backward_match_cpu() {
    for (t, kind) in KINDS.into_iter().enumerate() {
        for accumulate in [false, true] {
            let n = 3_001;
            let p = Pair::new(
                seed(t as u64 * 2 + accumulate as u64),
                &[
                    ("x", n, Init::Random(-4.0, 4.0)),
                    ("y", n, Init::Output),
                    ("dy", n, Init::Random(-1.0, 1.0)),
                    ("dx", n, if accumulate { Init::Random(-1.0, 1.0) } else { Init::Output }),
                ],
            );
            p.run(&[
                Activation::forward(kind, p.view("x"), p.view("y"), n),
                Activation::backward(kind, p.view("y"), p.view("dy"), p.view("dx"), n, accumulate),
            ]);
            p.assert_close("y", 0..n, TOL, &format!("{kind:?} forward"));
            p.assert_close("dx", 0..n, TOL, &format!("{kind:?} backward accumulate={accumulate}"));
        }
    }
}

/// The CPU backward against central finite differences of the CPU forward.
#[test]
fn backward_matches_finite_differences() {
    let xs: Vec<f32> = vec![-3.0, -1.2, -0.3, 0.4, 0.9, 2.5];
    let h = 1e-3f32;
    for kind in KINDS {
        let mut b = Backend::cpu();
        let n = xs.len();
        let ids: Vec<_> = (0..4).map(|_| b.alloc(n, DType::F32, "fd").unwrap()).collect();
        let v = |i: usize| View::whole(ids[i]);
        b.write_f32(ids[0], 0, &xs).unwrap();
        b.write_f32(ids[2], 0, &vec![1.0; n]).unwrap();
        b.execute(&[Activation::forward(kind, v(0), v(1), n), Activation::backward(kind, v(1), v(2), v(3), n, false)])
            .unwrap();
        let grad = b.read_f32(ids[3]).unwrap();
        for (i, &x) in xs.iter().enumerate() {
            let numeric = (kind.apply(x + h) - kind.apply(x - h)) / (2.0 * h);
            assert!((numeric - grad[i]).abs() < 2e-3, "{kind:?} at {x}: analytic {} numeric {numeric}", grad[i]);
        }
    }
}
