use autojoin::ops::nn::activation::{Activation, Kind, Slope};
use autojoin::ops::{Backend, DType, View};

use crate::harness::{ELEMENTWISE_TOLERANCE as TOL, Init, Pair, seed};

fn kinds() -> [Kind; 5] {
    [Kind::Elu, Kind::Relu, Kind::Sigmoid, Kind::Tanh, Kind::LeakyRelu(Slope::new(0.3).unwrap())]
}

#[test]
fn forward_and_backward_match_cpu() {
    for (t, kind) in kinds().into_iter().enumerate() {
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
    for kind in kinds() {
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

/// Tanh and LeakyReLU by hand on both backends: tanh(0.5) = 0.46211717, slope 1 - tanh^2;
/// LeakyReLU(0.3) of -2 is -0.6 with slope 0.3, of 2 is 2 with slope 1.
#[test]
fn tanh_and_leaky_relu_by_hand() {
    let leaky = Kind::LeakyRelu(Slope::new(0.3).unwrap());
    let t = 0.5f32.tanh();
    let cases = [(Kind::Tanh, [0.5, -0.5], [t, -t], [1.0 - t * t; 2]), (leaky, [-2.0, 2.0], [-0.6, 2.0], [0.3, 1.0])];
    for mut b in [Backend::cpu(), Backend::gpu(crate::harness::gpu()).unwrap()] {
        for (kind, x, y, slope) in cases {
            let ids: Vec<_> = (0..4).map(|_| b.alloc(2, DType::F32, "case").unwrap()).collect();
            let v = |i: usize| View::whole(ids[i]);
            b.write_f32(ids[0], 0, &x).unwrap();
            b.write_f32(ids[2], 0, &[1.0, 1.0]).unwrap();
            b.execute(&[
                Activation::forward(kind, v(0), v(1), 2),
                Activation::backward(kind, v(1), v(2), v(3), 2, false),
            ])
            .unwrap();
            let (got_y, got_slope) = (b.read_f32(ids[1]).unwrap(), b.read_f32(ids[3]).unwrap());
            for i in 0..2 {
                assert!((got_y[i] - y[i]).abs() < 1e-6, "{kind:?} of {} on {}: {}", x[i], b.name(), got_y[i]);
                assert!(
                    (got_slope[i] - slope[i]).abs() < 1e-6,
                    "{kind:?}' at {} on {}: {}",
                    x[i],
                    b.name(),
                    got_slope[i]
                );
            }
        }
    }
}

/// The in-place derivative pass: GPU = CPU over an odd length at an offset, each element of the
/// gradient scaled by the derivative at the same element of y and the elements around the view
/// left alone; and by hand for ELU (y 2, -0.5, -1 give slopes 1, 0.5, 0) on both backends.
#[test]
fn the_in_place_derivative_pass_matches_cpu_and_a_case_by_hand() {
    use autojoin::ops::nn::activation::Derivative;
    for (t, kind) in kinds().into_iter().filter(|k| k.fusable()).enumerate() {
        let n = 2_999;
        let p = Pair::new(
            seed(40 + t as u64),
            &[("x", n, Init::Random(-4.0, 4.0)), ("y", n, Init::Output), ("g", n + 4, Init::Random(-1.0, 1.0))],
        );
        let scale = Activation::scale_by_derivative(Derivative { kind, y: p.view("y") }, p.at("g", 2), n);
        p.run(&[Activation::forward(kind, p.view("x"), p.view("y"), n), scale]);
        p.assert_close("g", 0..n + 4, TOL, &format!("{kind:?} derivative pass"));
    }
    for mut b in [Backend::cpu(), Backend::gpu(crate::harness::gpu()).unwrap()] {
        let (y, g) = (b.alloc(3, DType::F32, "y").unwrap(), b.alloc(5, DType::F32, "g").unwrap());
        b.write_f32(y, 0, &[2.0, -0.5, -1.0]).unwrap();
        b.write_f32(g, 0, &[9.0, 4.0, 4.0, 4.0, 9.0]).unwrap();
        let d = Derivative { kind: Kind::Elu, y: View::whole(y) };
        b.execute(&[Activation::scale_by_derivative(d, View::at(g, 1), 3)]).unwrap();
        assert_eq!(b.read_f32(g).unwrap(), [9.0, 4.0, 2.0, 0.0, 9.0], "on {}", b.name());
    }
}
